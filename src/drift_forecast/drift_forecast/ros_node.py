"""Moved to :mod:`hpf_common.ros.node` (this name stays until every importer uses the new one)."""

from hpf_common.ros.node import (  # noqa: F401
    ManagedNode,
    close_executor,
    run_node,
)

__all__ = ["ManagedNode", "close_executor", "run_node"]
