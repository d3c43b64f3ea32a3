"""speed_reference: the cruise speed as the ground speed (the paper) or the airspeed (the Zermelo kinematics)."""

from __future__ import annotations

import numpy as np
import pytest
from hpf_controller.control_law import ControllerConfig, air_demand, desired_velocity

VA = 15.0


@pytest.mark.parametrize("wind", [(5.0, 0.0, 0.0), (-5.0, 0.0, 0.0), (2.0, 4.0, 0.0), (-3.0, -6.0, 0.0)])
def test_air_reference_flies_the_cruise_airspeed_and_the_zermelo_ground_speed(wind: tuple) -> None:
    w = np.array(wind)
    d = np.array([0.6, 0.8])
    cfg = ControllerConfig(cruise_speed_mps=VA, target_altitude_m=None, speed_reference="air",
                           min_air_speed_mps=8.0, max_air_speed_mps=25.0)
    a = air_demand(desired_velocity(d, np.zeros(3), cfg), w, cfg)
    assert np.hypot(a[0], a[1]) == pytest.approx(VA)  # the airspeed is the cruise speed, whatever the wind
    ground = a[:2] + w[:2]
    along = float(w[:2] @ d)
    cross = w[:2] - along * d
    zermelo = along + np.sqrt(VA**2 - cross @ cross)
    np.testing.assert_allclose(ground, zermelo * d, atol=1e-9)  # on the track, at the Zermelo ground speed
    # the paper's reference keeps the ground speed at the cruise speed instead (the airspeed changes)
    paper = ControllerConfig(cruise_speed_mps=VA, target_altitude_m=None, min_air_speed_mps=8.0,
                             max_air_speed_mps=25.0)
    g = air_demand(desired_velocity(d, np.zeros(3), paper), w, paper)[:2] + w[:2]
    np.testing.assert_allclose(g, VA * d, atol=1e-9)


def test_speed_reference_is_validated() -> None:
    with pytest.raises(ValueError, match="speed_reference"):
        ControllerConfig(speed_reference="water")
