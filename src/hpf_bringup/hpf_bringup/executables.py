"""Resolve a package's executable exactly as ``ros2 run <pkg> <exe>`` does.

``ros2 run`` looks the package up in the ament resource index
(``share/ament_index/resource_index/packages/<pkg>`` under a prefix of
``AMENT_PREFIX_PATH``) and runs ``<prefix>/lib/<pkg>/<exe>``. Outside a sourced
workspace (the plain virtual environment) the console script on PATH is used.
"""

from __future__ import annotations

import os
import shutil

__all__ = ["resolve_executable", "ExecutableNotFound"]


class ExecutableNotFound(LookupError):
    """Neither the ament index nor PATH knows the executable."""


def resolve_executable(package: str, executable: str, *, allow_path_fallback: bool = True) -> str:
    """Absolute path of ``executable`` of ``package``.

    Parameters
    ----------
    package, executable : str
        As given to ``ros2 run``.
    allow_path_fallback : bool
        When the package is not in the ament index, look the executable up on PATH.

    Raises
    ------
    ExecutableNotFound
        With the places that were searched.
    """
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    searched = []
    prefix: str | None
    try:
        prefix = get_package_prefix(package)
    except (PackageNotFoundError, LookupError, ValueError, OSError):
        prefix = None
    if prefix is not None:
        candidate = os.path.join(prefix, "lib", package, executable)
        if os.path.isfile(candidate) and os.access(candidate, os.X_OK):
            return candidate
        searched.append(candidate)
    else:
        searched.append(f"ament index (AMENT_PREFIX_PATH={os.environ.get('AMENT_PREFIX_PATH', '')!r})")
    if allow_path_fallback:
        found = shutil.which(executable)
        if found:
            return found
        searched.append("PATH")
    raise ExecutableNotFound(f"executable '{executable}' of package '{package}' not found in: {', '.join(searched)}")
