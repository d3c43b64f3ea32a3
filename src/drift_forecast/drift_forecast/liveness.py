"""Moved to :mod:`hpf_common.liveness` (this name stays until every importer uses the new one)."""

from hpf_common.liveness import (  # noqa: F401
    HEARTBEAT_PERIOD_S,
    Beat,
    Liveness,
    new_instance_id,
)

__all__ = ["HEARTBEAT_PERIOD_S", "Beat", "Liveness", "new_instance_id"]
