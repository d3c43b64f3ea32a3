"""The colcon workspace builds, and every executable resolves as ``ros2 run`` resolves it."""

from __future__ import annotations

import configparser
import subprocess
import sys
from pathlib import Path

import pytest
from ros_harness import REPO, sourced_env

PACKAGES = ["drift_forecast", "hpf_planner", "hpf_controller", "hpf_bringup"]


def _console_scripts(pkg: str) -> list[str]:
    """Executable names declared in a package's setup.py (read from the egg-info written by the build)."""
    code = (
        "import ast,sys;"
        "t=ast.parse(open(sys.argv[1]).read());"
        "print('\\n'.join(s.value.split('=')[0].strip() for n in ast.walk(t) if isinstance(n, ast.Dict)"
        " for k,v in zip(n.keys,n.values) if getattr(k,'value',None)=='console_scripts' for s in v.elts))"
    )
    out = subprocess.run([sys.executable, "-c", code, str(REPO / "src" / pkg / "setup.py")], capture_output=True,
                         text=True, check=True).stdout
    return [line for line in out.splitlines() if line]


@pytest.mark.parametrize("pkg", PACKAGES)
def test_package_layout(pkg: str) -> None:
    root = REPO / "src" / pkg
    for rel in ["package.xml", "setup.py", "setup.cfg", f"resource/{pkg}", "config", f"{pkg}/__init__.py"]:
        assert (root / rel).exists(), f"{pkg}: missing {rel}"
    cfg = configparser.ConfigParser()
    cfg.read(root / "setup.cfg")
    assert cfg["install"]["install_scripts"] == f"$base/lib/{pkg}"
    xml = (root / "package.xml").read_text()
    assert 'format="3"' in xml and "<build_type>ament_python</build_type>" in xml


def test_colcon_install_resolves_every_executable(colcon_install: Path) -> None:
    env = sourced_env(colcon_install)
    prefixes = env["AMENT_PREFIX_PATH"].split(":")
    code = (
        "import sys; from hpf_bringup.executables import resolve_executable as r;"
        "print(r(sys.argv[1], sys.argv[2], allow_path_fallback=False))"
    )
    for pkg in PACKAGES:
        assert str(colcon_install / pkg) in prefixes
        marker = colcon_install / pkg / "share/ament_index/resource_index/packages" / pkg
        assert marker.is_file(), marker
        scripts = _console_scripts(pkg)
        assert scripts, f"{pkg} declares no console_scripts"
        for exe in scripts:
            path = subprocess.run([sys.executable, "-c", code, pkg, exe], env=env, capture_output=True, text=True)
            assert path.returncode == 0, path.stderr
            assert Path(path.stdout.strip()) == colcon_install / pkg / "lib" / pkg / exe


def test_unknown_executable_is_reported() -> None:
    from hpf_bringup.executables import ExecutableNotFound, resolve_executable

    with pytest.raises(ExecutableNotFound, match="no_such_exe"):
        resolve_executable("hpf_planner", "no_such_exe", allow_path_fallback=False)
