"""forecast_node: publish drift templates on ``drift/templates`` (DESIGN.md 5.1).

Parameters (see ``config/forecast_node.yaml`` and ``docs/forecast_nodes.md``): ``source``
(SPECs, one file holding a sequence, or ``bag:PATH``), ``template_times_s``,
``time_reference`` (``relative`` to the load instant | ``absolute``), ``frame_id``,
``mode`` (``latched`` | ``live``), the scenario grid (``grid_origin_m``,
``grid_resolution_m``, ``grid_size_m``, or ``grid_from_map`` to take it from ``map``),
``bag_rate`` and ``bag_topic``. A new ``source`` is loaded inside the set-parameters
callback: a source that fails is rejected with its reason (one error line and an ERROR
diagnostic on ``drift/status``) and the last good forecast stays published.
"""

from __future__ import annotations

from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from hpf_common.grid import GridSpec
from hpf_common.ros.node import ManagedNode, run_node
from hpf_common.ros.params import Param, declare_parameters
from hpf_common.ros.qos import qos
from hpf_common.ros.status import status_to_msg
from nav_msgs.msg import OccupancyGrid
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterUninitializedException
from rclpy.parameter import Parameter
from sensor_msgs.msg import PointCloud2

from . import codec
from .forecast import MODES, TIME_REFERENCES, ForecastConfig, load_forecast, schedule
from .sources import is_file_spec

_D = ForecastConfig  # the defaults are the config's (class attributes of the dataclass fields)
#: The node's parameters: one per :class:`~drift_forecast.forecast.ForecastConfig` field, its default the field's.
PARAMS: dict[str, Param] = {
    "source": Param(_D.source, "SPECs (one per template), a .npz/.nc sequence or bag:PATH", array_type="string"),
    "template_times_s": Param(_D.template_times_s, "valid-from time of each template, s", array_type="double"),
    "time_reference": Param(_D.time_reference, "relative (to the load instant) | absolute", choices=TIME_REFERENCES),
    "frame_id": Param(_D.frame_id, "frame of the published templates"),
    "mode": Param(_D.mode, "latched (all at once) | live (each at its time)", choices=MODES),
    "grid_origin_m": Param(_D.grid_origin_m, "scenario grid lower-left corner [x, y], m", array_type="double"),
    "grid_resolution_m": Param(_D.grid_resolution_m, "scenario grid cell size, m", (1e-3, 1e5)),
    "grid_size_m": Param(_D.grid_size_m, "scenario grid extent [width, height], m", array_type="double"),
    "grid_from_map": Param(_D.grid_from_map, "take the scenario grid from the map topic"),
    "bag_rate": Param(_D.bag_rate, "live bag replay speed (1 = original, 0 = at once)", (0.0, 1000.0)),
    "bag_topic": Param(_D.bag_topic, "PointCloud2 topic in the bag ('' = drift/templates)"),
    "netcdf_options": Param(_D.netcdf_options, "NetCDF reading: key=value (level, lat0, lon0, fill_value, "
                            "variables=U/V, absolute_time)", array_type="string"),
}


class ForecastNode(ManagedNode):
    """Loads the forecast, publishes it latched or live, reports on drift/status (a managed node).

    ``configure`` loads the forecast; the templates go out from ``activate`` on ('relative' template times count
    from ``configure``). A bag replayed live starts its replay clock at activation, as ``ros2 bag play`` starts
    when it runs: a slow configure-to-activate gap never bunches its first templates.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("forecast_node", **kwargs)
        declare_parameters(self, PARAMS)
        self._map_grid: GridSpec | None = None
        self._pending: list[tuple[float, PointCloud2]] = []
        self._loaded_at_s: float | None = None  # when an inactive node loaded a live bag replay (shifted on activate)
        self._staged: tuple[ForecastConfig, list[tuple[float, PointCloud2]] | None] | None = None
        self._cfg = ForecastConfig()
        self._status: Any = None
        self._last_status: DiagnosticArray | None = None
        self._start_s = self._now_s()
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._after_set)
        self.start_managed()

    def configure_node(self) -> None:
        """The publishers, the map subscription and the release timer; load the forecast (errors are reported)."""
        self._pub = self.create_publisher(PointCloud2, "drift/templates", qos("drift/templates"))
        self._status = self.create_publisher(DiagnosticArray, "drift/status", qos("drift/status"))
        self._start_s = self._now_s()  # 'relative' template times count from here (sim time: usually 0)
        self.create_subscription(OccupancyGrid, "map", self._on_map, qos("map"))
        self.create_timer(0.05, self._tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        try:
            self._cfg = self._config({})
        except ValueError as exc:
            self._report(DiagnosticStatus.ERROR, f"bad parameters: {exc}")
            return
        self._load_and_publish(self._cfg)

    def _config(self, changes: dict[str, Any]) -> ForecastConfig:
        values: dict[str, Any] = {}
        for name in PARAMS:
            try:
                value = changes[name] if name in changes else self.get_parameter(name).value
            except ParameterUninitializedException:
                value = ()
            values[name] = tuple(value) if isinstance(value, (list, tuple)) or hasattr(value, "tolist") else value
        return ForecastConfig(**values)  # type: ignore[arg-type]

    def _grid(self, cfg: ForecastConfig) -> GridSpec | None:
        return self._map_grid if cfg.grid_from_map else cfg.scenario_grid()

    def _prepare(self, cfg: ForecastConfig) -> list[tuple[float, PointCloud2]] | None:
        """(publish-at, message) of cfg's forecast; None while waiting for the map; ValueError if it fails."""
        needs_grid = cfg.bag_path is None and not all(is_file_spec(s) for s in cfg.source)
        grid = self._grid(cfg)
        if needs_grid and grid is None:
            self._report(DiagnosticStatus.WARN, "waiting for a map on 'map' (grid_from_map)")
            return None
        plan = schedule(load_forecast(cfg, grid), cfg, self._start_s, self._now_s())
        return [(due, codec.template_to_msg(t, frame_id=cfg.frame_id)) for due, t in plan]

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        self._staged = None
        if not any(p.name in PARAMS for p in params):
            return SetParametersResult(successful=True)
        try:
            cfg = self._config({p.name: p.value for p in params if p.name in PARAMS})
            messages = self._prepare(cfg)
        except (ValueError, OSError) as exc:
            self.get_logger().error(f"rejected parameters: {exc}")
            self._report(DiagnosticStatus.ERROR, str(exc))
            return SetParametersResult(successful=False, reason=str(exc))
        self._staged = (cfg, messages)
        return SetParametersResult(successful=True)

    def _after_set(self, params: list[Parameter]) -> None:
        if self._staged is not None:
            self._cfg, messages = self._staged
            self._staged = None
            if messages is not None and self.lifecycle_state in ("inactive", "active"):  # else configure loads it
                self._install(messages)

    def activate_node(self) -> None:
        """Say again what configure loaded (the inactive publisher dropped it); the templates go out on the tick."""
        if self._loaded_at_s is not None:  # a live bag replay: its pace counts from now
            shift = self._now_s() - self._loaded_at_s
            self._pending = [(due + shift, msg) for due, msg in self._pending]
            self._loaded_at_s = None
        if self._last_status is not None:
            self._status.publish(self._last_status)

    def release_node(self) -> None:
        """Forget the templates not yet published."""
        self._pending = []

    def _on_map(self, msg: OccupancyGrid) -> None:
        try:
            grid = codec.occupancy_from_msg(msg, frame_id=self._cfg.frame_id).grid
        except ValueError as exc:
            self.get_logger().error(f"ignoring map: {exc}")
            self._report(DiagnosticStatus.ERROR, f"bad map: {exc}")
            return
        if grid != self._map_grid:
            self._map_grid = grid
            if self._cfg.grid_from_map:
                self._load_and_publish(self._cfg)

    def _load_and_publish(self, cfg: ForecastConfig) -> None:
        try:
            messages = self._prepare(cfg)
        except (ValueError, OSError) as exc:
            self.get_logger().error(f"cannot load source {list(cfg.source)}: {exc}")
            self._report(DiagnosticStatus.ERROR, str(exc))
            return
        if messages is not None:
            self._install(messages)

    def _now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _install(self, messages: list[tuple[float, PointCloud2]]) -> None:
        """Replace the forecast: a fresh publisher so late joiners never get the old templates."""
        if len(messages) > qos("drift/templates").depth:
            depth = qos("drift/templates").depth
            self.get_logger().warning(f"{len(messages)} templates; late joiners get only the last {depth}")
        self.destroy_publisher(self._pub)
        self._pub = self.create_publisher(PointCloud2, "drift/templates", qos("drift/templates"))
        self._pending = list(messages)
        live_bag = self._cfg.bag_path is not None and self._cfg.mode == "live" and self._cfg.bag_rate > 0
        self._loaded_at_s = self._now_s() if live_bag and self.lifecycle_state != "active" else None
        first = messages[0][1]
        stamps = " ".join(f"{codec.stamp_to_seconds(m.header.stamp):.3f}" for _, m in messages)
        self._report(DiagnosticStatus.OK, f"{len(messages)} templates from {list(self._cfg.source)} ({self._cfg.mode})",
                     templates=str(len(messages)), stamps_s=stamps, grid=f"{first.width}x{first.height} points")
        self._tick()

    def _tick(self) -> None:
        if self.lifecycle_state != "active":  # kept until activation
            return
        now = self._now_s()
        while self._pending and self._pending[0][0] <= now + 1e-9:
            _, msg = self._pending.pop(0)
            self._pub.publish(msg)
            self.get_logger().info(f"published template valid from {codec.stamp_to_seconds(msg.header.stamp):.3f} s")

    def _report(self, level: bytes, message: str, **values: str) -> None:
        lvl = int.from_bytes(level, "little") if isinstance(level, bytes) else int(level)
        arr = status_to_msg(lvl, message, values, stamp_s=self._now_s(), name="forecast_node: forecast",
                            hardware_id=self.get_fully_qualified_name(), float_digits=None)
        self._last_status = arr
        if self._status is not None:  # unconfigured: the log line only
            self._status.publish(arr)


def main(args: list[str] | None = None) -> None:
    """Run the forecast node until Ctrl-C."""
    run_node(ForecastNode, args, name="forecast_node")


if __name__ == "__main__":
    main()
