"""Helpers for tests that talk real DDS: unique domains, subprocess nodes, deadlines.

Every DDS test gets its own ``ROS_DOMAIN_ID`` (a lock file per id under the temp
directory, so concurrent test runs on one machine never share a domain) and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``. Waits are on conditions with deadlines.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
_DOMAIN_ROUND = 0
#: Every NodeProcess of this test run, so that none outlives it (see conftest.pytest_sessionfinish).
STARTED: list["NodeProcess"] = []
VENV_BIN = Path(sys.executable).parent


@contextlib.contextmanager
def unique_domain() -> Iterator[int]:
    """Hold an exclusive ROS_DOMAIN_ID (1..100) for the duration of the block (the sweep's lock files)."""
    from hpf_bringup.sweep import ros_domain

    global _DOMAIN_ROUND
    # successive tests of one run start at different domains (step 37, coprime with 100), so a node
    # a failed test left behind never shares the next test's domain
    _DOMAIN_ROUND += 1
    with ros_domain(hint=_DOMAIN_ROUND - 1, wait_s=0.0) as domain:
        yield domain


def ros_env(domain: int, **extra: str) -> dict[str, str]:
    """Environment for a subprocess node on ``domain``, localhost discovery only."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_LOCALHOST_ONLY", None)
    env["PYTHONUNBUFFERED"] = "1"
    env["RCUTILS_COLORIZED_OUTPUT"] = "0"
    env["PATH"] = f"{VENV_BIN}{os.pathsep}{env.get('PATH', '')}"
    env.update(extra)
    return env


def wait_for(
    condition: Callable[[], bool], timeout_s: float, what: str, poll: Callable[[], None] | None = None
) -> None:
    """Wait until ``condition()`` holds, calling ``poll()`` (e.g. spin_once) in between; fail after the deadline."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return
        if poll is not None:
            poll()
        else:
            time.sleep(0.02)
    if condition():
        return
    raise AssertionError(f"timed out after {timeout_s:.1f} s waiting for {what}")


class NodeProcess:
    """A node (or any command) run as a subprocess, with its output kept for failure messages."""

    def __init__(self, argv: list[str], env: dict[str, str], log_dir: Path, name: str | None = None):
        self.name = name or Path(argv[0]).name
        self.log_path = log_dir / f"{self.name}-{os.getpid()}-{time.monotonic_ns()}.log"
        self._log = open(self.log_path, "w+b")
        self.proc = subprocess.Popen(argv, env=env, stdout=self._log, stderr=subprocess.STDOUT, start_new_session=True)
        STARTED.append(self)

    def output(self) -> str:
        """Everything the process printed so far."""
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def alive(self) -> bool:
        """True while the process runs."""
        return self.proc.poll() is None

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGINT (as Ctrl-C), then SIGKILL after the deadline; returns the exit code."""
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGINT)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
        self._log.close()
        return self.proc.returncode


def sourced_env(install: Path, base: dict[str, str] | None = None) -> dict[str, str]:
    """The environment after ``source <install>/setup.bash`` (as a shell user has it)."""
    cmd = f"source {install}/setup.bash >/dev/null && env -0"
    out = subprocess.run(["bash", "-c", cmd], env=base or dict(os.environ), capture_output=True, check=True).stdout
    env = {}
    for item in out.split(b"\0"):
        if b"=" in item:
            k, v = item.split(b"=", 1)
            env[k.decode()] = v.decode()
    return env
