"""Moved to :mod:`hpf_common.guidance` (this name stays until every importer uses the new one)."""

from hpf_common.guidance import (  # noqa: F401
    GuidanceField,
)

__all__ = ["GuidanceField"]
