"""Moved to :mod:`hpf_common.timeline` (this name stays until every importer uses the new one)."""

from hpf_common.timeline import (  # noqa: F401
    Forecast,
    stamp_of,
    zermelo_ground_speed,
)

__all__ = ["Forecast", "stamp_of", "zermelo_ground_speed"]
