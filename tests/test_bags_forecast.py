"""rosbag2 bags of drift forecasts: drift-bag record/info, foreign bags, truncated bags, the generic recorder."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from drift_forecast.bag_cli import main as drift_bag
from drift_forecast.codec import POINTCLOUD2_TYPE, read_forecast_bag, template_to_msg, write_forecast_bag
from drift_forecast.scenarios import make_scenario
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate
from ros_harness import VENV_BIN

from drift_forecast import bags

GRID = GridSpec.square((-200.0, 100.0), 25.0, (12, 16))


def _templates() -> list[DriftTemplate]:
    return [
        make_scenario("vortex:direction=ccw", GRID, valid_from_s=0.0),
        make_scenario("uniform:u=3,v=-1", GRID, valid_from_s=45.0),
        make_scenario("double-gyre", GRID, valid_from_s=90.5),
    ]


def _jazzy_hash(type_name: str) -> str:
    pkg, _, name = type_name.split("/")
    doc = json.loads((VENV_BIN.parent / "share" / pkg / "msg" / f"{name}.json").read_text())
    return doc["type_hashes"][0]["hash_string"]


def _assert_identical(got: list[DriftTemplate], want: list[DriftTemplate]) -> None:
    assert [t.valid_from_s for t in got] == [t.valid_from_s for t in want]
    for a, b in zip(got, want):
        assert a.grid.shape == b.grid.shape
        np.testing.assert_allclose(a.grid.origin, b.grid.origin, atol=1e-4)
        np.testing.assert_allclose(a.grid.spacing_m, b.grid.spacing_m, rtol=1e-6)
        np.testing.assert_array_equal(a.components, b.components.astype(np.float32))


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_record_info_read_round_trip(tmp_path: Path, storage: str, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "fc"
    rc = drift_bag(["record", "--source", "vortex:direction=ccw", "uniform:u=3,v=-1", "double-gyre",
                    "--template-times", "0", "45", "90.5", "--size", "400", "300", "--resolution", "25",
                    "--origin", "-200", "100", "--out", str(out), "--storage", storage])
    assert rc == 0
    summary = bags.bag_summary(out)
    assert summary.storage == storage
    topic = summary.topics["/drift/templates"]
    assert topic.type_name == POINTCLOUD2_TYPE and topic.count == 3
    assert topic.qos == (bags.BagQos(reliable=True, transient_local=True, depth=32),)
    assert topic.type_hash == _jazzy_hash(POINTCLOUD2_TYPE)
    # log times = valid-from times, so ros2 bag play keeps the original relative timing
    assert [m.stamp_ns for m in bags.read_bag(out)] == [0, 45_000_000_000, 90_500_000_000]
    _assert_identical(read_forecast_bag(out), _templates())
    capsys.readouterr()
    assert drift_bag(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "/drift/templates  sensor_msgs/msg/PointCloud2  count 3  qos reliable/transient_local/depth 32" in text
    assert "forecast: 3 templates" in text
    for t in ("0.000", "45.000", "90.500"):
        assert f"valid from {t} s  grid origin (-200.0, 100.0) spacing (25.0, 25.0) shape (12, 16)" in text


def test_mcap_channel_carries_jazzy_qos_yaml_and_definition(tmp_path: Path) -> None:
    out = write_forecast_bag(tmp_path / "b", _templates()[:1])
    from rosbags.rosbag2 import Reader

    with Reader(out) as reader:
        (conn,) = reader.connections
        assert conn.msgdef.data.startswith("std_msgs/Header header\nuint32 height")
        (qos,) = conn.ext.offered_qos_profiles
        assert qos.durability.name == "TRANSIENT_LOCAL" and qos.reliability.name == "RELIABLE"
    meta = (out / "metadata.yaml").read_text()
    assert "version: 9" in meta and "durability: transient_local" in meta and "reliability: reliable" in meta


def _foreign_bag(path: Path, topics: dict[str, list[DriftTemplate]], version: int = 8, plugin: str = "MCAP",
                 extra_topic: bool = True) -> None:
    """A bag as `ros2 bag record` would leave it: rosbags' own CDR serializer, no QoS metadata."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    pc2, pf, hdr, time = (ts.types[n] for n in ("sensor_msgs/msg/PointCloud2", "sensor_msgs/msg/PointField",
                                                 "std_msgs/msg/Header", "builtin_interfaces/msg/Time"))
    with Writer(path, version=version, storage_plugin=getattr(StoragePlugin, plugin)) as writer:
        other = writer.add_connection("/rosout_like", "std_msgs/msg/String", typestore=ts) if extra_topic else None
        stamp = 1_700_000_000_000_000_000  # receive times, unrelated to the header stamps
        for topic, templates in topics.items():
            conn = writer.add_connection(topic, POINTCLOUD2_TYPE, typestore=ts)
            for t in templates:
                ros = template_to_msg(t)
                msg = pc2(
                    header=hdr(stamp=time(sec=ros.header.stamp.sec, nanosec=ros.header.stamp.nanosec), frame_id="map"),
                    height=ros.height, width=ros.width,
                    fields=[pf(name=f.name, offset=f.offset, datatype=f.datatype, count=f.count) for f in ros.fields],
                    is_bigendian=False, point_step=ros.point_step, row_step=ros.row_step,
                    data=np.frombuffer(bytes(ros.data), dtype=np.uint8), is_dense=True,
                )
                stamp += 1_000_000
                writer.write(conn, stamp, ts.serialize_cdr(msg, POINTCLOUD2_TYPE))
                if other is not None:
                    text = ts.types["std_msgs/msg/String"](data="x")
                    writer.write(other, stamp + 1, ts.serialize_cdr(text, "std_msgs/msg/String"))


@pytest.mark.parametrize(("topic", "plugin"), [("/drift/templates", "MCAP"), ("/wind/forecast", "SQLITE3")])
def test_foreign_bag_without_qos_reads(tmp_path: Path, topic: str, plugin: str) -> None:
    _foreign_bag(tmp_path / "rec", {topic: _templates()}, plugin=plugin)
    summary = bags.bag_summary(tmp_path / "rec")
    assert summary.topics[topic].qos == ()
    _assert_identical(read_forecast_bag(tmp_path / "rec"), _templates())


def test_topic_choice(tmp_path: Path) -> None:
    bag = tmp_path / "two"
    _foreign_bag(bag, {"/a": _templates()[:1], "/b": _templates()[1:]}, version=9)
    with pytest.raises(ValueError, match="PointCloud2 topics: \\['/a', '/b'\\]"):
        read_forecast_bag(bag)
    assert [t.valid_from_s for t in read_forecast_bag(bag, topic="b")] == [45.0, 90.5]
    with pytest.raises(ValueError, match="no sensor_msgs/msg/PointCloud2 topic named '/c'"):
        read_forecast_bag(bag, topic="/c")
    with pytest.raises(ValueError, match="topic '/rosout_like' has type std_msgs/msg/String"):
        read_forecast_bag(bag, topic="/rosout_like")


def test_same_stamp_replaces_earlier_template(tmp_path: Path) -> None:
    first, second = _templates()[:2]
    newer = DriftTemplate(first.grid, -first.components, valid_from_s=0.0)
    write_forecast_bag(tmp_path / "r", [first, second, newer])
    got = read_forecast_bag(tmp_path / "r")
    assert [t.valid_from_s for t in got] == [0.0, 45.0]
    np.testing.assert_array_equal(got[0].components, newer.components.astype(np.float32))


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
@pytest.mark.parametrize("keep", [0.1, 0.6, 0.95])
def test_truncated_bag_is_refused_cleanly(tmp_path: Path, storage: str, keep: float,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    bag = write_forecast_bag(tmp_path / "b", _templates(), storage=storage)
    (store,) = [p for p in bag.iterdir() if p.suffix in (".mcap", ".db3")]
    data = store.read_bytes()
    store.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(ValueError, match=re.escape(str(bag))):
        read_forecast_bag(bag)
    capsys.readouterr()
    assert drift_bag(["info", str(bag)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and str(bag) in err[0] and "Traceback" not in "\n".join(err)


def test_bag_without_metadata_and_bare_storage_file(tmp_path: Path) -> None:
    bag = write_forecast_bag(tmp_path / "b", _templates())
    (bag / "metadata.yaml").unlink()
    _assert_identical(read_forecast_bag(bag), _templates())
    (store,) = list(bag.iterdir())
    _assert_identical(read_forecast_bag(store), _templates())


@pytest.mark.parametrize(
    ("make", "pattern"),
    [
        (lambda p: p / "missing", "does not exist"),
        (lambda p: (p / "x.txt").write_text("hi") and p / "x.txt", "not a rosbag2 bag"),
        (lambda p: (p / "empty").mkdir() or p / "empty", "no metadata.yaml and 0 storage files"),
        (lambda p: ((p / "junk").mkdir(), (p / "junk" / "metadata.yaml").write_text("{{{")) and p / "junk",
         "cannot read bag"),
    ],
    ids=["missing", "text file", "empty dir", "bad metadata"],
)
def test_not_a_bag(tmp_path: Path, make, pattern: str) -> None:
    with pytest.raises(ValueError, match=pattern):
        read_forecast_bag(make(tmp_path))


def test_generic_recorder_all_topics_round_trip(tmp_path: Path) -> None:
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import deserialize_message, serialize_message
    from std_msgs.msg import String

    pose = PoseStamped()
    pose.pose.position.x = 12.5
    rows = [("/goal_pose", "geometry_msgs/msg/PoseStamped", serialize_message(pose), 5, bags.BagQos()),
            ("/hpf/status_text", "std_msgs/msg/String", serialize_message(String(data="ok")), 7, None),
            ("/goal_pose", "geometry_msgs/msg/PoseStamped", serialize_message(pose), 9, bags.BagQos())]
    with bags.BagRecorder(tmp_path / "run", storage="sqlite3") as rec:
        for topic, type_name, data, stamp, qos in rows:
            rec.write(topic, type_name, data, stamp, qos=qos)
    got = list(bags.read_bag(tmp_path / "run"))
    assert [(m.topic, m.type_name, m.stamp_ns) for m in got] == [(r[0], r[1], r[3]) for r in rows]
    assert [(topic, stamp) for topic, _, _, stamp in got] == [(r[0], r[3]) for r in rows]  # unpacks as a tuple
    assert deserialize_message(got[0].data, PoseStamped).pose.position.x == 12.5
    summary = bags.bag_summary(tmp_path / "run")
    assert summary.topics["/goal_pose"].type_hash == _jazzy_hash("geometry_msgs/msg/PoseStamped")
    assert summary.topics["/goal_pose"].qos == (bags.BagQos(),)
    assert [m.topic for m in bags.read_bag(tmp_path / "run", topics=["/hpf/status_text"])] == ["/hpf/status_text"]


def test_recorder_refusals_and_abort(tmp_path: Path) -> None:
    (tmp_path / "exists").mkdir()
    with pytest.raises(ValueError, match="exists already"):
        bags.BagRecorder(tmp_path / "exists")
    with pytest.raises(ValueError, match="storage must be one of"):
        bags.BagRecorder(tmp_path / "x", storage="rosbag1")
    with bags.BagRecorder(tmp_path / "y") as rec, pytest.raises(ValueError, match="unknown message type"):
        rec.write("/t", "my_msgs/msg/Nope", b"", 0)
    with pytest.raises(RuntimeError), bags.BagRecorder(tmp_path / "z") as rec:
        rec.write("/t", "std_msgs/msg/String", b"\x00\x01\x00\x00\x01\x00\x00\x00\x00", 0)
        raise RuntimeError("the run failed")
    assert not (tmp_path / "z").exists()  # nothing half-written


def test_cli_bad_input_is_one_error_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert drift_bag(["record", "--source", "nosuch", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: unknown drift scenario 'nosuch'")
    assert drift_bag(["record", "--source", "vortex", "uniform", "--out", str(tmp_path / "o")]) == 2
    assert "set template_times_s" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_record_netcdf_sample_with_level(tmp_path: Path) -> None:
    from drift_forecast.netcdf import load_netcdf, sample_forecast_path

    out = tmp_path / "nc"
    assert drift_bag(["record", "--source", str(sample_forecast_path()), "--netcdf", "level=925",
                      "--out", str(out)]) == 0
    _assert_identical(read_forecast_bag(out), load_netcdf(sample_forecast_path(), level=925.0))
    assert drift_bag(["record", "--source", str(sample_forecast_path()), "--netcdf", "levl=925",
                      "--out", str(tmp_path / "bad")]) == 2
    assert not (tmp_path / "bad").exists()


def test_bag_core_imports_without_rclpy() -> None:
    import subprocess
    import sys

    code = ("import sys; sys.modules['rclpy'] = None; import drift_forecast.bags, drift_forecast.bag_cli;"
            " print('ok')")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr


def test_bag_qos_from_rclpy_profiles() -> None:
    from drift_forecast.codec import bag_qos
    from hpf_common.ros.qos import qos
    from rclpy.qos import qos_profile_sensor_data

    assert bag_qos(qos("drift/templates")) == bags.FORECAST_QOS
    assert bag_qos(qos_profile_sensor_data) == bags.BagQos(reliable=False, transient_local=False, depth=5)
