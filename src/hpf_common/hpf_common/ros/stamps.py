"""Message stamps and the error every codec raises for a message that breaks the contract."""

from __future__ import annotations

import math

from builtin_interfaces.msg import Time

__all__ = ["CodecError", "seconds_to_stamp", "stamp_parts", "stamp_to_seconds"]


class CodecError(ValueError):
    """A message that does not follow the contract; the text says what is wrong."""


def stamp_parts(seconds: float | None) -> tuple[int, int]:
    """(sec, nanosec) of builtin_interfaces/Time from seconds (None -> 0); CodecError outside [0, 2^31) s."""
    t = 0.0 if seconds is None else float(seconds)
    if not math.isfinite(t) or t < 0 or t >= 2.0**31:
        raise CodecError(f"stamp must be finite and in [0, 2^31) s, got {seconds!r}")
    sec = int(math.floor(t))
    nanosec = int(round((t - sec) * 1e9))
    if nanosec >= 1_000_000_000:
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    return sec, nanosec


def seconds_to_stamp(seconds: float | None) -> Time:
    """builtin_interfaces/Time from seconds (None -> 0)."""
    sec, nanosec = stamp_parts(seconds)
    return Time(sec=sec, nanosec=nanosec)


def stamp_to_seconds(stamp: Time) -> float:
    """Seconds from builtin_interfaces/Time."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)
