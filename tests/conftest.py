"""Fixtures shared by the cross-package and system tests."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from ros_harness import STARTED, NodeProcess, ros_env, unique_domain


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    """Stop any node process a test left running (a failed test must not leak DDS participants)."""
    for proc in STARTED:
        if proc.alive():
            proc.stop(timeout_s=5.0)


@pytest.fixture
def ros_domain(monkeypatch: pytest.MonkeyPatch) -> Iterator[int]:
    """A ROS_DOMAIN_ID no other test on this machine uses; set for in-process rclpy too."""
    with unique_domain() as domain:
        monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
        monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        monkeypatch.delenv("ROS_LOCALHOST_ONLY", raising=False)
        yield domain


@pytest.fixture
def launch(ros_domain: int, tmp_path: Path) -> Iterator:
    """Start subprocess nodes on the test's domain; all are stopped (SIGINT) at teardown."""
    procs: list[NodeProcess] = []

    def _launch(argv: list[str], name: str | None = None, **extra_env: str) -> NodeProcess:
        p = NodeProcess(argv, ros_env(ros_domain, **extra_env), tmp_path, name)
        procs.append(p)
        return p

    yield _launch
    for p in procs:
        p.stop()


@pytest.fixture
def rclpy_context(ros_domain: int) -> Iterator:
    """An initialised rclpy Context on the test's domain (shut down at teardown)."""
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        yield ctx
    finally:
        ctx.try_shutdown()


@pytest.fixture(scope="session")
def colcon_install(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Build the workspace with colcon once per session; returns the install prefix.

    Tests source ``<install>/setup.bash`` (see ``ros_harness.sourced_env``) and resolve
    executables through the ament index, as ``ros2 run`` does.
    """
    import subprocess
    import sys

    from ros_harness import REPO

    base = tmp_path_factory.mktemp("colcon")
    colcon = Path(sys.executable).parent / "colcon"
    proc = subprocess.run(
        [str(colcon), "--log-base", str(base / "log"), "build", "--base-paths", str(REPO / "src"),
         "--build-base", str(base / "build"), "--install-base", str(base / "install")],
        cwd=base, capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode == 0, f"colcon build failed:\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
    return base / "install"
