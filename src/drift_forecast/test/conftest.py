"""Helpers shared by drift_forecast's unit tests (pytest loads this file; the tests take its fixtures by name).

``imports_without_rclpy``: the check that the core modules load without ROS; ``rejects_missing_and_junk``: the
check every file loader passes first, a missing file and a file of junk bytes are ``ValueError``s that say so.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[3]


@pytest.fixture
def imports_without_rclpy():
    """imports_without_rclpy(*modules): a fresh interpreter, where importing rclpy raises, imports them all.

    Run from the repository root; afterwards rclpy must not be among the loaded modules.
    """

    def check(*modules: str) -> None:
        code = (
            "import sys; sys.modules['rclpy'] = None\n"
            f"import {', '.join(modules)}\n"
            "assert 'rclpy' not in [m for m in sys.modules if sys.modules[m] is not None]\n"
        )
        subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO)

    return check


@pytest.fixture
def rejects_missing_and_junk(tmp_path: Path):
    """rejects_missing_and_junk(load, suffix, junk, needle, load_junk=load) -> the junk file's path.

    ``load(tmp_path / f"missing{suffix}")`` raises a ``ValueError`` saying 'no such file'; the file
    ``tmp_path / f"junk{suffix}"``, written with the bytes ``junk``, makes ``load_junk`` raise one matching
    ``needle``.
    """

    def check(load, suffix: str, junk: bytes, needle: str, load_junk=None) -> Path:
        with pytest.raises(ValueError, match="no such file"):
            load(tmp_path / f"missing{suffix}")
        path = tmp_path / f"junk{suffix}"
        path.write_bytes(junk)
        with pytest.raises(ValueError, match=needle):
            (load_junk or load)(path)
        return path

    return check
