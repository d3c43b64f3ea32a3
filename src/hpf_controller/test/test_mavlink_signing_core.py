"""MAVLink 2 signing, ROS-free: the key file's checks, the per-frame verdicts, and a signed link over loopback UDP."""

from __future__ import annotations

import hashlib
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from hpf_controller.mavlink.signing import NEW_STREAM_WINDOW, signing_timestamp

from hpf_controller import mavlink as ml

os.environ.setdefault("MAVLINK20", "1")  # this file's pymavlink peers speak MAVLink 2
mavlink = ml.mavlink
PASSPHRASE = "hpf-nav-test-key"
KEY = hashlib.sha256(PASSPHRASE.encode()).digest()
OTHER_KEY = hashlib.sha256(b"not-the-key").digest()
HEX = KEY.hex()


# ----------------------------------------------------------------------------- the key file


def key_file(tmp_path: Path, content: bytes | str = HEX + "\n", mode: int = 0o600, name: str = "mavlink.key") -> Path:
    path = tmp_path / name
    path.write_bytes(content.encode() if isinstance(content, str) else content)
    path.chmod(mode)
    return path


@pytest.mark.parametrize(
    ("content", "mode"),
    [
        (HEX + "\n", 0o600),  # what `python -m hpf_controller.mavlink` and `sha256sum | cut -c1-64` write
        (HEX, 0o600),  # no newline
        (HEX.upper() + "\r\n", 0o600),
        (HEX + "\n", 0o400),  # read-only for the owner is stricter than 0600
    ],
    ids=["hex and newline", "hex", "upper case and CRLF", "mode 0400"],
)
def test_mavlink_signing_key_file_accepted(tmp_path, content, mode) -> None:
    assert ml.load_key_file(key_file(tmp_path, content, mode)) == KEY


@pytest.mark.parametrize(
    ("name", "content", "mode", "reason"),
    [
        ("readable by the group and others", HEX, 0o644, "has mode 0644; it must be 0600 or stricter"),
        ("readable by the group", HEX, 0o640, "has mode 0640; it must be 0600 or stricter"),
        ("writable by others", HEX, 0o602, "has mode 0602"),
        ("executable", HEX, 0o700, "has mode 0700"),
        ("63 hex digits", HEX[:-1], 0o600, "must hold the 32-byte key as 64 hexadecimal digits"),
        ("66 hex digits", HEX + "ab", 0o600, "64 hexadecimal digits"),
        ("the 32 raw bytes", KEY, 0o600, "64 hexadecimal digits"),
        ("not hexadecimal", "g" * 64, 0o600, "64 hexadecimal digits"),
        ("two lines", HEX + "\n" + HEX + "\n", 0o600, "64 hexadecimal digits"),
        ("the passphrase itself", PASSPHRASE + "\n", 0o600, "64 hexadecimal digits"),
        ("empty", "", 0o600, "64 hexadecimal digits"),
        ("all zero", "0" * 64, 0o600, "all-zero key"),
    ],
)
def test_mavlink_signing_key_file_refused(tmp_path, name, content, mode, reason) -> None:
    path = key_file(tmp_path, content, mode)
    with pytest.raises(ValueError, match=reason) as err:
        ml.load_key_file(path)
    assert str(path) in str(err.value) and "signing_key_file" in str(err.value), name
    assert HEX not in str(err.value)  # the error never shows the key


def test_mavlink_signing_key_file_missing_relative_or_not_a_file(tmp_path) -> None:
    with pytest.raises(ValueError, match="does not exist"):
        ml.load_key_file(tmp_path / "missing.key")
    with pytest.raises(ValueError, match="must be an absolute path"):
        ml.load_key_file("mavlink.key")
    folder = tmp_path / "folder"
    folder.mkdir(mode=0o700)
    with pytest.raises(ValueError, match="is not a regular file"):
        ml.load_key_file(folder)


def test_mavlink_signing_key_from_passphrase_is_mavproxys() -> None:
    from MAVProxy.modules.mavproxy_signing import SigningModule

    assert ml.key_from_passphrase(PASSPHRASE) == KEY == SigningModule.passphrase_to_key(None, PASSPHRASE)
    for bad in ("", "two words", "caf\u00e9"):
        with pytest.raises(ValueError, match="one non-empty word of ASCII"):
            ml.key_from_passphrase(bad)


def test_mavlink_signing_write_key_file_then_load(tmp_path) -> None:
    path = tmp_path / "k"
    ml.write_key_file(path, KEY)
    assert path.stat().st_mode & 0o777 == 0o600 and path.read_text() == HEX + "\n"
    assert ml.load_key_file(path) == KEY
    with pytest.raises(FileExistsError):
        ml.write_key_file(path, OTHER_KEY)
    assert ml.load_key_file(path) == KEY


def test_mavlink_signing_key_file_command(tmp_path) -> None:
    path = tmp_path / "cli.key"
    run = [sys.executable, "-m", "hpf_controller.mavlink", str(path)]
    done = subprocess.run(run, input=PASSPHRASE + "\n", capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert path.stat().st_mode & 0o777 == 0o600 and ml.load_key_file(path) == KEY
    again = subprocess.run(run, input="other\n", capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and again.stderr.startswith("error:") and ml.load_key_file(path) == KEY


def test_mavlink_signing_bridge_config(tmp_path) -> None:
    assert ml.BridgeConfig().link().signing is None
    good = key_file(tmp_path)
    link = ml.BridgeConfig(mode="offboard", signing_key_file=str(good), signing_link_id=7).link()
    assert link.signing is not None and link.signing.key == KEY and link.signing.link_id == 7
    assert HEX not in repr(link) and "key" not in repr(link.signing)
    with pytest.raises(ValueError, match="signing_key_file must be '' .* or an absolute path"):
        ml.BridgeConfig(signing_key_file="mavlink.key")
    with pytest.raises(ValueError, match="signing_link_id must be in 0..255"):
        ml.BridgeConfig(signing_link_id=256)
    bad = key_file(tmp_path, mode=0o644, name="open.key")
    cfg = ml.BridgeConfig(signing_key_file=str(bad))  # the file is read by link(), once, when the link is made
    with pytest.raises(ValueError, match="has mode 0644"):
        cfg.link()


# ----------------------------------------------------------------------------- what the link does with each frame


class _Wire:
    """Stands in for a pymavlink connection: a real parser, and what is written to it kept as frames."""

    def __init__(self) -> None:
        self.sent: list[bytes] = []
        self.mav = mavlink.MAVLink(self, srcSystem=1, srcComponent=191)
        self.mav.robust_parsing = True

    def write(self, data: bytes) -> None:
        self.sent.append(bytes(data))

    def close(self) -> None:
        pass


class SignedRig:
    """A signing link (key ``KEY``, link id 3) whose parser is fed bytes by the test; the peer is system 1/1."""

    def __init__(self) -> None:
        self.wire = _Wire()
        self.got: list = []
        self.link = ml.MavlinkLink(
            ml.LinkConfig("udpin:127.0.0.1:1", source_system=1, source_component=191, target_system=1,
                          target_component=1, signing=ml.SigningConfig(KEY, 3)),
            on_message=self.got.append, connection=self.wire)

    def feed(self, data: bytes) -> None:
        parser = self.wire.mav
        for msg in parser.parse_buffer(data) or []:
            self.link._dispatch(msg)  # noqa: SLF001  (the worker's dispatch, without its thread)
        while (msg := parser.parse_char(b"")) is not None:
            self.link._dispatch(msg)  # noqa: SLF001


def sender(key: bytes | None, *, timestamp_s: float = 0.0, link_id: int = 0, system: int = 1) -> mavlink.MAVLink:
    """A MAVLink encoder of system ``system``/1 signing with ``key`` (None: unsigned) at now + ``timestamp_s``."""
    enc = mavlink.MAVLink(None, srcSystem=system, srcComponent=1)
    if key is not None:
        enc.signing.secret_key = key
        enc.signing.sign_outgoing = True
        enc.signing.link_id = link_id
        enc.signing.timestamp = signing_timestamp(time.time() + timestamp_s)
    return enc


def px4_heartbeat(enc: mavlink.MAVLink, *, mavlink1: bool = False) -> bytes:
    msg = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4, 3)
    return msg.pack(enc, force_mavlink1=mavlink1)


def flipped(frame: bytes, index: int) -> bytes:
    out = bytearray(frame)
    out[index] ^= 0x01
    return bytes(out)


@pytest.mark.parametrize(
    ("name", "frames", "verdict"),
    [
        ("signed with the key", lambda: [px4_heartbeat(sender(KEY))], "rx_signed"),
        ("unsigned MAVLink 2", lambda: [px4_heartbeat(sender(None))], "rx_unsigned"),
        ("MAVLink 1 (cannot be signed)", lambda: [px4_heartbeat(sender(None), mavlink1=True)], "rx_unsigned"),
        ("signed with another key", lambda: [px4_heartbeat(sender(OTHER_KEY))], "rx_bad_signature"),
        ("a signature byte changed", lambda: [flipped(px4_heartbeat(sender(KEY)), -1)], "rx_bad_signature"),
        ("the timestamp changed (it is signed)", lambda: [flipped(px4_heartbeat(sender(KEY)), -10)],
         "rx_bad_signature"),
        ("a payload byte changed (the CRC catches it)", lambda: [flipped(px4_heartbeat(sender(KEY)), 12)],
         "rx_bad_data"),
        ("a new stream more than a minute old", lambda: [px4_heartbeat(sender(KEY, timestamp_s=-61.0))],
         "rx_replayed"),
        ("a new stream 50 s old", lambda: [px4_heartbeat(sender(KEY, timestamp_s=-50.0))], "rx_signed"),
    ],
)
def test_mavlink_signing_verdict_of_one_frame(name, frames, verdict) -> None:
    rig = SignedRig()
    for frame in frames():
        rig.feed(frame)
    st = rig.link.status()
    counts = {k: getattr(st, k) for k in ("rx_signed", "rx_unsigned", "rx_bad_signature", "rx_replayed", "rx_bad_data")}
    assert counts == {**dict.fromkeys(counts, 0), verdict: 1}, name
    accepted = verdict == "rx_signed"
    assert st.signing and st.link_up is accepted and st.rx_heartbeats == int(accepted), name
    assert [m.get_type() for m in rig.got] == (["HEARTBEAT"] if accepted else []), name
    assert st.dropped == (0 if accepted else 1)


def test_mavlink_signing_replayed_frames_are_dropped_and_never_bring_the_link_up() -> None:
    rig = SignedRig()
    enc = sender(KEY)
    captured = [px4_heartbeat(enc) for _ in range(5)]
    for frame in captured:
        rig.feed(frame)
    assert rig.link.status().rx_signed == 5 and rig.link.status().link_up
    rig.link._check_timeout(time.monotonic() + 10.0)  # noqa: SLF001  (the peer has been silent past the timeout)
    assert not rig.link.status().link_up
    for frame in captured + captured[::-1]:  # the same bytes again, in order and reversed
        rig.feed(frame)
    st = rig.link.status()
    assert (st.rx_replayed, st.rx_signed, st.rx_heartbeats, st.link_up) == (10, 5, 5, False)
    assert "replayed" in st.last_error and len(rig.got) == 5
    rig.feed(px4_heartbeat(enc))  # the genuine peer, next timestamp: accepted
    assert rig.link.status().link_up and rig.link.status().rx_signed == 6


def test_mavlink_signing_a_forged_future_timestamp_does_not_lock_the_peer_out() -> None:
    # Checking the timestamp before the signature (pymavlink's own order) would record this forgery's timestamp, an
    # hour ahead, for stream (0, 1, 1), and every genuine frame of the next hour would look replayed.
    rig = SignedRig()
    rig.feed(px4_heartbeat(sender(OTHER_KEY, timestamp_s=3600.0)))
    rig.feed(px4_heartbeat(sender(KEY)))
    st = rig.link.status()
    assert (st.rx_bad_signature, st.rx_signed, st.rx_replayed, st.link_up) == (1, 1, 0, True)


def test_mavlink_signing_every_frame_sent_is_signed_with_our_link_id_and_rising_timestamps() -> None:
    rig = SignedRig()
    before = signing_timestamp(time.time())
    for k in range(20):
        assert rig.link.send(ml.companion_heartbeat()[0] if k % 2 else
                             mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    stamps = []
    for frame in rig.wire.sent:
        assert frame[0] == 0xFD and frame[2] & 0x01, frame  # MAVLink 2, the signed flag
        assert hashlib.sha256(KEY + frame[:-6]).digest()[:6] == frame[-6:]
        assert frame[-13] == 3  # signing_link_id
        stamps.append(int.from_bytes(frame[-12:-6], "little"))
    assert len(stamps) == 20 and all(b > a for a, b in zip(stamps, stamps[1:]))
    assert before <= stamps[0] <= signing_timestamp(time.time()) + 20
    # A peer whose clock runs ahead lifts ours (the MAVLink rule), so a restarted peer still accepts us.
    ahead = sender(KEY, timestamp_s=30.0)
    rig.feed(px4_heartbeat(ahead))
    rig.link.send(ml.companion_heartbeat()[0])
    assert int.from_bytes(rig.wire.sent[-1][-12:-6], "little") >= ahead.signing.timestamp - 1
    assert NEW_STREAM_WINDOW == 60 * 100_000  # one minute in 10 us units


def test_mavlink_signing_off_accepts_what_it_did_before() -> None:
    rig = SignedRig()
    plain = ml.MavlinkLink(ml.LinkConfig("udpin:127.0.0.1:1", source_system=1, source_component=191,
                                         target_system=1), on_message=rig.got.append, connection=_Wire())
    for frame in (px4_heartbeat(sender(None)), px4_heartbeat(sender(OTHER_KEY)), px4_heartbeat(sender(KEY))):
        for msg in plain._conn.mav.parse_buffer(frame) or []:  # noqa: SLF001
            plain._dispatch(msg)  # noqa: SLF001
    st = plain.status()
    assert not st.signing and st.rx_heartbeats == 3 and st.rx_unsigned + st.rx_bad_signature + st.rx_replayed == 0


# ----------------------------------------------------------------------------- a signed link over loopback UDP


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_mavlink_signing_link_and_a_signing_pymavlink_peer_over_udp() -> None:
    from pymavlink import mavutil

    port = free_port()
    peer = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1, source_component=1,
                                      dialect="common")
    peer.setup_signing(KEY, sign_outgoing=True)  # pymavlink's own signing: nothing unsigned is accepted
    received: list = []
    stop = threading.Event()

    def autopilot() -> None:
        next_beat = 0.0
        while not stop.is_set():
            if time.monotonic() >= next_beat and received:  # udpin: answers once it knows our address
                next_beat = time.monotonic() + 0.1
                peer.mav.heartbeat_send(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4)
            msg = peer.recv_match(blocking=True, timeout=0.02)
            if msg is not None and msg.get_type() != "BAD_DATA":
                received.append(msg)
                if msg.get_type() == "COMMAND_LONG":
                    peer.mav.command_ack_send(msg.command, mavlink.MAV_RESULT_ACCEPTED)

    thread = threading.Thread(target=autopilot, daemon=True)
    thread.start()
    link = ml.MavlinkLink(ml.LinkConfig(f"udpout:127.0.0.1:{port}", source_system=1, source_component=191,
                                        target_system=1, target_component=1, signing=ml.SigningConfig(KEY, 2)))
    link.add_periodic(20.0, ml.companion_heartbeat, "heartbeat")
    link.start()
    try:
        deadline = time.monotonic() + 10
        while not link.status().link_up and time.monotonic() < deadline:
            time.sleep(0.02)
        assert link.status().link_up, link.status()
        res = link.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1.0], timeout_s=2.0)
        assert res.accepted, res
        st = link.status()
        assert st.rx_signed >= 2 and st.rx_unsigned == st.rx_bad_signature == st.rx_replayed == 0
        assert received and all(m.get_signed() and m.get_link_id() == 2 for m in received)
        assert {"HEARTBEAT", "COMMAND_LONG"} <= {m.get_type() for m in received}
        assert peer.mav.signing.badsig_count == 0 and peer.mav.signing.goodsig_count >= len(received)
    finally:
        stop.set()
        thread.join(2)
        link.close()
        peer.close()
