"""``hpf-plan`` end to end as a subprocess: exit 0 with files and keys, exit 2 with one line and no files."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REQUIRED_KEYS = {
    "path", "length_m", "cost_U", "flight_time_s", "solve_seconds", "converged", "iterations", "residual",
    "segments", "breakaway_points", "utility", "airspeed_mps", "grid",
}


def _run(args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    cmd = [sys.executable, "-c", "import sys; from hpf_planner.cli import main; sys.exit(main())", *args]
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=120)


def test_cli_open_map_plan_writes_json_and_png(tmp_path: Path) -> None:
    out = tmp_path / "o"
    r = _run(["--size", "400", "300", "--resolution", "10", "--drift", "vortex:direction=cw,strength=5",
              "--start", "30", "150", "--goal", "370", "150", "--out", str(out), "-q"], tmp_path)
    assert r.returncode == 0, r.stderr
    data = json.loads((out / "plan.json").read_text())
    assert REQUIRED_KEYS <= set(data)
    assert (out / "plan.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    path = np.asarray(data["path"])
    assert path.shape[1] == 2 and np.allclose(path[0], [30.0, 150.0])  # starts at --start, ends at --goal
    assert np.allclose(path[-1], [370.0, 150.0])
    assert data["converged"] is True and data["reached"] is True
    (seg,) = data["segments"]
    assert (seg["template"], seg["start_index"], seg["end_index"]) == (0, 0, len(path) - 1)
    # one template, no wait: the arrival is the airborne time, and the plan's times are its own pass times
    assert data["wait_s"] == 0.0 and data["arrival_time_s"] == pytest.approx(data["airborne_s"])
    assert data["arrival_time_s"] == pytest.approx(data["pass_times_s"][-1] - data["pass_times_s"][0])
    assert data["breakaway_points"] == []
    assert data["grid"]["shape"] == [30, 40] and data["grid"]["resolution_m"] == 10.0
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1).sum()
    assert data["length_m"] == pytest.approx(seg)
    # cw vortex around (200, 150): the flow is eastward NORTH of the centre, the path rides it
    assert np.mean(path[:, 1]) > 150.0
    assert not list(tmp_path.glob(".hpf-plan-*"))  # the temporary folder is gone


def test_cli_map_yaml_and_npz_drift(tmp_path: Path) -> None:
    from drift_forecast.maps import occupancy_from_boxes, save_map_yaml
    from hpf_common.grid import GridSpec

    grid = GridSpec.square((0.0, 0.0), 10.0, (30, 30))
    yaml_path = save_map_yaml(tmp_path / "m.yaml", occupancy_from_boxes(grid, [(120.0, 60.0, 180.0, 240.0)]))
    x = np.arange(16) * 20.0 + 10.0
    y = np.arange(16) * 20.0 + 10.0
    np.savez(tmp_path / "wind.npz", x=x, y=y, u=np.full((16, 16), 4.0), v=np.full((16, 16), 1.0))
    r = _run(["--map", str(yaml_path), "--drift", str(tmp_path / "wind.npz"), "--utility", "ground-speed",
              "--airspeed", "12", "--start", "40", "150", "--goal", "260", "150", "--out", str(tmp_path / "o"),
              "--no-plot"], tmp_path)
    assert r.returncode == 0, r.stderr
    data = json.loads((tmp_path / "o" / "plan.json").read_text())
    assert data["utility"] == "ground-speed" and data["airspeed_mps"] == 12.0
    assert data["flight_time_s"] > 0 and not (tmp_path / "o" / "plan.png").exists()
    assert "wrote" in r.stderr  # the summary line


def test_cli_several_templates_give_the_breakaway_plan(tmp_path: Path) -> None:
    # template 0 (from t=0): a strong headwind along the route; template 1 (from t=600 s): calm.
    # The stitched plan is the sec. IV one: segments cover the whole path, each on a template.
    r = _run(["--size", "300", "300", "--resolution", "10", "--drift", "uniform:u=3,v=0", "--drift",
              "vortex:direction=ccw", "--template-times", "0", "600", "--out", str(tmp_path / "o"), "--no-plot"],
             tmp_path)
    assert r.returncode == 0, r.stderr
    data = json.loads((tmp_path / "o" / "plan.json").read_text())
    assert data["template_times"] == [0.0, 600.0] and data["templates_used"] == 2
    assert data["breakaway_mode"] == "time-aware" and len(data["policies"]) == 2
    segs = data["segments"]
    assert segs[0]["start_index"] == 0 and segs[-1]["end_index"] == len(data["path"]) - 1
    assert all(a["end_index"] == b["start_index"] for a, b in zip(segs, segs[1:]))
    assert len(data["breakaway_points"]) == len(segs) - 1
    assert data["reached"] is True
    times = data["pass_times_s"]
    assert len(times) == len(data["path"]) and all(b >= a for a, b in zip(times, times[1:]))


@pytest.mark.parametrize(
    "args, message",
    [
        (["--start", "210", "600"], "start [210.0, 600.0] is inside an obstacle"),
        (["--goal", "5000", "10"], "goal [5000.0, 10.0] is outside the map"),
        (["--drift", "vortex:direction=sideways"], "sideways"),
        (["--drift", "tornado"], "tornado"),
        (["--drift", "missing.npz"], "missing.npz"),
        (["--map", "nowhere.yaml"], "nowhere.yaml"),
        (["--utility", "fastest"], "fastest"),
        (["--airspeed", "-3"], "airspeed"),
        (["--drift-weight", "2"], "drift_weight"),
        (["--size", "100", "100", "--resolution", "7"], "multiple"),
        (["--drift", "uniform:u=1", "--template-times", "0", "5"], "template-times"),
        (["--start", "1"], "--start"),
    ],
)
def test_cli_bad_input_exit_2_one_line_nothing_written(tmp_path: Path, args: list[str], message: str) -> None:
    out = tmp_path / "o"
    r = _run([*args, "--out", str(out)], tmp_path)
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("error: ") and message in lines[0], lines[0]
    assert not out.exists()
    assert not list(tmp_path.glob(".hpf-plan-*"))


def test_cli_help_mentions_breakaway_and_scenarios(tmp_path: Path) -> None:
    r = _run(["--help"], tmp_path)
    assert r.returncode == 0
    assert "breakaway plan" in r.stdout and "double-gyre" in r.stdout and "TOWARD" in r.stdout


def test_cli_inflation_radius_keeps_the_path_off_the_obstacle(tmp_path: Path) -> None:
    from drift_forecast.maps import occupancy_from_boxes, save_map_yaml
    from hpf_common.grid import GridSpec

    grid = GridSpec.square((0.0, 0.0), 10.0, (40, 40))
    yaml_path = save_map_yaml(tmp_path / "m.yaml", occupancy_from_boxes(grid, [(150.0, 100.0, 250.0, 300.0)]))
    common = ["--map", str(yaml_path), "--drift", "uniform:u=3,v=0", "--start", "40", "200", "--goal", "360", "200"]
    clearances = {}
    for radius in ("0", "40"):
        r = _run([*common, "--inflation-radius", radius, "--out", str(tmp_path / radius), "-q"], tmp_path)
        assert r.returncode == 0, r.stderr
        data = json.loads((tmp_path / radius / "plan.json").read_text())
        assert data["reached"] is True and data["inflation_radius_m"] == float(radius)
        clearances[radius] = data["min_clearance_m"]
    assert clearances["0"] < 20.0  # the bare field's path hugs the box's corner
    assert clearances["40"] >= 40.0 - 1e-6  # every point of the path, its ends included, at least 40 m clear
    r = _run([*common, "--inflation-radius", "-5", "--out", str(tmp_path / "bad")], tmp_path)
    assert r.returncode == 2 and "inflation radius" in r.stderr and not (tmp_path / "bad").exists()
