"""One builder of ``diagnostic_msgs/DiagnosticArray`` status messages, and its reader.

Every node reports on its own status topic with one ``DiagnosticStatus``: a level (``OK``, ``WARN``,
``ERROR``, ``STALE``), a message and key/value strings (floats with 6 significant digits).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from .stamps import seconds_to_stamp

__all__ = ["LEVELS", "status_from_msg", "status_to_msg"]

LEVELS = {"OK": DiagnosticStatus.OK, "WARN": DiagnosticStatus.WARN, "ERROR": DiagnosticStatus.ERROR,
          "STALE": DiagnosticStatus.STALE}


def _level_int(level: object) -> int:
    return int.from_bytes(level, "little") if isinstance(level, bytes) else int(level)  # type: ignore[call-overload]


def _text(value: object, digits: int | None) -> str:
    if isinstance(value, bool | np.bool_):
        return str(bool(value))
    if isinstance(value, float | np.floating) and digits is not None:
        return f"{float(value):.{digits}g}" if math.isfinite(float(value)) else str(float(value))
    return str(value)


def status_to_msg(level: str | int, message: str, values: Mapping[str, object] | None = None, *,
                  stamp_s: float = 0.0, name: str, hardware_id: str | None = None,
                  float_digits: int | None = 6) -> DiagnosticArray:
    """A DiagnosticArray with one status.

    ``level`` is a name of :data:`LEVELS` or its number (0 OK, 1 WARN, 2 ERROR, 3 STALE); ``values`` become
    key/value strings, floats with ``float_digits`` significant digits (None: ``str``, every digit);
    ``hardware_id`` defaults to ``name``.
    """
    if isinstance(level, str):
        if level not in LEVELS:
            raise ValueError(f"diagnostic level must be one of {sorted(LEVELS)}, got {level!r}")
        lvl = _level_int(LEVELS[level])
    else:
        lvl = int(level)
        if lvl not in (0, 1, 2, 3):
            raise ValueError(f"diagnostic level must be 0..3, got {level!r}")
    st = DiagnosticStatus(level=bytes([lvl]), name=name, message=message,
                          hardware_id=name if hardware_id is None else hardware_id)
    st.values = [KeyValue(key=str(k), value=_text(v, float_digits)) for k, v in (values or {}).items()]
    msg = DiagnosticArray()
    t = float(stamp_s)
    msg.header.stamp = seconds_to_stamp(max(t, 0.0) if math.isfinite(t) else 0.0)  # stamps are >= 0
    msg.status = [st]
    return msg


def status_from_msg(msg: DiagnosticArray) -> tuple[str, str, dict[str, str]]:
    """(level name, message, values) of the message's first status (ValueError when it has none)."""
    if not msg.status:
        raise ValueError("diagnostic array without a status")
    st = msg.status[0]
    names = {_level_int(v): k for k, v in LEVELS.items()}
    return names.get(_level_int(st.level), "STALE"), st.message, {kv.key: kv.value for kv in st.values}
