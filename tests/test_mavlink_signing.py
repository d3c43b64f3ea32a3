"""MAVLink 2 signing between mavlink_bridge_node and a real peer: MAVProxy with its ``signing`` module.

The bridge runs in ``gcs`` mode with a key file; MAVProxy (headless, as in
``test_mavproxy_gcs.py``) gets the same passphrase with ``signing key PASSPHRASE`` and
``set allow_unsigned 0`` before its main loop reads a frame. A UDP relay between the two
keeps every datagram, so the test checks the real bytes: every frame the bridge sends is
signed with the key, MAVProxy's frames are accepted and bring the link up, and MAVProxy's
captured frames sent again later are dropped as replayed without bringing it back up.
MAVProxy with another key, then with none, gets nothing accepted, and accepts nothing.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import select
import signal
import socket
import subprocess
import threading
from pathlib import Path

import pytest
from ros_harness import VENV_BIN, ros_env
from test_mavlink_dds import BRIDGE, RosSide, free_udp_port, last_status

MAVPROXY = VENV_BIN / "mavproxy.py"
PASSPHRASE = "hpf-nav-signing-test"
KEY = hashlib.sha256(PASSPHRASE.encode()).digest()  # what MAVProxy's 'signing key PASSPHRASE' uses
LINK_ID = 5
#: MAVProxy's HEARTBEAT rate (its --heartbeat-rate; 1 Hz by default): its frames are what the bridge counts
MAVPROXY_HEARTBEAT_HZ = 4.0

pytestmark = pytest.mark.dds
needs_mavproxy = pytest.mark.skipif(not MAVPROXY.exists(), reason="MAVProxy is not installed in the venv")


def write_key(tmp_path: Path, mode: int = 0o600) -> Path:
    path = tmp_path / "mavlink.key"
    path.write_text(KEY.hex() + "\n")
    path.chmod(mode)
    return path


def signed_with(frame: bytes, key: bytes) -> bool:
    """A MAVLink 2 frame with the signed flag whose signature is right for ``key``."""
    return len(frame) > 25 and frame[0] == 0xFD and bool(frame[2] & 0x01) and \
        hashlib.sha256(key + frame[:-6]).digest()[:6] == frame[-6:]


class Relay:
    """UDP between the bridge (``udpout`` to :attr:`port`) and MAVProxy (``udpin`` on ``gcs_port``), keeping all."""

    def __init__(self, gcs_port: int):
        self.gcs = ("127.0.0.1", gcs_port)
        self.vehicle_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicle_side.bind(("127.0.0.1", 0))
        self.port = self.vehicle_side.getsockname()[1]
        self.gcs_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.gcs_side.bind(("127.0.0.1", 0))
        self.bridge: tuple[str, int] | None = None
        self.from_bridge: list[bytes] = []
        self.from_gcs: list[bytes] = []
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self.vehicle_side, self.gcs_side], [], [], 0.05)
            for sock in ready:
                with contextlib.suppress(OSError):  # a peer that is gone: ICMP errors surface here
                    data, addr = sock.recvfrom(65535)
                    with self.lock:
                        if sock is self.vehicle_side:
                            self.bridge = addr
                            self.from_bridge.append(data)
                            self.gcs_side.sendto(data, self.gcs)
                        else:
                            self.from_gcs.append(data)
                            if self.bridge is not None:
                                self.vehicle_side.sendto(data, self.bridge)

    def replay(self, datagrams: list[bytes]) -> None:
        """Send captured datagrams to the bridge again, from where MAVProxy's came."""
        assert self.bridge is not None
        for data in datagrams:
            self.vehicle_side.sendto(data, self.bridge)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.vehicle_side.close()
        self.gcs_side.close()


class MavProxy:
    """MAVProxy, headless, on ``udpin:127.0.0.1:PORT``; ``commands`` run before its main loop reads a frame.

    It beats at ``MAVPROXY_HEARTBEAT_HZ``; it reads its commands from a pipe, and the end of that input ends it
    (:meth:`stop`: MAVProxy does not exit on SIGTERM).
    """

    def __init__(self, port: int, tmp_path: Path, env: dict[str, str], commands: list[str], name: str):
        self.log_path = tmp_path / f"{name}.log"
        self._log = open(self.log_path, "w+b")
        argv = [str(VENV_BIN / "python"), str(MAVPROXY), f"--master=udpin:127.0.0.1:{port}", "--no-state",
                "--default-modules=", "--mav20", "--source-system=255", f"--heartbeat-rate={MAVPROXY_HEARTBEAT_HZ}"]
        if commands:
            argv.append("--cmd=" + ";".join(commands))
        self.proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=self._log, stderr=subprocess.STDOUT,
                                     cwd=tmp_path, env=env, start_new_session=True)

    def output(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def ask(self, command: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write((command + "\n").encode())
        self.proc.stdin.flush()

    def rejected(self) -> int:
        """Frames MAVProxy refused for their signature, by its ``link`` command (-1 before it answered)."""
        counts = re.findall(r"unsigned \d+ reject (\d+)", self.output())
        return int(counts[-1]) if counts else -1

    def stop(self) -> None:
        """End of input (as ``test_mavproxy_gcs.py`` ends it); SIGKILL if it is still there 10 s later."""
        if self.proc.poll() is None:
            with contextlib.suppress(OSError):
                assert self.proc.stdin is not None
                self.proc.stdin.close()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
        self._log.close()


def start_bridge(launch, key_file: Path, port: int):
    return launch([BRIDGE, "--ros-args", "-p", "mode:=gcs", "-p", f"connection:=udpout:127.0.0.1:{port}",
                   "-p", f"signing_key_file:={key_file}", "-p", f"signing_link_id:={LINK_ID}",
                   "-p", "heartbeat_rate_hz:=4.0", "-p", "link_timeout_s:=1.0"], name="bridge-signed")


def counts(status: dict[str, str]) -> tuple[int, ...]:
    return tuple(int(status.get(k, -1)) for k in ("rx_signed", "rx_unsigned", "rx_bad_signature", "rx_replayed"))


@pytest.mark.slow
@needs_mavproxy
def test_mavlink_signing_mavproxy_and_the_bridge_accept_each_other_and_replays_are_dropped(
        launch, ros_domain, rclpy_context, tmp_path) -> None:
    gcs_port = free_udp_port()
    relay = Relay(gcs_port)
    gcs = MavProxy(gcs_port, tmp_path, ros_env(ros_domain), ["module load signing", "set allow_unsigned 0",
                                                             f"signing key {PASSPHRASE}"], "mavproxy-key")
    bridge = start_bridge(launch, write_key(tmp_path), relay.port)
    ros = RosSide(rclpy_context)
    try:
        # The bridge's signed frames are accepted by a MAVProxy that refuses anything unsigned ...
        ros.wait(lambda: "Detected vehicle 1:1" in gcs.output(), 30,
                 f"MAVProxy to detect the signed vehicle\n{gcs.output()}\n{bridge.output()}")
        # ... and MAVProxy's signed frames by the bridge: the link is up on its signed HEARTBEATs.
        ros.wait(lambda: last_status(ros).get("link_up") == "True", 15, f"link up ({bridge.output()})")
        st = last_status(ros)
        signed, unsigned, bad, replayed = counts(st)
        assert st["signing"] == "True" and signed > 0 and int(st["rx_heartbeats"]) > 0, st
        assert (unsigned, bad, replayed) == (0, 0, 0), st
        assert "signing on (link id 5)" in bridge.output()
        gcs.ask("link")
        ros.wait(lambda: gcs.rejected() >= 0, 10, f"MAVProxy's link report ({gcs.output()})")
        assert gcs.rejected() == 0, gcs.output()
        ros.wait(lambda: len(relay.from_gcs) >= 2 and len(relay.from_bridge) >= 10, 10,  # both beat at 4 Hz
                 "two of MAVProxy's frames and ten of the bridge's")
        with relay.lock:
            from_bridge, from_gcs = list(relay.from_bridge), list(relay.from_gcs)
        # Every frame the bridge sent is signed with the key and carries signing_link_id; so are MAVProxy's.
        assert len(from_bridge) >= 10 and all(signed_with(d, KEY) and d[-13] == LINK_ID for d in from_bridge)
        assert len(from_gcs) >= 2 and all(signed_with(d, KEY) for d in from_gcs)

        # MAVProxy goes away; the link goes down; its captured frames come back later: dropped as replayed.
        gcs.stop()
        ros.wait(lambda: last_status(ros).get("link_up") == "False", 10, "link down after MAVProxy left")
        ros.spin_for(1.5)  # a status period more: the counts settle (a frame in flight when MAVProxy left counts)
        ros.wait(lambda: last_status(ros).get("link_up") == "False", 10, "link still down")
        before = counts(last_status(ros))
        heartbeats = int(last_status(ros)["rx_heartbeats"])
        for _ in range(3):
            relay.replay(from_gcs)
            ros.spin_for(0.5)
        ros.wait(lambda: counts(last_status(ros))[3] >= before[3] + 3 * len(from_gcs), 10,
                 f"the replayed frames counted ({last_status(ros)})")
        ros.spin_for(1.2)  # longer than the status period: the link would show up by now
        st = last_status(ros)
        assert st["link_up"] == "False" and int(st["rx_heartbeats"]) == heartbeats, st
        assert counts(st)[:3] == before[:3], (before, st)  # nothing accepted, nothing else counted
        assert int(st["dropped"]) >= 3 * len(from_gcs) and "replayed" in st["last_error"], st
        assert "replayed" in st["message"], st["message"]
        assert bridge.alive()
    finally:
        gcs.stop()
        ros.close()
        relay.close()


@pytest.mark.slow
@needs_mavproxy
def test_mavlink_signing_mavproxy_with_another_key_or_none_gets_nothing_accepted(
        launch, ros_domain, rclpy_context, tmp_path) -> None:
    gcs_port = free_udp_port()
    gcs = MavProxy(gcs_port, tmp_path, ros_env(ros_domain), ["module load signing", "set allow_unsigned 0",
                                                             "signing key another-passphrase"], "mavproxy-other")
    bridge = start_bridge(launch, write_key(tmp_path), gcs_port)
    ros = RosSide(rclpy_context)
    try:
        # Another key: the bridge counts MAVProxy's frames as wrongly signed, and MAVProxy refuses the bridge's.
        ros.wait(lambda: counts(last_status(ros))[2] >= 3, 30,
                 f"wrongly signed frames counted ({last_status(ros)}; {bridge.output()}; {gcs.output()})")
        gcs.ask("link")
        ros.wait(lambda: gcs.rejected() > 0, 10, f"MAVProxy to report rejected frames ({gcs.output()})")
        st = last_status(ros)
        assert "Detected vehicle" not in gcs.output(), gcs.output()
        assert st["link_up"] == "False" and int(st["rx_heartbeats"]) == 0 and int(st["rx_messages"]) == 0, st
        assert counts(st)[0] == 0 and counts(st)[1] == 0, st

        # No key at all (the same MAVProxy, signing disabled): unsigned, dropped and counted.
        gcs.ask("signing disable")
        ros.wait(lambda: counts(last_status(ros))[1] >= 3, 15, f"unsigned frames counted ({last_status(ros)})")
        st = last_status(ros)
        assert st["link_up"] == "False" and int(st["rx_heartbeats"]) == 0 and counts(st)[0] == 0, st
        assert int(st["level"]) == 1 and "dropped unsigned/wrongly signed/replayed" in st["message"], st
        assert bridge.alive() and "MAVLink link up" not in bridge.output()
    finally:
        gcs.stop()
        ros.close()


@pytest.mark.parametrize(
    ("mode", "reason"),
    [(0o644, "has mode 0644; it must be 0600 or stricter"), (None, "does not exist")],
    ids=["readable by others", "missing"],
)
def test_mavlink_signing_bridge_refuses_a_bad_key_file_with_one_line(ros_domain, tmp_path, mode, reason) -> None:
    path = write_key(tmp_path, mode) if mode is not None else tmp_path / "missing.key"
    proc = subprocess.run([BRIDGE, "--ros-args", "-p", "mode:=offboard", "-p", f"signing_key_file:={path}"],
                          env=ros_env(ros_domain), capture_output=True, text=True, timeout=60)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 2, out
    assert "cannot start: signing_key_file" in out and reason in out and "Traceback" not in out, out
    assert KEY.hex() not in out
    assert len([line for line in out.splitlines() if "cannot start" in line]) == 1, out


def test_mavlink_signing_off_warns_once_in_offboard_mode(launch, rclpy_context) -> None:
    port = free_udp_port()
    bridge = launch([BRIDGE, "--ros-args", "-p", "mode:=offboard", "-p", f"connection:=udpin:127.0.0.1:{port}"],
                    name="bridge-unsigned")
    ros = RosSide(rclpy_context)
    try:
        ros.wait(lambda: len(ros.status) >= 2, 30, f"two mavlink/status reports ({bridge.output()})")
        assert last_status(ros)["signing"] == "False"
        out = bridge.output()
        assert out.count("MAVLink signing is off") == 1 and "WARN" in out.split("MAVLink signing is off")[0][-80:], out
    finally:
        ros.close()
