"""MAVLink 2 message signing: the key file, and the check of every frame the link receives.

ROS-free (pymavlink, stdlib). The signature (MAVLink 2 signing specification) is the
13-byte block ``link_id (1) | timestamp (6, little-endian) | signature (6)`` after the
CRC, with ``signature = SHA-256(secret_key + frame up to and including the timestamp)[:6]``
and the timestamp in 10 us units since 2015-01-01 00:00 UTC. A receiver keeps the last
timestamp of every stream ``(link_id, system, component)`` and accepts a frame only when
its signature matches and its timestamp is newer than the stream's last one (a stream it
has not seen yet: at most one minute behind its own timestamp).

**The key file** holds the 32-byte secret key as 64 hexadecimal digits (one line; a
trailing newline is allowed), and nothing else. It must be a regular file at an
absolute path with mode 0600 or stricter (no group or other permission bits, no
execute), or :func:`load_key_file` refuses it. The key is the SHA-256 of a passphrase,
as MAVProxy's ``signing setup PASSPHRASE`` / ``signing key PASSPHRASE`` derive it
(:func:`key_from_passphrase`), so the same passphrase gives the bridge, MAVProxy and,
through MAVProxy's SETUP_SIGNING, PX4 or ArduPilot the same key; ``python -m
hpf_controller.mavlink KEY_FILE`` writes such a file (``docs/mavlink.md``).
"""

from __future__ import annotations

import hashlib
import os
import re
import stat
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "KEY_BYTES",
    "FrameSigning",
    "SigningConfig",
    "key_from_passphrase",
    "load_key_file",
    "signing_timestamp",
    "write_key_file",
]

#: Length of a MAVLink 2 signing key, bytes.
KEY_BYTES = 32
#: The Unix time of the signing timestamp's epoch, 2015-01-01 00:00 UTC, s.
SIGNING_EPOCH_UNIX_S = 1420070400
#: A stream not seen before is accepted when its timestamp is at most this far behind ours (1 min in 10 us units).
NEW_STREAM_WINDOW = 6000 * 1000
_SIGNED_FLAG = 0x01  # MAVLINK_IFLAG_SIGNED in a MAVLink 2 frame's incompat_flags (byte 2)
_SIGNATURE_BLOCK = 13
_HEX_KEY = re.compile(r"[0-9a-fA-F]{64}")
_MAX_KEY_FILE_BYTES = 256  # anything longer is not a key file


def signing_timestamp(unix_s: float) -> int:
    """The MAVLink signing timestamp of a Unix time: 10 us units since 2015-01-01 00:00 UTC (0 before)."""
    return int(max(0.0, unix_s - SIGNING_EPOCH_UNIX_S) * 100_000)


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte key of a passphrase: SHA-256 of its ASCII bytes (MAVProxy's ``signing setup`` derivation).

    Raises
    ------
    ValueError
        If the passphrase is empty, not ASCII or holds white space (MAVProxy takes it as
        one command word, so it could not reproduce the key).
    """
    if not passphrase or not passphrase.isascii() or any(c.isspace() for c in passphrase):
        raise ValueError("a signing passphrase must be one non-empty word of ASCII characters (as MAVProxy's "
                         "'signing setup PASSPHRASE' takes it)")
    return hashlib.sha256(passphrase.encode("ascii")).digest()


def load_key_file(path: str | os.PathLike[str], *, name: str = "signing_key_file") -> bytes:
    """Read the 32-byte key from a key file, after checking the file (see the module docstring).

    Raises
    ------
    ValueError
        Naming ``name``, the path and the one thing wrong: not absolute, missing, not a
        regular file, group/other-accessible (mode must be 0600 or stricter), unreadable,
        not 64 hexadecimal digits, or the all-zero key (MAVLink's "signing off").
    """
    text = os.fspath(path)
    where = f"{name} {text!r}"
    if not os.path.isabs(text):
        raise ValueError(f"{where} must be an absolute path")
    try:
        info = os.stat(text)
    except FileNotFoundError:
        raise ValueError(f"{where} does not exist") from None
    except OSError as exc:
        raise ValueError(f"{where} cannot be examined: {exc.strerror}") from None
    if not stat.S_ISREG(info.st_mode):
        raise ValueError(f"{where} is not a regular file")
    mode = stat.S_IMODE(info.st_mode)
    if mode & ~0o600:
        raise ValueError(f"{where} has mode {mode:04o}; it must be 0600 or stricter (only its owner may read it): "
                         f"chmod 600 {text}")
    try:
        with open(text, "rb") as f:
            data = f.read(_MAX_KEY_FILE_BYTES + 1)
    except OSError as exc:
        raise ValueError(f"{where} cannot be read: {exc.strerror}") from None
    body = data[:-2] if data.endswith(b"\r\n") else data[:-1] if data.endswith(b"\n") else data
    if not _HEX_KEY.fullmatch(body.decode("ascii", errors="replace")):
        raise ValueError(f"{where} must hold the 32-byte key as 64 hexadecimal digits on one line, got "
                         f"{len(data)} bytes that are not (python -m hpf_controller.mavlink KEY_FILE writes one)")
    key = bytes.fromhex(body.decode("ascii"))
    if not any(key):
        raise ValueError(f"{where} holds the all-zero key, which MAVLink reserves for 'signing off'")
    return key


def write_key_file(path: str | os.PathLike[str], key: bytes) -> None:
    """Create a key file holding ``key`` (mode 0600 from the start; an existing file is never replaced)."""
    if len(key) != KEY_BYTES or not any(key):
        raise ValueError(f"a signing key is {KEY_BYTES} bytes, not all zero; got {len(key)} bytes")
    fd = os.open(os.fspath(path), os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="ascii") as f:
        f.write(key.hex() + "\n")


@dataclass(frozen=True)
class SigningConfig:
    """Signing on a link: the 32-byte secret (never shown in a repr) and our ``link_id`` (0..255)."""

    key: bytes = field(repr=False)
    link_id: int = 1

    def __post_init__(self) -> None:
        if len(self.key) != KEY_BYTES or not any(self.key):
            raise ValueError(f"a signing key is {KEY_BYTES} bytes, not all zero; got {len(self.key)} bytes")
        if not 0 <= int(self.link_id) <= 255:
            raise ValueError(f"signing_link_id must be in 0..255, got {self.link_id}")

    @classmethod
    def from_file(cls, path: str | os.PathLike[str], link_id: int = 1) -> SigningConfig:
        """The configuration of a key file (:func:`load_key_file`'s checks and errors)."""
        return cls(load_key_file(path), int(link_id))


class FrameSigning:
    """Signing of one pymavlink connection: every frame sent signed, every frame received checked.

    :meth:`attach` turns pymavlink's signing on (``sign_outgoing``, no unsigned frame
    accepted) and puts :meth:`check_signature` in the parser's place. That check follows
    the MAVLink specification's order, as the C library does: the signature first, then
    the stream's timestamp, and only a frame that passes both updates the stream table
    (pymavlink's own check records the timestamp before it compares the signature, so one
    forged frame with a future timestamp would make the genuine ones that follow look
    replayed). A rejected frame reaches the link as BAD_DATA ``Invalid signature``, which
    :meth:`rejection` names: ``unsigned``, ``bad_signature`` (another key, or none that
    matches) or ``replayed`` (a genuine signature with an old timestamp).

    Our timestamp is the largest of the wall clock, the last one sent plus one and the
    newest accepted from a peer, set by :meth:`before_send` under the link's send lock,
    so that it never repeats and a peer that restarts accepts us as a new stream.
    """

    def __init__(self, config: SigningConfig, clock: Callable[[], float] = time.time):
        self.config = config
        self._clock = clock
        self._streams: dict[tuple[int, int, int], int] = {}
        self._peer_timestamp = 0
        self._lock = threading.Lock()

    def attach(self, conn: Any) -> None:
        """Turn signing on for a pymavlink connection (anything with a ``mav`` parser: what ``setup_signing`` does)."""
        signing = conn.mav.signing
        signing.secret_key = self.config.key
        signing.sign_outgoing = True
        signing.allow_unsigned_callback = None  # no frame is accepted unsigned (not even RADIO_STATUS)
        signing.link_id = int(self.config.link_id)
        signing.timestamp = signing_timestamp(self._clock())
        conn.mav.check_signature = self.check_signature

    def before_send(self, mav: Any) -> None:
        """Bring the outgoing link id and timestamp up to date (call under the lock that serialises sends)."""
        with self._lock:
            peer = self._peer_timestamp
        mav.signing.link_id = int(self.config.link_id)  # pymavlink adopts a peer's link id while ours is 0
        mav.signing.timestamp = max(int(mav.signing.timestamp), signing_timestamp(self._clock()), peer)

    def _signature_matches(self, frame: bytes | bytearray) -> bool:
        digest = hashlib.sha256(self.config.key + bytes(frame[:-6])).digest()
        return digest[:6] == bytes(frame[-6:])

    def check_signature(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        """Accept a signed frame: a matching signature and a timestamp newer than its stream's (pymavlink's hook)."""
        if len(msgbuf) < _SIGNATURE_BLOCK + 12 or not self._signature_matches(msgbuf):
            return False
        link_id = int(msgbuf[-13])
        low, high = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
        timestamp = low + (high << 32)
        key = (link_id, int(src_system), int(src_component))
        with self._lock:
            last = self._streams.get(key)
            ours = max(self._peer_timestamp, signing_timestamp(self._clock()))
            if last is not None and timestamp <= last:
                return False
            if last is None and timestamp + NEW_STREAM_WINDOW < ours:
                return False
            self._streams[key] = timestamp
            self._peer_timestamp = max(self._peer_timestamp, timestamp)
        return True

    def rejection(self, frame: bytes | bytearray) -> str:
        """Why the parser refused a frame as ``Invalid signature``: ``unsigned``, ``bad_signature`` or ``replayed``."""
        if len(frame) < 3 or frame[0] != 0xFD or not frame[2] & _SIGNED_FLAG or len(frame) < _SIGNATURE_BLOCK + 12:
            return "unsigned"
        return "replayed" if self._signature_matches(frame) else "bad_signature"
