"""The hold orbit (hpf_controller.hold): the Lyapunov vector field, its centre, and the fixed-wing flying it in wind."""

import numpy as np
import pytest
from drift_forecast.scenarios import make_scenario
from hpf_common.grid import GridSpec
from hpf_common.guidance import GuidanceField
from hpf_controller.control_law import ControllerConfig, HyperStateController
from hpf_controller.hold import hold_orbit, orbit_direction
from hpf_controller.models import FixedWingModel
from hpf_controller.simulation import SimulationConfig, WindModel, simulate_closed_loop

CENTRE = np.array([300.0, 300.0])


def _orbit_field(grid, centre, radius, clockwise=False):
    x, y = grid.cell_centres()
    pts = np.stack([x.ravel(), y.ravel()], axis=1)
    d = np.stack([orbit_direction(p, centre, radius, clockwise=clockwise) for p in pts], axis=1)
    return GuidanceField(grid, np.zeros(x.shape), d.reshape(2, *x.shape))


@pytest.mark.parametrize("clockwise", [False, True])
def test_orbit_field_is_unit_inward_outside_outward_inside_tangent_on_the_circle(clockwise):
    rng = np.random.default_rng(3)
    radius = 80.0
    sign = -1.0 if clockwise else 1.0
    for _ in range(200):
        p = CENTRE + rng.uniform(-400, 400, 2)
        v = orbit_direction(p, CENTRE, radius, clockwise=clockwise)
        d = p - CENTRE
        r = np.hypot(*d)
        assert abs(np.hypot(*v) - 1.0) < 1e-12
        radial = float(v @ d / r)
        if r > radius * 1.01:
            assert radial < 0  # toward the circle
        elif r < radius * 0.99:
            assert radial > 0
        # the rotation sense: counter-clockwise has a positive cross product d x v
        assert sign * (d[0] * v[1] - d[1] * v[0]) > 0
    on = CENTRE + radius * np.array([np.cos(0.7), np.sin(0.7)])
    v = orbit_direction(on, CENTRE, radius, clockwise=clockwise)
    assert abs(v @ (on - CENTRE)) < 1e-9  # tangent on the circle
    assert np.allclose(orbit_direction(CENTRE, CENTRE, radius), [1.0, 0.0])  # defined at the centre


def _circle_clearance(field, orbit):
    """Least distance from the orbit's circle to a blocked cell (as a square) or the map edge, m."""
    grid = field.grid
    x, y = grid.cell_centres()
    blocked = np.hypot(field.direction[0], field.direction[1]) == 0
    ang = np.linspace(0.0, 2 * np.pi, 720, endpoint=False)
    px = orbit.centre[0] + orbit.radius_m * np.cos(ang)
    py = orbit.centre[1] + orbit.radius_m * np.sin(ang)
    hx, hy = grid.spacing_m[0] / 2, grid.spacing_m[1] / 2
    x0, y0 = x[0, 0] - hx, y[0, 0] - hy
    x1, y1 = x[0, -1] + hx, y[-1, 0] + hy
    edge = np.min(np.stack([px - x0, x1 - px, py - y0, y1 - py]))
    if not blocked.any():
        return float(edge)
    cx, cy = x[blocked], y[blocked]
    ddx = np.maximum(np.abs(px[:, None] - cx[None]) - hx, 0.0)
    ddy = np.maximum(np.abs(py[:, None] - cy[None]) - hy, 0.0)
    return float(min(edge, np.hypot(ddx, ddy).min()))


def test_every_hold_orbit_keeps_its_clearance_from_obstacles_and_the_map_edge():
    """Over random hold points and headings beside a block and the map edge: the circle keeps max(r/2, 20 m)."""
    field = _open_field(block=lambda x, y: (np.abs(x - 500) < 60) & (np.abs(y - 500) < 60))
    rng = np.random.default_rng(7)
    through = centred = refused = 0
    for _ in range(300):
        p = rng.uniform(0.0, 1000.0, 2)
        if np.hypot(*field.sample_direction(p[None])[0]) == 0:
            continue
        heading = rng.uniform(-np.pi, np.pi) if rng.random() < 0.8 else None
        try:
            orbit = hold_orbit(field, p, 80.0, heading_rad=heading, clockwise=bool(rng.random() < 0.5))
        except ValueError as exc:
            assert "no room to hold" in str(exc)
            refused += 1
            continue
        assert 40.0 - 1e-9 <= orbit.radius_m <= 80.0
        assert _circle_clearance(field, orbit) >= max(0.5 * orbit.radius_m, 20.0) - 1e-6, (p, heading, orbit)
        if orbit.fix is not None:
            through += 1
            assert abs(np.hypot(*(orbit.centre - p)) - orbit.radius_m) < 1e-9
        else:
            centred += 1
            assert np.allclose(orbit.centre, p)
    assert through > 100 and centred > 10 and refused > 10, (through, centred, refused)


def test_without_room_for_an_orbit_through_the_fix_it_centres_on_the_fix_or_refuses():
    field = _open_field(block=lambda x, y: (np.abs(x - 500) < 60) & (np.abs(y - 500) < 60))
    orbit = hold_orbit(field, np.array([500.0, 250.0]), 80.0)  # no heading: centred on the hold point
    assert orbit.fix is None and np.allclose(orbit.centre, [500.0, 250.0]) and orbit.radius_m == 80.0
    assert not orbit.release(np.array([500.0, 330.0]), 0.0, 0.5) and orbit.release(np.zeros(2), 0.0, 0.0)
    # 40 m from two map edges: neither an orbit through it nor one around it has room
    with pytest.raises(ValueError, match="no room to hold"):
        hold_orbit(field, np.array([40.0, 40.0]), 80.0, heading_rad=0.0)
    grid = field.grid
    with pytest.raises(ValueError, match="no free cell"):
        hold_orbit(GuidanceField(grid, np.ones(grid.shape), np.zeros((2, *grid.shape))), np.zeros(2), 80.0)
    with pytest.raises(ValueError, match="radius_m"):
        hold_orbit(field, np.zeros(2), -1.0)


@pytest.mark.parametrize("spec", ["uniform:u=7,v=0", "uniform:u=6,v=8", "vortex:direction=ccw,strength=7"])
def test_fixed_wing_holds_the_orbit_in_wind(spec):
    """The hold tracks the circle through the wind triangle: it stays put, unlike a constant-bank loiter.

    Still-air turn radius at 15 m/s and the 0.7 rad bank limit: 27 m; ground speeds here reach 15 m/s
    along the orbit (the law holds the cruise ground speed) with up to 10 m/s of wind.
    """
    grid = GridSpec.square((0.0, 0.0), 5.0, (200, 200))
    radius = 80.0
    field = _orbit_field(grid, CENTRE, radius)
    drift = make_scenario(spec, grid)
    ctl = HyperStateController(FixedWingModel(), ControllerConfig(cruise_speed_mps=15.0, target_altitude_m=100.0,
                                                                  min_air_speed_mps=12.0))
    res = simulate_closed_loop(ctl, field, (100.0, 100.0, 100.0), 0.785, wind=WindModel([drift]),
                               config=SimulationConfig(duration_s=120.0))
    assert res.status == "timeout"  # no stall, ground or workspace event in 120 s
    xy, t = np.asarray(res.X)[:, :2], np.asarray(res.t)
    r = np.hypot(xy[:, 0] - CENTRE[0], xy[:, 1] - CENTRE[1])
    settled = t > 40.0
    # for the 80 s after settling the vehicle stays within 12 m of the circle about the FIXED centre: the orbit
    # does not drift (a constant-bank loiter would move 560-800 m with the air mass in that time)
    assert np.all(np.abs(r[settled] - radius) < 12.0), (r[settled].min(), r[settled].max())
    # it goes round (counter-clockwise): the unwrapped angle grows by more than one turn after settling
    ang = np.unwrap(np.arctan2(xy[settled, 1] - CENTRE[1], xy[settled, 0] - CENTRE[0]))
    assert ang[-1] - ang[0] > 2 * np.pi


def _open_field(n=200, res=5.0, block=None):
    grid = GridSpec.square((0.0, 0.0), res, (n, n))
    x, y = grid.cell_centres()
    d = np.stack([np.ones(x.shape), np.zeros(x.shape)])
    if block is not None:
        d[:, block(x, y)] = 0.0
    return GuidanceField(grid, np.zeros(x.shape), d)


@pytest.mark.parametrize("heading", [0.3, 2.0, -2.5])
def test_orbit_passes_through_the_fix_along_the_heading(heading):
    field = _open_field()
    fix = np.array([500.0, 500.0])
    for cw in (False, True):
        orbit = hold_orbit(field, fix, 80.0, heading_rad=heading, clockwise=cw)
        assert orbit.fix is not None and not orbit.reduced and orbit.clockwise is cw
        assert abs(np.hypot(*(orbit.centre - fix)) - 80.0) < 1e-9  # on the circle
        v = orbit.direction(fix)
        assert np.allclose(v, [np.cos(heading), np.sin(heading)], atol=1e-9)  # and tangent to the track there


def test_orbit_through_the_fix_shrinks_or_flips_to_fit():
    field = _open_field()
    # the launch point of two_templates, 100 m from two map edges, heading north-east: 80 m does not fit
    orbit = hold_orbit(field, np.array([100.0, 100.0]), 80.0, heading_rad=0.785)
    assert orbit.fix is not None and orbit.reduced and 40.0 <= orbit.radius_m < 80.0
    assert _circle_clearance(field, orbit) >= max(0.5 * orbit.radius_m, 20.0)
    # heading along the south edge, 60 m from it: a counter-clockwise orbit fits (north side), clockwise flips
    orbit = hold_orbit(field, np.array([500.0, 60.0]), 80.0, heading_rad=0.0, clockwise=True)
    assert orbit.fix is not None and not orbit.clockwise and orbit.centre[1] > 60.0
    # wedged between a wall and the edge: no orbit through the fix, and no room around it either
    wall = _open_field(block=lambda x, y: (y > 80) & (y < 120) & (x < 900))
    with pytest.raises(ValueError, match="no room to hold"):
        hold_orbit(wall, np.array([300.0, 40.0]), 80.0, heading_rad=0.0)


def test_release_at_the_fix_on_the_pass_nearest_the_stamp():
    orbit = hold_orbit(_open_field(), np.array([500.0, 500.0]), 80.0, heading_rad=0.0)
    lap = orbit.period_s
    assert lap == pytest.approx(2 * np.pi * 80.0 / 15.0)
    assert hold_orbit(_open_field(), np.array([500.0, 500.0]), 80.0, heading_rad=0.0, speed_mps=25.0).period_s == \
        pytest.approx(2 * np.pi * 80.0 / 25.0)  # the lap at the ground speed the law holds
    at_fix, east, west = np.array([505.0, 502.0]), 0.1, np.pi
    assert not orbit.release(at_fix, east, ahead_s=0.6 * lap)  # more than half a lap early: one more lap
    assert orbit.release(at_fix, east, ahead_s=0.4 * lap)
    assert orbit.release(at_fix, east, ahead_s=-0.3 * lap)  # late: leave on this pass
    assert not orbit.release(at_fix, west, ahead_s=0.0)  # through the fix the wrong way (re-joining the orbit)
    assert not orbit.release(np.array([500.0, 660.0]), east, ahead_s=0.0)  # across the circle
    assert orbit.release(np.array([500.0, 660.0]), west, ahead_s=-1.01 * lap)  # a lap late: leave anyway
    centred = hold_orbit(_open_field(), np.array([500.0, 500.0]), 80.0)  # no heading: centred, left at the stamp
    assert centred.fix is None
    assert not centred.release(at_fix, east, 0.5) and centred.release(np.zeros(2), west, 0.0)


def test_fixed_wing_comes_back_through_the_fix_every_lap_in_wind():
    """The release needs the vehicle back at the fix, heading as it left: in 7 m/s of wind, every lap."""
    field = _open_field()
    fix, heading = np.array([300.0, 300.0]), 0.785
    orbit = hold_orbit(field, fix, 80.0, heading_rad=heading)
    grid = field.grid
    drift = make_scenario("vortex:direction=ccw,strength=7", grid)
    ctl = HyperStateController(FixedWingModel(), ControllerConfig(cruise_speed_mps=15.0, target_altitude_m=100.0,
                                                                  min_air_speed_mps=12.0))
    res = simulate_closed_loop(ctl, _orbit_field(grid, orbit.centre, orbit.radius_m), (*fix, 100.0), heading,
                               wind=WindModel([drift]), config=SimulationConfig(duration_s=3.2 * orbit.period_s))
    assert res.status == "timeout"
    X, t = np.asarray(res.X), np.asarray(res.t)
    vel = np.gradient(X[:, :2], t, axis=0)
    track = np.arctan2(vel[:, 1], vel[:, 0])
    passes = np.array([orbit.release(X[i, :2], track[i], ahead_s=0.0) for i in range(len(t))])
    later = t > 0.5 * orbit.period_s
    hits = t[later & passes]
    assert hits.size, "never back through the fix"
    # one pass per lap: the gaps between passes are about one lap
    starts = hits[np.r_[True, np.diff(hits) > 5.0]]
    assert len(starts) >= 2
    assert np.all(np.abs(np.diff(starts) - orbit.period_s) < 0.35 * orbit.period_s), (starts, orbit.period_s)
