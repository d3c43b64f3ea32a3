"""Docker image, compose file and launch file: linted, and consistent with what hpf-mission runs.

No Docker engine runs here, so the files are checked statically: hadolint (from the package
registry) on the Dockerfile, the compose services against the mission's node list, the
launch file's node list against the same, and the image's pins against requirements.txt.
"""

from __future__ import annotations

import ast
import re
import shutil
import subprocess
import sys
from pathlib import Path

import yaml
from hpf_bringup.scenario import NODES
from ros_harness import REPO

DOCKERFILE = REPO / "docker" / "Dockerfile"
COMPOSE = REPO / "docker" / "compose.yaml"
LAUNCH = REPO / "src" / "hpf_bringup" / "launch" / "mission.launch.py"


def _pins(path: Path) -> dict[str, str]:
    pins = {}
    for line in path.read_text().splitlines():
        m = re.match(r"^([A-Za-z0-9_.\-\[\]]+)==(\S+)$", line.strip())
        if m:
            pins[m.group(1).lower()] = m.group(2)
    return pins


def test_hadolint_passes() -> None:
    hadolint = shutil.which("hadolint") or str(Path(sys.executable).parent / "hadolint")
    proc = subprocess.run([hadolint, "--config", str(REPO / ".hadolint.yaml"), str(DOCKERFILE)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_dockerfile_steps_match_the_readme() -> None:
    text = DOCKERFILE.read_text()
    assert text.startswith("#") and re.search(r"^FROM ros:jazzy", text, re.M)
    assert "requirements-ros.txt" in text and "colcon build" in text
    assert '"hpf-mission"' in text  # the image's command is the README's main job
    readme = (REPO / "README.md").read_text()
    assert "colcon build" in readme and "hpf-mission" in readme
    # the image installs exactly requirements.txt's pins for the libraries it takes from pip
    ros_pins, all_pins = _pins(REPO / "requirements-ros.txt"), _pins(REPO / "requirements.txt")
    assert ros_pins and all(all_pins.get(k) == v for k, v in ros_pins.items()), ros_pins


def test_compose_has_one_service_per_node() -> None:
    doc = yaml.safe_load(COMPOSE.read_text())
    services = doc["services"]
    commands = {name: " ".join(svc["command"]) for name, svc in services.items()}
    for pkg, exe, _ in NODES:
        assert any(f"ros2 run {pkg} {exe}" in c for c in commands.values()), f"no service runs {pkg}/{exe}"
    for name, svc in services.items():
        env = svc.get("environment", {})
        assert "ROS_DOMAIN_ID" in env and svc.get("network_mode") == "host", name  # one DDS domain
    assert "--attach" in commands["mission"]


def test_launch_file_starts_what_hpf_mission_starts() -> None:
    tree = ast.parse(LAUNCH.read_text())
    nodes = next(ast.literal_eval(n.value) for n in ast.walk(tree)
                 if isinstance(n, ast.Assign) and getattr(n.targets[0], "id", "") == "NODES")
    assert list(nodes) == [(pkg, exe) for pkg, exe, _ in NODES]
    assert "allow_substs=True" in LAUNCH.read_text()  # same $(find-pkg-share) files as hpf-mission
