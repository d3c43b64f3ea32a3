"""Moved to :mod:`hpf_common.interpolate` (this name stays until every importer uses the new one)."""

from hpf_common.interpolate import (  # noqa: F401
    interpolate,
)

__all__ = ["interpolate"]
