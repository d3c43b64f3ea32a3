"""``hpf-mission`` keeps a simulation private: a domain of its own, localhost-only discovery, said in one line.

The DDS test flies a short mission while a probe sits on the domain the caller's environment names: the probe
must see none of the mission's topics, and the mission must say which domain it took.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
from ros_harness import ros_env

MISSION = [sys.executable, "-m", "hpf_bringup.mission"]
DDS_LINE = re.compile(r"\[mission\] DDS: domain (\d+), discovery range (\S+)")


def _args(**kw) -> argparse.Namespace:
    return argparse.Namespace(**{"network": False, "attach": False, "domain": None, **kw})


def test_private_by_default_and_environment_with_network(monkeypatch: pytest.MonkeyPatch) -> None:
    from hpf_bringup.mission import LOCAL_PROFILE, mission_dds
    from hpf_bringup.sweep import DOMAIN_LOCK_DIR

    monkeypatch.setenv("ROS_DOMAIN_ID", "0")
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
    monkeypatch.setenv("ROS_LOCALHOST_ONLY", "0")
    monkeypatch.delenv("FASTRTPS_DEFAULT_PROFILES_FILE", raising=False)
    monkeypatch.delenv("FASTDDS_DEFAULT_PROFILES_FILE", raising=False)
    with mission_dds(_args()) as line:
        domain = int(os.environ["ROS_DOMAIN_ID"])
        profile = os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"]  # the private run's discovery profile
        assert profile.endswith(LOCAL_PROFILE) and Path(profile).is_file() and f"Fast DDS profile {profile}" in line
        assert 1 <= domain <= 100 and os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
        assert "ROS_LOCALHOST_ONLY" not in os.environ
        assert f"domain {domain}, discovery range LOCALHOST" in line
        assert (DOMAIN_LOCK_DIR / f"{domain}.lock").exists()
        with mission_dds(_args()):  # a second mission on this machine takes another domain
            assert int(os.environ["ROS_DOMAIN_ID"]) != domain
    assert "FASTRTPS_DEFAULT_PROFILES_FILE" not in os.environ  # restored when the run ends
    with mission_dds(_args(domain=7)) as line:
        assert os.environ["ROS_DOMAIN_ID"] == "7" and "LOCALHOST" in line
    monkeypatch.setenv("FASTRTPS_DEFAULT_PROFILES_FILE", "/users/own.xml")  # the user's profile is kept
    with mission_dds(_args()) as line:
        assert os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] == "/users/own.xml" and "/users/own.xml" in line
    monkeypatch.delenv("FASTRTPS_DEFAULT_PROFILES_FILE")
    monkeypatch.setenv("ROS_DOMAIN_ID", "33")
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
    for args in (_args(network=True), _args(attach=True)):
        with mission_dds(args) as line:
            assert os.environ["ROS_DOMAIN_ID"] == "33" and os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"
            assert "FASTRTPS_DEFAULT_PROFILES_FILE" not in os.environ  # the network's discovery is the user's
            assert "domain 33, discovery range SUBNET, from the environment" in line


@pytest.mark.dds
@pytest.mark.slow
def test_a_mission_is_invisible_on_the_callers_domain(ros_domain: int, rclpy_context, tmp_path: Path) -> None:
    from rclpy.node import Node

    probe = Node("private_probe", context=rclpy_context)
    proc = subprocess.Popen([*MISSION, "--time-limit", "20", "--no-figures", "--no-bag", "--out", str(tmp_path / "m")],
                            env=ros_env(ros_domain), stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    assert proc.stderr is not None
    lines = []
    seen: set[str] = set()
    try:
        first = proc.stderr.readline()
        lines.append(first)
        m = DDS_LINE.search(first)
        assert m, first  # the first line says where the mission runs
        assert int(m.group(1)) != ros_domain and m.group(2) == "LOCALHOST"
        deadline = time.monotonic() + 120
        for line in proc.stderr:  # until the vehicle flies (a lockstep flight of 20 s may end before a progress line)
            lines.append(line)
            seen |= {t for t, _ in probe.get_topic_names_and_types()}
            if "sim t=" in line or "[mission] outcome:" in line or time.monotonic() > deadline:
                break
        for _ in range(10):
            seen |= {t for t, _ in probe.get_topic_names_and_types()}
            time.sleep(0.1)
        proc.wait(120)
    finally:
        if proc.poll() is None:
            proc.kill()
        probe.destroy_node()
    text = "".join(lines)
    assert any("sim t=" in line or "20 s of sim time passed" in line for line in lines), text[-2000:]  # it flew
    mission_topics = {"/uav/odom", "/hpf/guidance", "/goal_pose", "/drift/templates", "/uav/cmd", "/map"}
    assert not (seen & mission_topics), f"the caller's domain saw {sorted(seen & mission_topics)}"


@pytest.mark.dds
@pytest.mark.parametrize("which", ["shipped", "malformed"])
def test_the_private_discovery_profile_is_one_fast_dds_loads(which: str, ros_domain: int, tmp_path: Path) -> None:
    """Fast DDS parses the shipped profile without an error (the check fails on a malformed copy), and it holds the
    discovery settings its comment documents: 50 initial announcements 0.1 s apart, a lease announcement every 0.5 s."""
    import xml.etree.ElementTree as ET

    from hpf_bringup.mission import LOCAL_PROFILE
    from hpf_bringup.scenario import share_dir

    shipped = share_dir("hpf_bringup") / "config" / LOCAL_PROFILE
    ns = {"p": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    disc = ET.parse(shipped).getroot().find("p:participant/p:rtps/p:builtin/p:discovery_config", ns)
    assert disc is not None
    assert disc.findtext("p:initialAnnouncements/p:count", namespaces=ns) == "50"
    assert disc.findtext("p:initialAnnouncements/p:period/p:nanosec", namespaces=ns) == "100000000"
    assert disc.findtext("p:leaseAnnouncement/p:nanosec", namespaces=ns) == "500000000"
    path = shipped
    if which == "malformed":
        path = tmp_path / "bad.xml"
        path.write_text(shipped.read_text().replace("<count>50</count>", "<count>fifty</count>"))
    env = {**ros_env(ros_domain), "FASTRTPS_DEFAULT_PROFILES_FILE": str(path)}
    code = ("import rclpy; rclpy.init(); n = rclpy.create_node('probe'); print('made'); n.destroy_node();"
            " rclpy.shutdown()")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "made" in out.stdout, out.stderr[-2000:]
    said = out.stdout + out.stderr  # Fast DDS's log goes to stdout
    assert ("XMLPARSER" in said and "Error" in said) == (which == "malformed"), said[-2000:]
