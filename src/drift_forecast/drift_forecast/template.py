"""Moved to :mod:`hpf_common.template` (this name stays until every importer uses the new one)."""

from hpf_common.template import (  # noqa: F401
    DriftTemplate,
)

__all__ = ["DriftTemplate"]
