"""hpf-mission refuses a bad scenario file, map or forecast with one line and exit 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

MISSION = [sys.executable, "-m", "hpf_bringup.mission"]


def _run(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([*MISSION, *args], cwd=cwd, capture_output=True, text=True, timeout=120)


def _assert_one_line_error(proc: subprocess.CompletedProcess, needle: str) -> None:
    assert proc.returncode == 2, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("error: ") and needle in lines[0], lines[0]


def test_builtin_scenarios_load_and_validate() -> None:
    from hpf_bringup.ros_mission import check_inputs
    from hpf_bringup.scenario import list_scenarios, load_scenario

    names = list_scenarios()
    assert {"ccw_vortex", "cw_vortex", "random_field", "two_templates", "climb_3d", "double_gyre"} <= set(names)
    for name in names:
        sc = load_scenario(name)
        assert sc.description
        assert "$(find-pkg-share" not in str(sc.parameters)
        maps = sc.node_parameters("map_node")
        map_file = maps.get("yaml_filename") or maps.get("terrain_filename")  # a 2-D map or a 3-D terrain
        assert map_file and Path(map_file).is_file(), name
        assert sc.node_parameters("planner_node")["use_sim_time"] is True
        check_inputs(sc)  # map, forecast, goal and start are all usable


def test_unknown_scenario(tmp_path: Path) -> None:
    _assert_one_line_error(_run("--scenario", "no_such_scenario", "--out", str(tmp_path / "o"), cwd=tmp_path),
                           "unknown scenario")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        ("map_node: [1, 2\n", "not valid YAML"),
        ("map_node:\n  yaml_filename: x\n", "ros__parameters"),
        ("typo_node:\n  ros__parameters: {}\n", "unknown node section"),
    ],
)
def test_bad_scenario_file(tmp_path: Path, content: str, needle: str) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(content)
    _assert_one_line_error(_run("--scenario", str(bad), "--out", str(tmp_path / "o"), cwd=tmp_path), needle)


def test_bad_map(tmp_path: Path) -> None:
    (tmp_path / "m.yaml").write_text(
        "image: missing.pgm\nresolution: 5.0\norigin: [0, 0, 0]\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    _assert_one_line_error(_run("--map", str(tmp_path / "m.yaml"), "--out", str(tmp_path / "o"), cwd=tmp_path),
                           "missing.pgm")


def test_bad_forecast_and_goal(tmp_path: Path) -> None:
    _assert_one_line_error(_run("--forecast", "vortex:direction=sideways", "--out", str(tmp_path / "o"), cwd=tmp_path),
                           "direction")
    _assert_one_line_error(_run("--goal", "5000", "5000", "--out", str(tmp_path / "o"), cwd=tmp_path), "goal")
    # (250, 600) lies inside the demo map's first obstacle block
    _assert_one_line_error(_run("--goal", "250", "600", "--out", str(tmp_path / "o"), cwd=tmp_path), "goal")


def test_params_file_is_what_the_nodes_read(tmp_path: Path) -> None:
    from hpf_bringup.scenario import load_scenario

    sc = load_scenario("two_templates").with_overrides({"simulator_node": {"real_time_factor": 2.0}})
    doc = yaml.safe_load(sc.write_params_file(tmp_path / "p.yaml").read_text())
    assert doc["forecast_node"]["ros__parameters"]["template_times_s"] == [0.0, 40.0]
    assert doc["simulator_node"]["ros__parameters"]["real_time_factor"] == 2.0
    assert doc["/**"]["ros__parameters"]["use_sim_time"] is True


def test_stale_parameter_name(tmp_path: Path) -> None:
    """A key renamed since the file was written is refused before any node starts (rclpy would ignore it)."""
    from hpf_bringup.scenario import scenario_dir

    text = (scenario_dir() / "two_templates.yaml").read_text()
    assert "    cruise_airspeed_mps: 15.0\n" in text
    stale = tmp_path / "two_templates.yaml"
    stale.write_text(text.replace("    cruise_airspeed_mps: 15.0\n", "    cruise_airspeed: 15.0\n"))
    proc = _run("--scenario", str(stale), "--no-figures", "--out", str(tmp_path / "o"), cwd=tmp_path)
    _assert_one_line_error(proc, "scenario two_templates: planner_node has no parameter 'cruise_airspeed' "
                                 "(did you mean 'cruise_airspeed_mps'?)")
    assert not (tmp_path / "o").exists()  # nothing started, nothing written
