"""The vehicle nodes' parameter values -> validated core objects, ROS-free.

``controller_node`` and ``simulator_node`` declare their parameters (their ``PARAMS``); these functions turn a
mapping of the values into what their cores run, and raise ``ValueError`` naming the offending value, so a node's
configure and its set-parameters callback validate the same way. :func:`options_from_values` fills a core's frozen
options (``FlightConfig``, ``VehicleSimConfig``) from the parameters of the same names.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import fields
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from .control_law import ControllerConfig, HyperStateController, loiter_controls
from .models import FixedWingModel, FixedWingParams, SphericalModel, make_model
from .simulation import ForecastError, Simulator, WindModel

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

__all__ = ["controller_from_values", "options_from_values", "simulator_from_values", "vehicle_from_values"]

_Options = TypeVar("_Options", bound="DataclassInstance")


def options_from_values(options: type[_Options], values: Mapping[str, Any]) -> _Options:
    """The frozen dataclass ``options`` with each field taken from the parameter of its name (others ignored)."""
    return options(**{f.name: values[f.name] for f in fields(options)})


def controller_from_values(v: Mapping[str, Any]) -> HyperStateController:
    """The hyper-state controller from ``controller_node`` parameter values (ValueError names the value)."""
    def vec(name: str) -> tuple[float, ...] | None:
        x = tuple(float(a) for a in v[name])
        return None if x in ((), (0.0,)) else x

    config = ControllerConfig(
        cruise_speed_mps=v["cruise_speed_mps"], target_altitude_m=v["target_altitude_m"] if v["hold_altitude"]
        else None, altitude_gain_per_s=v["altitude_gain_per_s"], max_climb_rate_mps=v["max_climb_rate_mps"],
        max_flight_path_angle_rad=v["max_flight_path_angle_rad"],
        gain_lambda=vec("gain_lambda"), gain_u=vec("gain_u"), rate_limit=vec("rate_limit"), law=v["law"],
        wind_compensation=v["wind_compensation"], min_air_speed_mps=v["min_air_speed_mps"] or None,
        max_air_speed_mps=v["max_air_speed_mps"] or None, speed_reference=v["speed_reference"])
    model = make_model(v["model"])
    loiter_controls(model, v["loiter_airspeed_mps"], v["loiter_bank_rad"])  # raises if it cannot trim
    return HyperStateController(model, config)


def vehicle_from_values(v: Mapping[str, Any]) -> tuple[FixedWingModel | SphericalModel, ForecastError]:
    """Model and forecast error from ``simulator_node`` parameter values (ValueError names the value)."""
    lag, period = v["max_command_lag_s"], v["odom_period_s"]
    if 0 < lag < 2 * period:
        # the controller's sim-time timer must be able to fire inside the lag, or every command stalls the clock
        raise ValueError(f"max_command_lag_s must be 0 (off) or >= 2 odom_period_s ({2 * period:g} s), and at least "
                         f"the controller's period plus one odometry period; got {lag:g}")
    if v["model"] == "spherical":
        model: FixedWingModel | SphericalModel = SphericalModel()
    elif v["model"] == "fixed_wing":
        model = FixedWingModel(FixedWingParams(
            mass_kg=v["mass_kg"], wing_area_m2=v["wing_area_m2"], cl0=v["cl0"], cl_alpha_per_rad=v["cl_alpha_per_rad"],
            cd0=v["cd0"], induced_drag_k=v["induced_drag_k"], thrust_bounds_n=(0.0, v["max_thrust_n"]),
            alpha_bounds_rad=(v["alpha_min_rad"], v["alpha_max_rad"]), bank_bounds_rad=(-v["max_bank_rad"],
                                                                                        v["max_bank_rad"]),
            stall_speed_mps=v["stall_speed_mps"], cruise_airspeed_mps=v["initial_airspeed_mps"]))  # start above stall
    else:
        raise ValueError(f"model must be fixed_wing or spherical, got {v['model']!r}")
    model.trim(v["initial_airspeed_mps"])  # raises if the start cannot trim
    error = ForecastError(seed=v["forecast_error_seed"], speed_scale_sigma=v["forecast_error_speed_scale"],
                          direction_sigma_rad=v["forecast_error_direction_rad"],
                          bias_sigma_mps=v["forecast_error_bias_mps"], gust_sigma_mps=v["forecast_error_gust_mps"],
                          gust_wavelength_m=v["forecast_error_gust_wavelength_m"])
    return model, error


def simulator_from_values(v: Mapping[str, Any]) -> Simulator:
    """The plant at its start pose (``start_*``, level trim at ``initial_airspeed_mps``) from parameter values."""
    model, error = vehicle_from_values(v)
    trim = model.trim(v["initial_airspeed_mps"])
    lam = trim.lam.copy()
    lam[model.heading_index] = v["start_heading_rad"]
    return Simulator(model, np.array([v["start_x_m"], v["start_y_m"], v["start_z_m"]]), lam, trim.u,
                     wind=WindModel(error=error), ground_altitude_m=v["ground_altitude_m"], dt_s=v["dt_s"])
