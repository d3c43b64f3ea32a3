"""forecast_node and map_node over real DDS, as subprocesses (late joiners, live timing, sim time, bags, maps)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from drift_forecast.codec import occupancy_from_msg, template_from_msg
from drift_forecast.maps import load_map_yaml, save_map_yaml
from drift_forecast.scenarios import make_scenario
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate
from hpf_common.workspace import OccupancyMap
from ros_harness import VENV_BIN, wait_for

FORECAST = str(VENV_BIN / "forecast_node")
MAP = str(VENV_BIN / "map_node")
DEADLINE = 30.0


class Probe:
    """A test node: subscribes (late or early) and sets parameters of the nodes under test."""

    def __init__(self, context) -> None:
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        self.node = Node("forecast_probe", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.templates: list[DriftTemplate] = []
        self.arrivals: list[float] = []  # the probe's clock when each template arrived
        self.maps: list = []
        self.status: list = []

    def spin(self) -> None:
        self.executor.spin_once(timeout_sec=0.05)

    def wait(self, cond, what: str, process=None) -> None:
        extra = (lambda: f" (node output:\n{process.output()[-3000:]})") if process is not None else (lambda: "")
        try:
            wait_for(cond, DEADLINE, what, poll=self.spin)
        except AssertionError as exc:
            raise AssertionError(f"{exc}{extra()}") from None

    def subscribe_templates(self) -> None:
        from hpf_common.ros.qos import qos
        from sensor_msgs.msg import PointCloud2

        def on_msg(msg) -> None:
            self.arrivals.append(self.node.get_clock().now().nanoseconds * 1e-9)
            self.templates.append(template_from_msg(msg))

        self.node.create_subscription(PointCloud2, "drift/templates", on_msg, qos("drift/templates"))

    def subscribe_map(self) -> None:
        from hpf_common.ros.qos import qos
        from nav_msgs.msg import OccupancyGrid

        self.node.create_subscription(OccupancyGrid, "map", self.maps.append, qos("map"))

    def subscribe_status(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from hpf_common.ros.qos import qos

        self.node.create_subscription(DiagnosticArray, "drift/status", lambda m: self.status.extend(m.status),
                                      qos("drift/status"))

    def set_params(self, node_name: str, **values) -> list:
        from rclpy.parameter import Parameter
        from rclpy.parameter_client import AsyncParameterClient

        client = AsyncParameterClient(self.node, node_name)
        self.wait(lambda: client.services_are_ready(), f"{node_name}'s parameter services")
        future = client.set_parameters_atomically([Parameter(k, value=v) for k, v in values.items()])
        self.wait(future.done, f"set_parameters on {node_name}")
        return [future.result().result]

    def close(self) -> None:
        self.node.destroy_node()


@pytest.fixture
def probe(rclpy_context):
    p = Probe(rclpy_context)
    yield p
    p.close()


def _times(templates: list[DriftTemplate]) -> list[float]:
    return [float(t.valid_from_s or 0.0) for t in templates]


@pytest.mark.dds
def test_late_joiner_gets_the_whole_latched_forecast(launch, probe) -> None:
    node = launch([FORECAST, "--ros-args", "-p", "source:=[vortex, 'uniform:u=3,v=-1', none]",
                   "-p", "template_times_s:=[0.0, 45.0, 90.5]", "-p", "grid_resolution_m:=50.0",
                   "-p", "grid_size_m:=[1000.0, 600.0]", "-p", "grid_origin_m:=[-100.0, 20.0]"], name="forecast")
    wait_for(lambda: node.output().count("published template") == 3, DEADLINE, f"3 templates: {node.output()}")
    probe.subscribe_templates()  # joins after everything was published
    probe.wait(lambda: len(probe.templates) == 3, "the latched forecast", node)
    got = probe.templates
    start = _times(got)[0]
    assert np.allclose(np.array(_times(got)) - start, [0.0, 45.0, 90.5], atol=1e-6)
    for t in got:
        assert t.grid.shape == (12, 20)
        np.testing.assert_allclose(t.grid.origin, (-100.0, 20.0), atol=1e-3)
        np.testing.assert_allclose(t.grid.spacing_m, (50.0, 50.0), rtol=1e-6)
    want = make_scenario("vortex", GridSpec.square((-100.0, 20.0), 50.0, (12, 20)))
    np.testing.assert_allclose(got[0].components, want.components, atol=1e-5)
    assert np.all(got[1].u == 3.0) and np.all(got[1].v == -1.0)
    assert np.all(got[2].components == 0.0)
    assert node.alive()


@pytest.mark.dds
def test_live_mode_follows_sim_time(launch, probe) -> None:
    from rclpy.qos import QoSProfile
    from rosgraph_msgs.msg import Clock

    node = launch([FORECAST, "--ros-args", "-p", "use_sim_time:=true", "-p", "mode:=live",
                   "-p", "time_reference:=absolute", "-p", "source:=['uniform:u=1,v=0', 'uniform:u=2,v=0']",
                   "-p", "template_times_s:=[5.0, 10.0]", "-p", "grid_resolution_m:=100.0"], name="forecast")
    clock = probe.node.create_publisher(Clock, "clock", QoSProfile(depth=10))
    probe.subscribe_templates()

    def tick(t: float):
        def poll() -> None:
            msg = Clock()
            msg.clock.sec = int(t)
            clock.publish(msg)
            probe.spin()

        return poll

    probe.wait(lambda: clock.get_subscription_count() > 0, "the node's /clock subscription", node)
    # sim time 6 s: only the 5 s template is due; the 10 s one must wait for the clock
    wait_for(lambda: len(probe.templates) >= 1, DEADLINE, f"template 1 at t=6 ({node.output()})", poll=tick(6.0))
    for _ in range(40):  # keep the clock at 6 s for 2 s of wall time: nothing else may be published
        tick(6.0)()
    assert _times(probe.templates) == [5.0]
    wait_for(lambda: len(probe.templates) == 2, DEADLINE, f"template 2 at t=11 ({node.output()})", poll=tick(11.0))
    assert _times(probe.templates) == [5.0, 10.0]
    assert [float(t.u[0, 0]) for t in probe.templates] == [1.0, 2.0]


@pytest.mark.dds
def test_live_mode_wall_clock_publishes_each_at_its_time(launch, probe) -> None:
    probe.subscribe_templates()
    node = launch([FORECAST, "--ros-args", "-p", "mode:=live", "-p", "source:=[none, 'uniform:u=1,v=1']",
                   "-p", "template_times_s:=[0.0, 1.5]", "-p", "grid_resolution_m:=100.0"], name="forecast")
    probe.wait(lambda: len(probe.templates) == 2, "both live templates", node)
    stamps = _times(probe.templates)
    assert stamps[1] - stamps[0] == pytest.approx(1.5, abs=1e-6)
    # causality: no template arrives before it is valid (probe and node share the wall clock)
    for arrival, stamp in zip(probe.arrivals, stamps):
        assert arrival >= stamp - 0.02


@pytest.mark.dds
def test_bad_source_at_runtime_keeps_last_forecast_and_reports(launch, probe) -> None:
    probe.subscribe_status()
    node = launch([FORECAST, "--ros-args", "-p", "source:=['uniform:u=4,v=0']", "-p", "grid_resolution_m:=100.0"],
                  name="forecast")
    wait_for(lambda: "published template" in node.output(), DEADLINE, f"the first forecast: {node.output()}")
    (result,) = probe.set_params("/forecast_node", source=["nosuch:x=1"])
    assert not result.successful and "unknown drift scenario 'nosuch'" in result.reason
    probe.wait(lambda: any(s.level == b"\x02" and "nosuch" in s.message for s in probe.status), "an ERROR status")
    assert node.alive()
    assert node.output().count("rejected parameters") == 1
    probe.subscribe_templates()
    probe.wait(lambda: len(probe.templates) == 1, "the last good forecast", node)
    assert np.all(probe.templates[0].u == 4.0)
    # a good new source replaces the forecast: a late joiner gets only the new one
    (ok,) = probe.set_params("/forecast_node", source=["uniform:u=0,v=7", "none"], template_times_s=[0.0, 30.0])
    assert ok.successful, ok.reason
    probe.wait(lambda: len(probe.templates) >= 3, "the new forecast", node)
    assert [float(t.v[0, 0]) for t in probe.templates[1:]] == [7.0, 0.0]
    from hpf_common.ros.qos import qos
    from sensor_msgs.msg import PointCloud2

    late: list = []
    probe.node.create_subscription(PointCloud2, "drift/templates", late.append, qos("drift/templates"))
    probe.wait(lambda: len(late) == 2, "the new forecast for a late joiner", node)
    for _ in range(20):
        probe.spin()
    assert [float(template_from_msg(m).v[0, 0]) for m in late] == [7.0, 0.0]


def _write_pgm_map(folder: Path, negate: int = 0) -> Path:
    # 3 rows x 4 columns, image top row first: occupied, free, unknown greys
    pixels = np.array([[0, 254, 205, 254], [254, 254, 0, 0], [205, 254, 254, 254]], dtype=np.uint8)
    (folder / "m.pgm").write_bytes(b"P5\n4 3\n255\n" + pixels.tobytes())
    yaml = folder / f"m{negate}.yaml"
    yaml.write_text(f"image: m.pgm\nresolution: 2.5\norigin: [-5.0, 10.0, 0.0]\nnegate: {negate}\n"
                    "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    return yaml


@pytest.mark.dds
def test_map_node_grid_equals_yaml_and_reloads(launch, probe, tmp_path: Path) -> None:
    yaml = _write_pgm_map(tmp_path)
    node = launch([MAP, "--ros-args", "-p", f"yaml_filename:={yaml}"], name="map")
    probe.subscribe_map()
    probe.wait(lambda: len(probe.maps) == 1, "the map", node)
    msg = probe.maps[0]
    assert msg.header.frame_id == "map"
    occ = occupancy_from_msg(msg)
    assert occ.grid == GridSpec.square((-5.0, 10.0), 2.5, (3, 4))
    # row 0 = the image's bottom row; 0 (black) occupied, 254 free, 205 unknown
    np.testing.assert_array_equal(occ.data, [[-1, 0, 0, 0], [0, 0, 100, 100], [100, 0, -1, 0]])
    np.testing.assert_array_equal(occ.data, load_map_yaml(yaml).data)
    from nav_msgs.srv import GetMap

    client = probe.node.create_client(GetMap, "/map_node/map")
    probe.wait(lambda: client.service_is_ready(), "the GetMap service", node)
    future = client.call_async(GetMap.Request())
    probe.wait(future.done, "the GetMap reply", node)
    np.testing.assert_array_equal(occupancy_from_msg(future.result().map).data, occ.data)
    # negate (nav2): p = shade, so black is free and both 254 and the grey 205 (p = 0.80) are occupied
    (ok,) = probe.set_params("/map_node", yaml_filename=str(_write_pgm_map(tmp_path, negate=1)))
    assert ok.successful, ok.reason
    probe.wait(lambda: len(probe.maps) == 2, "the reloaded map", node)
    np.testing.assert_array_equal(occupancy_from_msg(probe.maps[1]).data,
                                  [[100, 100, 100, 100], [100, 100, 0, 0], [0, 100, 100, 100]])
    (bad,) = probe.set_params("/map_node", yaml_filename=str(tmp_path / "nope.yaml"))
    assert not bad.successful and "nope.yaml" in bad.reason
    assert node.alive() and node.output().count("rejected map parameters") == 1


@pytest.mark.dds
def test_forecast_grid_from_map(launch, probe, tmp_path: Path) -> None:
    grid = GridSpec.square((50.0, -30.0), 20.0, (7, 9))
    save_map_yaml(tmp_path / "map.yaml", OccupancyMap(grid, np.zeros(grid.shape, dtype=np.int8)))
    launch([MAP, "--ros-args", "-p", f"yaml_filename:={tmp_path / 'map.yaml'}"], name="map")
    node = launch([FORECAST, "--ros-args", "-p", "grid_from_map:=true", "-p", "source:=[vortex]"], name="forecast")
    probe.subscribe_templates()
    probe.wait(lambda: len(probe.templates) == 1, "a template on the map grid", node)
    t = probe.templates[0]
    assert t.grid.shape == grid.shape
    np.testing.assert_allclose(t.grid.origin, grid.origin, atol=1e-3)
    np.testing.assert_allclose(t.components, make_scenario("vortex", grid).components, atol=1e-5)


def _bag_templates() -> list[DriftTemplate]:
    grid = GridSpec.square((0.0, 0.0), 40.0, (10, 12))
    return [make_scenario("double-gyre", grid, valid_from_s=100.0),
            make_scenario("uniform:u=-2,v=5", grid, valid_from_s=160.0),
            make_scenario("random:seed=7,scale=80", grid, valid_from_s=220.25)]


@pytest.mark.dds
@pytest.mark.parametrize("mode", ["latched", "live"])
def test_bag_replay_through_forecast_node_is_identical(launch, probe, tmp_path: Path, mode: str) -> None:
    from drift_forecast.bag_cli import main as drift_bag

    bag = tmp_path / "fc"
    assert drift_bag(["record", "--source", "double-gyre", "uniform:u=-2,v=5", "random:seed=7,scale=80",
                      "--template-times", "100", "160", "220.25", "--size", "480", "400", "--resolution", "40",
                      "--out", str(bag), "--storage", "sqlite3" if mode == "live" else "mcap"]) == 0
    assert drift_bag(["info", str(bag)]) == 0
    probe.subscribe_templates()
    node = launch([FORECAST, "--ros-args", "-p", f"source:=['bag:{bag}']", "-p", "time_reference:=absolute",
                   "-p", f"mode:={mode}", "-p", "bag_rate:=60.0"], name="forecast")
    probe.wait(lambda: len(probe.templates) == 3, "the replayed forecast", node)
    assert _times(probe.templates) == [100.0, 160.0, 220.25]
    if mode == "live":  # 60x the original timing: 60 s and 120.25 s after the first become 1 s and 2 s
        # when the node published them (its log stamps; arrivals may bunch while discovery completes)
        pattern = r"\[INFO\] \[([0-9.]+)\] \[forecast_node\]: published template"
        wait_for(lambda: len(re.findall(pattern, node.output())) == 3, DEADLINE, "3 publication log lines")
        published = np.array([float(m) for m in re.findall(pattern, node.output())])
        # template i is due at load + (T_i - T_0) / 60; the first goes out at load plus the time to build the
        # messages (< 0.25 s), the others on the node's timer, never early
        np.testing.assert_array_less(np.array([0.0, 1.0, 120.25 / 60]) - 0.25, published - published[0])
    for got, want in zip(probe.templates, _bag_templates()):
        assert got.grid.shape == want.grid.shape
        np.testing.assert_array_equal(got.components, want.components.astype(np.float32))


@pytest.mark.dds
def test_foreign_bag_replays_with_relative_time(launch, probe, tmp_path: Path) -> None:
    from test_bags_forecast import _foreign_bag

    _foreign_bag(tmp_path / "rec", {"/drift/templates": _bag_templates()}, plugin="MCAP")
    probe.subscribe_templates()
    node = launch([FORECAST, "--ros-args", "-p", f"source:=['bag:{tmp_path / 'rec'}']"], name="forecast")
    probe.wait(lambda: len(probe.templates) == 3, "the replayed foreign bag", node)
    stamps = np.array(_times(probe.templates))
    np.testing.assert_allclose(stamps - stamps[0], [0.0, 60.0, 120.25], atol=1e-6)  # spacing kept, first at start
    assert stamps[0] > 1e9  # relative to the node's (wall) clock
    for got, want in zip(probe.templates, _bag_templates()):
        np.testing.assert_array_equal(got.components, want.components.astype(np.float32))


# ---- the node's ROS-free logic: configuration, loading, schedule (no DDS) ----

@pytest.mark.parametrize(
    ("kw", "pattern"),
    [
        ({"source": ()}, "source must be one or more"),
        ({"source": ("vortex", " ")}, "source must be one or more"),
        ({"source": ("bag:/x", "vortex")}, "bag:PATH source must be the only"),
        ({"template_times_s": (0.0, 0.0)}, "strictly increasing"),
        ({"template_times_s": (float("nan"),)}, "strictly increasing"),
        ({"time_reference": "utc"}, "time_reference"),
        ({"mode": "burst"}, "mode must be one of"),
        ({"frame_id": ""}, "frame_id"),
        ({"grid_origin_m": (0.0,)}, "grid_origin_m"),
        ({"grid_size_m": (100.0, -1.0)}, "grid_size_m"),
        ({"grid_resolution_m": 0.0}, "grid_resolution_m"),
        ({"bag_rate": -1.0}, "bag_rate"),
        ({"netcdf_options": ("level",)}, "not key=value"),
        ({"netcdf_options": ("level=high",)}, "must be a number"),
        ({"netcdf_options": ("variables=u",)}, "U/V"),
        ({"netcdf_options": ("height=3",)}, "unknown netcdf option 'height'"),
    ],
)
def test_forecast_config_rejects(kw: dict, pattern: str) -> None:
    from drift_forecast.forecast import ForecastConfig

    with pytest.raises(ValueError, match=pattern):
        ForecastConfig(**kw)


def test_netcdf_options_parse() -> None:
    from drift_forecast.forecast import netcdf_kwargs

    assert netcdf_kwargs(("level=850", "lat0=47.5", "variables=water_u/water_v", "absolute_time=true")) == {
        "level": 850.0, "lat0": 47.5, "variables": ("water_u", "water_v"), "absolute_time": True}


def test_schedule_relative_absolute_latched_live_and_bag() -> None:
    from drift_forecast.forecast import ForecastConfig, load_forecast, schedule

    cfg = ForecastConfig(source=("none", "uniform:u=1,v=0"), template_times_s=(0.0, 30.0), grid_resolution_m=100.0)
    templates = load_forecast(cfg, cfg.scenario_grid())
    assert [t.valid_from_s for t in templates] == [0.0, 30.0]
    # latched, relative: all now, stamps from the node start
    assert [(d, t.valid_from_s) for d, t in schedule(templates, cfg, 100.0, 104.0)] == [(104.0, 100.0), (104.0, 130.0)]
    live = ForecastConfig(**{**cfg.__dict__, "mode": "live", "time_reference": "absolute"})
    assert [(d, t.valid_from_s) for d, t in schedule(templates, live, 100.0, 104.0)] == [(0.0, 0.0), (30.0, 30.0)]
    bag_templates = [t.with_time(s) for t, s in zip(templates, (1000.0, 1060.0))]
    bag = ForecastConfig(source=("bag:/x",), mode="live", bag_rate=2.0)
    assert [(d, t.valid_from_s) for d, t in schedule(bag_templates, bag, 5.0, 8.0)] == [(8.0, 5.0), (38.0, 65.0)]
    fast = ForecastConfig(source=("bag:/x",), mode="live", bag_rate=0.0, time_reference="absolute")
    assert [(d, t.valid_from_s) for d, t in schedule(bag_templates, fast, 5.0, 8.0)] == [(8.0, 1000.0), (8.0, 1060.0)]


def test_load_forecast_times_rules() -> None:
    from drift_forecast.forecast import ForecastConfig, load_forecast

    cfg = ForecastConfig(source=("vortex",), grid_resolution_m=100.0)
    (one,) = load_forecast(cfg, cfg.scenario_grid())
    assert one.valid_from_s == 0.0 and one.grid.shape == (10, 10)
    with pytest.raises(ValueError, match="set template_times_s"):
        load_forecast(ForecastConfig(source=("vortex", "none")), cfg.scenario_grid())
    with pytest.raises(ValueError, match="template_times_s has 1 entries, source gives 2"):
        load_forecast(ForecastConfig(source=("vortex", "none"), template_times_s=(0.0,)), cfg.scenario_grid())
    with pytest.raises(ValueError, match="bag .* does not exist"):
        load_forecast(ForecastConfig(source=("bag:/no/such/bag",)), None)


@pytest.mark.dds
def test_shipped_parameter_files_run(launch, probe) -> None:
    from ros_harness import REPO

    config = REPO / "src" / "drift_forecast" / "config"
    demo_map = config / "maps" / "demo.yaml"
    launch([MAP, "--ros-args", "--params-file", str(config / "map_node.yaml"), "-p", f"yaml_filename:={demo_map}"],
           name="map")
    node = launch([FORECAST, "--ros-args", "--params-file", str(config / "forecast_node.yaml")], name="forecast")
    probe.subscribe_templates()
    probe.subscribe_map()
    probe.wait(lambda: len(probe.templates) == 2 and len(probe.maps) == 1, "the shipped configuration", node)
    assert np.diff(_times(probe.templates)).tolist() == [120.0]
    np.testing.assert_array_equal(occupancy_from_msg(probe.maps[0]).data, load_map_yaml(demo_map).data)
