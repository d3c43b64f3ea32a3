"""Resolve a package's executable as ``ros2 run <pkg> <exe>`` does, or beside the running interpreter.

``ros2 run`` looks the package up in the ament resource index
(``share/ament_index/resource_index/packages/<pkg>`` under a prefix of
``AMENT_PREFIX_PATH``) and runs ``<prefix>/lib/<pkg>/<exe>``: a sourced workspace wins.
Outside one (the plain virtual environment) the console script is taken from the
interpreter's own scripts folder (``.venv/bin``, found from ``sys.executable`` whether or
not the venv is activated), then from PATH.
"""

from __future__ import annotations

import os
import shutil
import sys
import sysconfig
from pathlib import Path

__all__ = ["resolve_executable", "interpreter_script_dirs", "ExecutableNotFound"]

#: What a user runs when an executable is missing (the README's setup).
FIX_HINT = ("run ./dev setup (it installs them into .venv/bin) and start hpf-mission from that venv "
            "(.venv/bin/hpf-mission, or activate it), or source the colcon workspace's install/setup.bash")


class ExecutableNotFound(LookupError):
    """Neither the ament index, the interpreter's scripts folder nor PATH knows the executable."""


def interpreter_script_dirs() -> list[Path]:
    """Folders where this interpreter's console scripts live, in search order, without duplicates.

    The scripts folder of the running environment (``sysconfig``), the folder of ``sys.executable``
    (a venv's ``bin`` even when the venv is not activated) and that of the resolved interpreter.
    """
    candidates = [sysconfig.get_path("scripts"), os.path.dirname(sys.executable)]
    if sys.executable:
        candidates.append(str(Path(sys.executable).resolve().parent))
    out: list[Path] = []
    for c in candidates:
        if c and Path(c) not in out:
            out.append(Path(c))
    return out


def _is_executable(path: str | Path) -> bool:
    return os.path.isfile(path) and os.access(path, os.X_OK)


def resolve_executable(package: str, executable: str, *, allow_path_fallback: bool = True) -> str:
    """Absolute path of ``executable`` of ``package``.

    Search order: the ament index (``<prefix>/lib/<package>/<executable>``), then, with
    ``allow_path_fallback``, the interpreter's scripts folders (:func:`interpreter_script_dirs`)
    and PATH.

    Parameters
    ----------
    package, executable : str
        As given to ``ros2 run``.
    allow_path_fallback : bool
        When the ament index does not have it, look beside the interpreter and on PATH.

    Raises
    ------
    ExecutableNotFound
        One line: what is missing, every place that was searched, and how to fix it.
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
        if _is_executable(candidate):
            return candidate
        searched.append(candidate)
    else:
        searched.append(f"the ament index (AMENT_PREFIX_PATH={os.environ.get('AMENT_PREFIX_PATH', '')!r})")
    if allow_path_fallback:
        for folder in interpreter_script_dirs():
            candidate = str(folder / executable)
            if _is_executable(candidate):
                return candidate
            searched.append(str(folder))
        found = shutil.which(executable)
        if found:
            return os.path.abspath(found)
        searched.append(f"PATH={os.environ.get('PATH', '')!r}")
    raise ExecutableNotFound(f"executable '{executable}' of package '{package}' not found in {', '.join(searched)}; "
                             f"{FIX_HINT}")
