"""What a user sees when something is wrong: one clear line, no traceback, no teardown noise.

- ``hpf-mission --processes`` finds the node executables beside its own interpreter (PATH without the
  venv), and names what is missing, where it looked and how to fix it when one is not there;
- a ``.nc`` file that is not NetCDF, or a truncated one, is one line from hpf-plan, hpf-mission and
  forecast_node;
- a mission ends without "exception was never retrieved: cannot use Destroyable" at exit.
"""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
from pathlib import Path

import numpy as np
import pytest

BARE_PATH = "/usr/bin:/bin"
#: Lines that must never reach a user's terminal at the end of a mission.
NOISE = ("never retrieved", "Destroyable", "Traceback")


def _bare_env(**extra: str) -> dict[str, str]:
    """The environment of a shell where the venv is not activated and no workspace is sourced."""
    env = {k: v for k, v in os.environ.items() if k not in ("AMENT_PREFIX_PATH", "VIRTUAL_ENV", "COLCON_PREFIX_PATH")}
    env["PATH"] = BARE_PATH
    env.update(extra)
    return env


def _python(code: str, *args: str, env: dict[str, str] | None = None,
            timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code, *args], env=env, capture_output=True, text=True, timeout=timeout)


def _one_error_line(proc: subprocess.CompletedProcess) -> str:
    """The single non-empty stderr line (asserted), which starts with ``error: ``."""
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("error: "), lines[0]
    assert "Traceback" not in proc.stderr
    return lines[0]


# ------------------------------------------------------------------ executables


def test_node_executables_resolve_beside_the_interpreter_without_path() -> None:
    from hpf_bringup.scenario import MAVLINK_NODE, NODES

    scripts = Path(sysconfig.get_path("scripts"))
    if not (scripts / NODES[0][1]).is_file():
        pytest.skip(f"the node executables are not installed in {scripts} (./dev setup puts them there)")
    code = (
        "import sys; from hpf_bringup.executables import resolve_executable as r\n"
        "for pkg, exe in zip(sys.argv[1::2], sys.argv[2::2]): print(r(pkg, exe))\n"
    )
    specs = [*NODES, MAVLINK_NODE]
    proc = _python(code, *[x for pkg, exe, _ in specs for x in (pkg, exe)], env=_bare_env())
    assert proc.returncode == 0, proc.stderr
    found = [Path(line) for line in proc.stdout.splitlines()]
    assert [p.name for p in found] == [exe for _, exe, _ in specs]
    for p in found:
        assert p.parent == scripts and os.access(p, os.X_OK), p


def test_missing_executable_is_one_line_with_the_places_and_the_fix(tmp_path: Path) -> None:
    # the CLI's own error path, with a node list naming a package that exists nowhere
    code = (
        "import sys; from hpf_bringup import mission\n"
        "mission.NODES = (('no_such_pkg', 'no_such_node', 'no_such_node'),)\n"
        "sys.exit(mission.main(sys.argv[1:]))\n"
    )
    proc = _python(code, "--processes", "--no-bag", "--out", str(tmp_path / "out"), env=_bare_env())
    assert proc.returncode == 2, proc.stderr
    line = _one_error_line(proc)
    assert "executable 'no_such_node' of package 'no_such_pkg' not found in" in line
    assert "ament index" in line and str(Path(sys.executable).parent) in line and BARE_PATH in line
    assert "./dev setup" in line
    assert not (tmp_path / "out" / "summary.json").exists()  # nothing started


def test_unknown_executable_error_names_every_place() -> None:
    from hpf_bringup.executables import ExecutableNotFound, interpreter_script_dirs, resolve_executable

    with pytest.raises(ExecutableNotFound) as info:
        resolve_executable("no_such_pkg", "no_such_exe")
    text = str(info.value)
    assert "\n" not in text
    for folder in interpreter_script_dirs():
        assert str(folder) in text
    assert "PATH=" in text and "./dev setup" in text


# ------------------------------------------------------------------ NetCDF files that are not NetCDF


def _bad_forecasts(tmp_path: Path) -> dict[str, Path]:
    import xarray as xr

    text = tmp_path / "wind.nc"
    text.write_text("time,u,v\n0,1.0,2.0\n")
    x, y = np.arange(0.0, 1000.0, 50.0), np.arange(0.0, 1000.0, 50.0)
    ds = xr.Dataset({"u": (("y", "x"), np.ones((y.size, x.size)), {"units": "m/s"}),
                     "v": (("y", "x"), np.zeros((y.size, x.size)), {"units": "m/s"})},
                    coords={"x": ("x", x, {"units": "m"}), "y": ("y", y, {"units": "m"})})
    good = tmp_path / "good.nc"
    ds.to_netcdf(good, engine="netcdf4", format="NETCDF4")
    half = tmp_path / "half.nc"
    data = good.read_bytes()
    half.write_bytes(data[: len(data) // 2])
    return {"not NetCDF": text, "truncated": half}


def test_hpf_plan_says_one_line_for_a_bad_netcdf_file(tmp_path: Path) -> None:
    code = "import sys; from hpf_planner.cli import main; sys.exit(main(sys.argv[1:]))"
    for what, path in _bad_forecasts(tmp_path).items():
        proc = _python(code, "--drift", str(path), "--no-plot", "--out", str(tmp_path / "out"))
        assert proc.returncode == 2, proc.stderr
        line = _one_error_line(proc)
        assert f"{path.name}: not a readable NetCDF file" in line, what
        assert ("no NetCDF-4/HDF5 or classic CDF header" if what == "not NetCDF" else "truncated") in line
        assert "IO backends" not in line


def test_hpf_mission_says_one_line_for_a_bad_netcdf_file(tmp_path: Path) -> None:
    for what, path in _bad_forecasts(tmp_path).items():
        proc = subprocess.run([sys.executable, "-m", "hpf_bringup.mission", "--forecast", str(path), "--out",
                               str(tmp_path / "out")], capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2, proc.stderr
        line = _one_error_line(proc)
        assert f"{path.name}: not a readable NetCDF file" in line, what


def test_forecast_node_logs_one_line_for_a_bad_netcdf_file(tmp_path: Path) -> None:
    from ros_harness import ros_env, unique_domain

    code = (
        "import sys, rclpy\n"
        "rclpy.init(args=['forecast_node', '--ros-args', '-p', 'source:=[\"' + sys.argv[1] + '\"]'])\n"
        "from drift_forecast.forecast_node import ForecastNode\n"
        "node = ForecastNode(); node.destroy_node(); rclpy.shutdown()\n"
    )
    for what, path in _bad_forecasts(tmp_path).items():
        with unique_domain() as domain:
            proc = _python(code, str(path), env=ros_env(domain))
        assert proc.returncode == 0, proc.stderr
        out = [line for line in (proc.stdout + proc.stderr).splitlines() if line.strip()]
        assert len(out) == 1 and "Traceback" not in proc.stderr, proc.stderr
        assert "[ERROR]" in out[0] and "cannot load source" in out[0] and "not a readable NetCDF file" in out[0], what


# ------------------------------------------------------------------ teardown


def test_close_executor_lets_a_running_callback_finish_before_the_node_goes() -> None:
    """A callback still in the thread pool when the mission ends: no 'never retrieved' at exit (was: every time)."""
    code = (
        "import sys, time\n"
        "import rclpy\n"
        "from rclpy.executors import MultiThreadedExecutor\n"
        "from std_msgs.msg import String\n"
        "from hpf_common.ros.node import close_executor\n"
        "rclpy.init()\n"
        "node = rclpy.create_node('slow_callback')\n"
        "pub = node.create_publisher(String, 'slow_chatter', 10)\n"
        "def slow():\n"
        "    time.sleep(0.4)\n"
        "    pub.publish(String(data='late'))\n"
        "node.create_timer(0.02, slow)\n"
        "executor = MultiThreadedExecutor(num_threads=2)\n"
        "executor.add_node(node)\n"
        "t0 = time.monotonic()\n"
        "while time.monotonic() - t0 < 0.2:\n"
        "    executor.spin_once(timeout_sec=0.02)\n"
        "close_executor(executor, [node])\n"
        "rclpy.try_shutdown()\n"
        "print('closed')\n"
    )
    from ros_harness import ros_env, unique_domain

    with unique_domain() as domain:
        proc = _python(code, env=ros_env(domain), timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "closed"
    assert not [line for line in proc.stderr.splitlines() if any(n in line for n in NOISE)], proc.stderr


@pytest.mark.dds
@pytest.mark.slow
@pytest.mark.parametrize("mode", [[], ["--no-lockstep"]], ids=["lockstep-events-executor", "free-multithreaded"])
def test_short_mission_ends_without_teardown_noise(mode: list[str], tmp_path: Path) -> None:
    from ros_harness import ros_env, unique_domain

    with unique_domain() as domain:
        proc = subprocess.run(
            [sys.executable, "-m", "hpf_bringup.mission", "--time-limit", "2", "--no-bag", "--no-figures",
             "--wall-timeout", "60", "--out", str(tmp_path / "out"), *mode],
            env=ros_env(domain), capture_output=True, text=True, timeout=120,
        )
    assert "[mission] summary:" in proc.stderr, proc.stderr[-3000:]
    noise = [line for line in proc.stderr.splitlines() if any(n in line for n in NOISE)]
    assert not noise, proc.stderr[-3000:]
