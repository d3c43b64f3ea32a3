"""rosbag2 bags, ROS-free: record and read raw CDR messages with the ``rosbags`` library.

Bags are written as ROS 2 Jazzy's ``ros2 bag record`` writes them: metadata version 9,
MCAP (default) or sqlite3 storage, each connection with the message definition and
RIHS01 type hash of Jazzy's interface (``rosbags.typesys.Stores.ROS2_JAZZY``) and its
offered QoS profiles, which ``ros2 bag play`` reads to choose the replay QoS (all
publishers transient local -> the replay is latched).

Reading accepts our bags and real recordings: a bag directory with ``metadata.yaml``,
a directory whose ``metadata.yaml`` is missing (a recorder killed hard), or a bare
``.mcap`` / ``.db3`` file; with or without QoS metadata. Anything unreadable
(truncated, corrupt, not a bag) raises :class:`BagError`, a ``ValueError`` saying
which bag and what is wrong.

Messages are bytes here; the codec module serializes and deserializes them.
"""

from __future__ import annotations

import contextlib
import logging
import shutil
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from types import TracebackType
from typing import Any, Literal, NamedTuple

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Reader, StoragePlugin, Writer

__all__ = [
    "BagError",
    "BagQos",
    "FORECAST_QOS",
    "STORAGES",
    "BagMessage",
    "TopicSummary",
    "BagSummary",
    "BagRecorder",
    "read_bag",
    "bag_summary",
]

_LOG = logging.getLogger(__name__)
#: Storage plugin names accepted by :class:`BagRecorder`.
STORAGES = ("mcap", "sqlite3")
#: rclcpp's "infinite" duration, as Jazzy's recorder writes it into the QoS YAML.
_INFINITE = QosTime(9223372036, 854775807)
_BAG_VERSION: Literal[9] = 9  # Jazzy


class BagError(ValueError):
    """A bag that cannot be written or read; the text names the bag and the problem."""


@dataclass(frozen=True)
class BagQos:
    """The offered QoS of a recorded publisher (what ``ros2 bag play`` replays with).

    Parameters
    ----------
    reliable : bool
        Reliable (True) or best effort.
    transient_local : bool
        Transient local (latched) or volatile durability.
    depth : int
        History depth (keep last), >= 1.
    """

    reliable: bool = True
    transient_local: bool = False
    depth: int = 10

    def __post_init__(self) -> None:
        if int(self.depth) < 1:
            raise ValueError(f"QoS depth must be >= 1, got {self.depth!r}")

    def to_rosbags(self) -> Qos:
        """The rosbags QoS record (keep last, automatic liveliness, infinite deadline/lifespan)."""
        return Qos(
            QosHistory.KEEP_LAST,
            int(self.depth),
            QosReliability.RELIABLE if self.reliable else QosReliability.BEST_EFFORT,
            QosDurability.TRANSIENT_LOCAL if self.transient_local else QosDurability.VOLATILE,
            _INFINITE,
            _INFINITE,
            QosLiveliness.AUTOMATIC,
            _INFINITE,
            False,
        )

    @classmethod
    def from_rosbags(cls, qos: Qos) -> "BagQos":
        """From a rosbags QoS record (unknown policies read as reliable/volatile)."""
        return cls(
            reliable=qos.reliability != QosReliability.BEST_EFFORT,
            transient_local=qos.durability == QosDurability.TRANSIENT_LOCAL,
            depth=max(1, int(qos.depth)),
        )


#: QoS of ``drift/templates`` (DESIGN.md 5): reliable, transient local, depth 32.
FORECAST_QOS = BagQos(reliable=True, transient_local=True, depth=32)


class BagMessage(NamedTuple):
    """One recorded message: topic, ROS 2 type name, CDR bytes, log time (ns); unpacks as a tuple."""

    topic: str
    type_name: str
    data: bytes
    stamp_ns: int


@dataclass(frozen=True)
class TopicSummary:
    """A topic of a bag: type, message count, offered QoS profiles (empty if not recorded)."""

    type_name: str
    count: int
    qos: tuple[BagQos, ...] = ()
    type_hash: str = ""


@dataclass(frozen=True)
class BagSummary:
    """What a bag holds."""

    path: Path
    storage: str
    message_count: int
    start_ns: int
    end_ns: int
    topics: dict[str, TopicSummary] = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        """Time between the first and the last message, s."""
        return max(0, self.end_ns - self.start_ns) * 1e-9


@lru_cache(maxsize=1)
def _typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def _type_definition(type_name: str) -> tuple[str, str]:
    """(message definition text, RIHS01 hash) of a Jazzy interface."""
    store = _typestore()
    if type_name not in store.fielddefs:
        raise BagError(f"unknown message type {type_name!r} (not in the ROS 2 Jazzy type store)")
    msgdef, _ = store.generate_msgdef(type_name, ros_version=2)
    return msgdef, store.hash_rihs01(type_name)


class BagRecorder:
    """Write a new rosbag2 bag message by message (any topics, any Jazzy types).

    Use as a context manager. On a clean exit the bag is closed (index and
    ``metadata.yaml`` written); if the block raises, the half-written bag is removed.

    Parameters
    ----------
    path : str or Path
        Bag directory to create; must not exist.
    storage : {"mcap", "sqlite3"}
        Storage plugin.
    """

    def __init__(self, path: str | Path, storage: str = "mcap") -> None:
        if storage not in STORAGES:
            raise BagError(f"storage must be one of {STORAGES}, got {storage!r}")
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"{self.path} exists already; a bag is never overwritten")
        if not self.path.parent.is_dir():
            raise BagError(f"{self.path.parent} is not a directory")
        self.storage = storage
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        self._writer = Writer(self.path, version=_BAG_VERSION, storage_plugin=plugin)
        self._connections: dict[tuple[str, str], Any] = {}
        self._open = False
        self.counts: dict[str, int] = {}

    def open(self) -> "BagRecorder":
        """Create the bag on disk."""
        try:
            self._writer.open()
        except Exception as exc:  # noqa: BLE001 - rosbags raises WriterError/OSError
            raise BagError(f"cannot create bag {self.path}: {exc}") from None
        self._open = True
        return self

    def __enter__(self) -> "BagRecorder":
        return self.open()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def write(self, topic: str, type_name: str, data: bytes, stamp_ns: int, qos: BagQos | None = None) -> None:
        """Record one serialized (CDR) message.

        Parameters
        ----------
        topic : str
            Topic name as ``ros2 bag record`` stores it (absolute names start with '/').
        type_name : str
            ROS 2 type, e.g. ``"sensor_msgs/msg/PointCloud2"``.
        data : bytes
            CDR serialization (``rclpy.serialization.serialize_message``).
        stamp_ns : int
            Log (receive) time, ns, >= 0.
        qos : BagQos, optional
            Offered QoS of the publisher; recorded with the topic's first message.
        """
        if not self._open:
            raise BagError(f"bag {self.path} is not open")
        if not topic or not isinstance(topic, str):
            raise BagError(f"topic must be a non-empty string, got {topic!r}")
        if int(stamp_ns) < 0:
            raise BagError(f"stamp_ns must be >= 0, got {stamp_ns!r}")
        key = (topic, type_name)
        conn = self._connections.get(key)
        if conn is None:
            if any(t == topic for t, _ in self._connections):
                raise BagError(f"topic {topic!r} already recorded with another type than {type_name!r}")
            msgdef, rihs01 = _type_definition(type_name)
            profiles = [qos.to_rosbags()] if qos is not None else []
            conn = self._writer.add_connection(
                topic, type_name, msgdef=msgdef, rihs01=rihs01, offered_qos_profiles=profiles
            )
            self._connections[key] = conn
        self._writer.write(conn, int(stamp_ns), bytes(data))
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def close(self) -> None:
        """Finish the bag (index, ``metadata.yaml``)."""
        if self._open:
            self._open = False
            self._writer.close()

    def abort(self) -> None:
        """Drop the half-written bag."""
        if self._open:
            self._open = False
            try:
                self._writer.abort()
            finally:
                shutil.rmtree(self.path, ignore_errors=True)


def _storage_target(path: Path) -> Path:
    """What rosbags' Reader opens: the directory, or the single storage file of a bag without metadata."""
    if not path.exists():
        raise BagError(f"bag {path} does not exist")
    if path.is_file():
        if path.suffix not in (".mcap", ".db3"):
            raise BagError(f"{path} is not a rosbag2 bag (expected a directory, .mcap or .db3)")
        return path
    if (path / "metadata.yaml").is_file():
        return path
    files = sorted(p for p in path.iterdir() if p.suffix in (".mcap", ".db3"))
    if len(files) == 1:
        _LOG.warning("bag %s has no metadata.yaml; reading %s directly", path, files[0].name)
        return files[0]
    raise BagError(
        f"{path} is not a rosbag2 bag: no metadata.yaml and {len(files)} storage files (.mcap/.db3)"
    )


def _open_reader(path: Path) -> Reader:
    target = _storage_target(path)
    with _as_bag_error(path):
        reader = Reader(target)
        reader.open()
    return reader


@contextlib.contextmanager
def _as_bag_error(path: str | Path) -> Iterator[None]:
    """Whatever the storage layers raise (they raise assorted types) as one ``BagError`` naming the bag."""
    try:
        yield
    except BagError:
        raise
    except Exception as exc:  # noqa: BLE001 - storage layers raise assorted types
        raise BagError(f"cannot read bag {path}: {type(exc).__name__}: {exc}") from None


def bag_summary(path: str | Path) -> BagSummary:
    """Topics, types, counts, offered QoS and time span of a bag; ``BagError`` if unreadable."""
    bag = Path(path)
    reader = _open_reader(bag)
    with contextlib.closing(reader), _as_bag_error(bag):
        topics: dict[str, TopicSummary] = {}
        for conn in reader.connections:
            prev = topics.get(conn.topic)
            qos = tuple(BagQos.from_rosbags(q) for q in getattr(conn.ext, "offered_qos_profiles", []) or [])
            count = int(conn.msgcount) + (prev.count if prev else 0)
            topics[conn.topic] = TopicSummary(conn.msgtype, count, (prev.qos if prev else ()) + qos, conn.digest)
        storage = "sqlite3" if any(p.suffix == ".db3" for p in _storage_files(bag)) else "mcap"
        return BagSummary(bag, storage, int(reader.message_count), int(reader.start_time), int(reader.end_time),
                          topics)


def _storage_files(path: Path) -> list[Path]:
    return [path] if path.is_file() else sorted(p for p in path.iterdir() if p.suffix in (".mcap", ".db3"))


def read_bag(path: str | Path, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
    """Yield the messages of a bag in log-time order, optionally only ``topics``.

    Raises ``BagError`` (also midway, for a bag truncated after its first messages).
    """
    bag = Path(path)
    reader = _open_reader(bag)
    with contextlib.closing(reader), _as_bag_error(bag):
        wanted = set(topics) if topics is not None else None
        conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
        if not conns:
            return
        for conn, stamp, data in reader.messages(connections=conns):
            yield BagMessage(conn.topic, conn.msgtype, bytes(data), int(stamp))
