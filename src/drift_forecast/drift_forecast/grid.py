"""Moved to :mod:`hpf_common.grid` (this name stays until every importer uses the new one)."""

from hpf_common.grid import (  # noqa: F401
    REGULAR_RTOL,
    GridSpec,
)

__all__ = ["GridSpec", "REGULAR_RTOL"]
