"""The failsafe loiter (hpf_controller.failsafe): the radius rule, the geofenced circle, and the fixed-wing flying it.

The closed loop is the vehicle side's (the simulator's autopilot hold): the truth state of a
:class:`Simulator` in, the loiter's own hyper-state controller out, every 0.05 s, for 300 s, over the
demo map of the ccw_vortex scenario with its planner margin (``inflation_radius_m`` 30 m), in that
scenario's vortex (7 m/s) and in a uniform 7 m/s wind. Distances are exact: to the obstacle cells
as squares and to the map edge.
"""

import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from drift_forecast.maps import load_workspace
from drift_forecast.scenarios import make_scenario
from hpf_common.grid import GridSpec
from hpf_common.workspace import Workspace
from hpf_controller.control_law import loiter_controls
from hpf_controller.failsafe import (
    BANK_SAFETY_FACTOR,
    TRACKING_ALLOWANCE_M,
    FailsafeLoiter,
    choose_failsafe_orbit,
    loiter_bank_rad,
    loiter_direction,
    loiter_radius_m,
    peak_wind_mps,
)
from hpf_controller.hold import orbit_direction
from hpf_controller.models import STANDARD_GRAVITY_MPS2, FixedWingModel
from hpf_controller.simulation import Simulator, WindModel

DEMO_MAP = Path(__file__).resolve().parents[2] / "drift_forecast" / "config" / "maps" / "demo.yaml"
MARGIN_M = 30.0  # ccw_vortex.yaml: planner_node inflation_radius_m
ALTITUDE_M = 100.0
AIRSPEED_MPS = 15.0
STEP_S = 0.05
WINDS = {"uniform_7": "uniform:u=7,v=0", "ccw_vortex": "vortex:direction=ccw,strength=7"}


@pytest.fixture(scope="module")
def demo():
    return load_workspace(DEMO_MAP)


def _distances(ws, xy):
    """(to the map edge, to the nearest obstacle cell as a square), m, for points (n, 2)."""
    g = ws.grid
    lo, hi = np.asarray(g.origin), np.asarray(g.upper)
    edge = np.min(np.concatenate([xy - lo, hi - xy], axis=1), axis=1)
    occ = ws.occupied
    pad = np.pad(occ, 1)
    rim = occ & ~(pad[:-2, 1:-1] & pad[2:, 1:-1] & pad[1:-1, :-2] & pad[1:-1, 2:])  # the nearest square is a rim cell
    x, y = g.cell_centres()
    cx, cy, half = x[rim], y[rim], 0.5 * ws.resolution_m
    obstacle = np.full(len(xy), np.inf)
    for s in range(0, len(xy), 1024):
        dx = np.maximum(np.abs(xy[s:s + 1024, 0, None] - cx[None]) - half, 0.0)
        dy = np.maximum(np.abs(xy[s:s + 1024, 1, None] - cy[None]) - half, 0.0)
        obstacle[s:s + 1024] = np.sqrt(np.min(dx * dx + dy * dy, axis=1))
    return edge, obstacle


def _on_track(model, wind_xy, heading, airspeed=AIRSPEED_MPS):
    """Level trim lambda whose ground track is ``heading`` in the wind (the vehicle on its plan, crabbing)."""
    d = np.array([np.cos(heading), np.sin(heading)])
    along = float(wind_xy @ d)
    cross = wind_xy - along * d
    air = (along + np.sqrt(airspeed**2 - cross @ cross)) * d - wind_xy
    trim = model.trim(airspeed)
    lam = trim.lam.copy()
    lam[model.heading_index] = np.arctan2(air[1], air[0])
    return lam, trim.u


def _fly(ws, spec, start, heading, duration_s=300.0, loiter=None, forecast=False):
    """Fly the failsafe loiter (chosen at the start unless given) for ``duration_s``: (loiter, sim, t, X, u).

    ``forecast``: the chooser models the way in in the wind field (else in its conservative calm air).
    """
    model = FixedWingModel()
    wind = WindModel([make_scenario(spec, ws.grid)])
    p = np.array([*start, ALTITUDE_M])
    lam, u = _on_track(model, wind.truth(0.0, p)[:2], heading)
    if loiter is None:
        loiter = FailsafeLoiter.choose(model, ws, p, heading, margin_m=MARGIN_M, max_wind_mps=peak_wind_mps(wind),
                                       wind=wind if forecast else None)
    sim = Simulator(model, p, lam, u, wind=wind, workspace=ws)
    t, xs, us = [sim.t], [sim.position.copy()], [sim.u.copy()]
    for _ in range(int(round(duration_s / STEP_S))):
        step = loiter.step(sim.position, sim.lam, sim.u, wind.truth(sim.t, sim.position), STEP_S)
        sim.set_controls(step.u, step.u_dot)
        sim.advance(STEP_S)
        t.append(sim.t)
        xs.append(sim.position.copy())
        us.append(sim.u.copy())
    return loiter, sim, np.asarray(t), np.asarray(xs), np.asarray(us)


CASES = {  # start on a plausible path (>= the 30 m margin from everything), ground-track heading
    "open_ne": ((600.0, 450.0), 0.5),
    "edge_east_40m_north": ((960.0, 500.0), np.pi / 2),
    "obstacle_40m_north": ((560.0, 200.0), np.pi / 2),  # 40 m east of a block, no circle through it fits
}
MORE_CASES = {
    "open_sw": ((600.0, 450.0), -2.8),
    "open_nw": ((600.0, 450.0), 2.5),
    "open_s": ((600.0, 450.0), -1.5),
    "edge_east_40m_south": ((960.0, 500.0), -np.pi / 2),
    "edge_north_40m_west": ((500.0, 960.0), np.pi),
    "between_blocks_east": ((300.0, 450.0), 0.0),
}


def _check_flight(demo, wind_name, case, record_property):
    (start, heading) = {**CASES, **MORE_CASES}[case]
    loiter, sim, t, xs, us = _fly(demo, WINDS[wind_name], start, heading)
    orbit, model = loiter.orbit, sim.model
    edge, obstacle = _distances(demo, xs[:, :2])
    r = np.hypot(xs[:, 0] - orbit.centre[0], xs[:, 1] - orbit.centre[1])
    settled = t >= 120.0  # the farthest start here is 200 m from its circle
    deviation = np.abs(r[settled] - orbit.radius_m)
    bank = np.abs(us[settled, 2])
    for name, value in (("min_edge_m", edge.min()), ("min_obstacle_m", obstacle.min()),
                        ("settled_min_edge_m", edge[settled].min()),
                        ("settled_min_obstacle_m", obstacle[settled].min()),
                        ("max_deviation_m", deviation.max()), ("max_bank_rad", bank.max())):
        record_property(name, round(float(value), 2))
    assert sim.events == [], sim.events  # no obstacle, left_workspace, ground or stall
    # the margin (from obstacles and, as the planner's clearance counts it, from the map edge) at every sample
    assert edge.min() > 0.0 and min(edge.min(), obstacle.min()) >= MARGIN_M, (edge.min(), obstacle.min())
    # on the circle (a few metres) after convergence, round it in its sense, at the altitude it had
    assert deviation.max() < 3.0, deviation.max()
    ang = np.unwrap(np.arctan2(xs[settled, 1] - orbit.centre[1], xs[settled, 0] - orbit.centre[0]))
    assert (-1.0 if orbit.clockwise else 1.0) * (ang[-1] - ang[0]) > 3 * 2 * np.pi  # > 3 laps in 180 s
    assert np.max(np.abs(xs[:, 2] - ALTITUDE_M)) < 2.0
    # commands inside the bounds at every step; the bank on the circle is eq. 1's, under the limit
    assert np.all(us >= model.lower) and np.all(us <= model.upper) and sim.saturated_commands == 0
    assert bank.max() <= orbit.bank_rad + 0.05 and bank.max() < model.upper[2], (bank.max(), orbit.bank_rad)


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("wind_name", sorted(WINDS))
def test_failsafe_loiter_keeps_the_margin_and_its_circle_for_300_s(demo, wind_name, case, record_property):
    _check_flight(demo, wind_name, case, record_property)


@pytest.mark.extended
@pytest.mark.parametrize("case", sorted(MORE_CASES))
@pytest.mark.parametrize("wind_name", sorted(WINDS))
def test_failsafe_loiter_from_more_headings_and_starts(demo, wind_name, case, record_property):
    _check_flight(demo, wind_name, case, record_property)


def test_constant_bank_loiter_drifts_out_where_the_failsafe_loiter_stays(demo, record_property):
    """Baseline: the old failsafe (trim at a constant 0.35 rad bank) circles in the air mass and leaves the map."""
    model = FixedWingModel()
    wind = WindModel([make_scenario(WINDS["uniform_7"], demo.grid)])
    start, heading = np.array([600.0, 450.0, ALTITUDE_M]), 0.5
    lam, _ = _on_track(model, wind.truth(0.0, start)[:2], heading)
    sim = Simulator(model, start, lam, loiter_controls(model, AIRSPEED_MPS, 0.35), wind=wind, workspace=demo)
    t, xs = [0.0], [start.copy()]
    while sim.t < 300.0 and not any(e.kind == "left_workspace" for e in sim.events):
        sim.advance(STEP_S)
        t.append(sim.t)
        xs.append(sim.position.copy())
    t_old, x_old = np.asarray(t), np.asarray(xs)
    assert any(e.kind == "left_workspace" for e in sim.events)
    # its circle (62 m in the air) moves with the wind: the lap-mean position at 7 m/s
    lap = 2 * np.pi * AIRSPEED_MPS / (STANDARD_GRAVITY_MPS2 * np.tan(0.35))
    first, last = t_old <= lap, t_old >= t_old[-1] - lap
    drift = np.hypot(*(x_old[last, :2].mean(axis=0) - x_old[first, :2].mean(axis=0))) / (t_old[-1] - lap)
    assert drift == pytest.approx(7.0, rel=0.1)
    # the failsafe loiter from the same point, in the same wind, for as long: on its circle, fixed on the ground
    loiter, new, t_new, x_new, _ = _fly(demo, WINDS["uniform_7"], start[:2], heading, duration_s=float(t_old[-1]))
    orbit = loiter.orbit
    assert new.events == []
    deviation = np.abs(np.hypot(*(x_new[:, :2] - orbit.centre).T) - orbit.radius_m)
    away_old = np.hypot(*(x_old[:, :2] - start[:2]).T).max()
    away_new = np.hypot(*(x_new[:, :2] - start[:2]).T).max()
    record_property("old_loiter_left_map_after_s", round(float(t_old[-1]), 1))
    record_property("old_loiter_drift_mps", round(float(drift), 2))
    record_property("old_loiter_farthest_from_start_m", round(float(away_old), 1))
    record_property("new_loiter_farthest_from_start_m", round(float(away_new), 1))
    record_property("new_loiter_max_deviation_m", round(float(deviation.max()), 2))
    assert deviation.max() < 3.0 and away_new <= 2 * orbit.radius_m + 3.0 < away_old


@pytest.mark.parametrize("airspeed, bank_limit", [(15.0, 0.7), (25.0, 0.5), (10.0, 0.9)])
@pytest.mark.parametrize("fraction", [0.0, 0.25, 0.5])
def test_radius_is_flyable_in_winds_up_to_half_the_airspeed(airspeed, bank_limit, fraction):
    wind = fraction * airspeed
    radius = loiter_radius_m(airspeed, wind, bank_limit)
    # the downwind point needs atan(Vg^2 / (g R)) at Vg = Va + W: s x the limit, below the limit
    need = loiter_bank_rad(radius, airspeed + wind)
    assert need == pytest.approx(BANK_SAFETY_FACTOR * bank_limit, rel=1e-12) and need < bank_limit
    # elsewhere the ground speed is lower: less bank
    assert loiter_bank_rad(radius, airspeed) <= need
    # and half that radius would not be flyable at half the airspeed of wind
    if fraction == 0.5:
        assert loiter_bank_rad(0.5 * radius, airspeed + wind) > bank_limit


def test_fixed_wing_flies_the_radius_at_half_its_airspeed_of_wind(record_property):
    """W = Va / 2 = 7.5 m/s on an empty map: the commanded bank stays under the limit and near eq. 1's."""
    ws = Workspace.empty(GridSpec.square((0.0, 0.0), 5.0, (240, 240)))
    model = FixedWingModel()
    orbit = choose_failsafe_orbit(ws, (600.0, 600.0), 0.0, margin_m=MARGIN_M, max_wind_mps=7.5,
                                  airspeed_mps=AIRSPEED_MPS, max_bank_rad=0.7)
    assert orbit.radius_m == pytest.approx((15.0 + 7.5) ** 2 / (STANDARD_GRAVITY_MPS2 * np.tan(0.49)))
    loiter = FailsafeLoiter(model, orbit, altitude_m=ALTITUDE_M)
    _, sim, t, xs, us = _fly(ws, "uniform:u=5.3,v=5.3", (600.0, 600.0), 0.0, duration_s=100.0, loiter=loiter)
    settled = t >= 40.0
    deviation = np.abs(np.hypot(*(xs[settled, :2] - orbit.centre).T) - orbit.radius_m)
    bank = np.abs(us[settled, 2])
    record_property("max_deviation_m", round(float(deviation.max()), 2))
    record_property("max_bank_rad", round(float(bank.max()), 3))
    assert sim.events == [] and deviation.max() < 3.0
    assert bank.max() <= orbit.bank_rad + 0.05 < model.upper[2]


def test_circle_through_the_vehicle_is_tangent_to_its_track(demo):
    for heading in (0.5, 2.5, -1.5, -2.8):
        for cw in (False, True):
            orbit = choose_failsafe_orbit(demo, (600.0, 450.0), heading, margin_m=MARGIN_M, max_wind_mps=7.0,
                                          airspeed_mps=AIRSPEED_MPS, max_bank_rad=0.7, clockwise=cw)
            assert orbit.through_position and orbit.approach_clear
            assert abs(np.hypot(*(orbit.centre - (600.0, 450.0))) - orbit.radius_m) < 1e-9
            assert np.allclose(orbit.direction((600.0, 450.0)), [np.cos(heading), np.sin(heading)], atol=1e-9)


def test_without_room_through_the_vehicle_the_nearest_circle_with_a_clear_way_in(demo):
    kw: dict[str, Any] = dict(margin_m=MARGIN_M, max_wind_mps=7.0, airspeed_mps=AIRSPEED_MPS, max_bank_rad=0.7)
    # 40 m east of a block, flying north up a 130 m corridor: no circle through the vehicle fits
    north = choose_failsafe_orbit(demo, (560.0, 200.0), np.pi / 2, **kw)
    assert not north.through_position and north.approach_clear
    assert north.approach_clearance_m >= MARGIN_M and north.clearance_m >= MARGIN_M + TRACKING_ALLOWANCE_M
    assert north.route[0] == pytest.approx([560.0, 200.0]) and north.centre[1] > 200.0  # on north, into the open
    # flying south down it instead: no way back up the corridor keeps the margin, the way in flies on south, east
    # along the south corridor and north up the east side to a circle there (the way the old chooser lacked)
    south = choose_failsafe_orbit(demo, (560.0, 200.0), -np.pi / 2, **kw)
    assert south.approach_clear and south.clearance_m >= MARGIN_M + TRACKING_ALLOWANCE_M
    assert south.centre[0] > 800.0 and np.min(south.route[:, 1]) < 100.0 < south.centre[1]


# The ccw_vortex mission whose planner was killed while the vehicle flew east along the south corridor (80 m
# between the map edge and a block, the vortex's 7 m/s behind it): the old chooser took the nearest circle,
# behind it (282, 142), and the way onto it turned the vehicle north into the block at (495, 80) within 5 s
SOUTH_CORRIDOR = {
    "planner_killed_407_44": ((407.0, 44.0), -0.29),
    "corridor_400_46": ((400.0, 46.4), -0.5),
    "corridor_415_42": ((415.5, 41.7), -0.15),
}


@pytest.mark.parametrize("forecast", [False, True], ids=["calm_model", "forecast_model"])
@pytest.mark.parametrize("case", sorted(SOUTH_CORRIDOR))
def test_failsafe_in_a_corridor_flies_on_to_a_circle_it_can_reach(demo, case, forecast, record_property):
    start, heading = SOUTH_CORRIDOR[case]
    loiter, sim, t, xs, _ = _fly(demo, WINDS["ccw_vortex"], start, heading, duration_s=60.0, forecast=forecast)
    orbit = loiter.orbit
    edge, obstacle = _distances(demo, xs[:, :2])
    for name, value in (("min_edge_m", edge.min()), ("min_obstacle_m", obstacle.min()),
                        ("modelled_approach_m", orbit.approach_clearance_m), ("join_s", orbit.join_s),
                        ("chooser_s", orbit.seconds)):
        record_property(name, round(float(value), 3))
    assert sim.events == []
    assert min(edge.min(), obstacle.min()) >= MARGIN_M, (edge.min(), obstacle.min(), orbit.centre)
    # no turn back inside the corridor: on east to its end (the block's east side, x = 520) first
    assert not orbit.through_position and orbit.route.shape[0] >= 2 and orbit.centre[0] > 400.0
    corridor = xs[:-1, 1] < 80.0
    assert np.all(np.diff(xs[:, 0])[corridor] > 0.0)
    assert orbit.deviation_m(xs[-1]) < 3.0  # and on its circle within the minute


# States on the ccw_vortex mission's planned path (the planner's path from (100, 100) to (900, 900) with its 30 m
# margin, every ~20 m, ground-track heading along it) where the old chooser's loiter crashed or broke the margin
PLANNED_PATH = {
    "south_corridor_345": ((345.0, 62.0), -0.14),
    "south_corridor_383": ((383.0, 49.0), -0.40),
    "south_corridor_462": ((462.0, 41.0), 0.0),
    "past_the_gap_630": ((630.0, 88.0), 0.29),
    "south_east_710": ((710.0, 99.0), 0.05),
    "east_edge_732": ((946.0, 732.0), 1.51),
    "east_edge_832": ((952.0, 832.0), 1.55),
    "east_edge_872": ((950.0, 872.0), 1.75),
}


@pytest.mark.parametrize("case", sorted(PLANNED_PATH))
def test_failsafe_from_the_planned_path_keeps_the_margin(demo, case, record_property):
    start, heading = PLANNED_PATH[case]
    loiter, sim, t, xs, _ = _fly(demo, WINDS["ccw_vortex"], start, heading, duration_s=60.0)
    edge, obstacle = _distances(demo, xs[:, :2])
    record_property("min_clearance_m", round(float(min(edge.min(), obstacle.min())), 2))
    record_property("chooser_s", round(loiter.orbit.seconds, 3))
    assert sim.events == [] and min(edge.min(), obstacle.min()) >= MARGIN_M, (edge.min(), obstacle.min())


def _planned_states(ws, spec, every_m):
    """(start, heading) every ``every_m`` along the planner's path of the scenario's mission, >= the margin."""
    from hpf_planner.cli import plan

    path = np.asarray(plan(ws, make_scenario(spec, ws.grid), (100.0, 100.0), (900.0, 900.0),
                           airspeed_mps=AIRSPEED_MPS, inflation_radius_m=MARGIN_M).path.points)[:, :2]
    seg = np.diff(path, axis=0)
    along = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))])
    picks = np.unique(np.searchsorted(along, np.arange(0.0, along[-1], every_m)))
    picks = picks[picks < len(seg)]
    edge, obstacle = _distances(ws, path[picks])
    keep = picks[np.minimum(edge, obstacle) >= MARGIN_M]
    return [(tuple(path[i]), float(np.arctan2(seg[i, 1], seg[i, 0]))) for i in keep]


@pytest.mark.extended
@pytest.mark.parametrize("forecast", [False, True], ids=["calm_model", "forecast_model"])
@pytest.mark.parametrize("wind_name", sorted(WINDS))
def test_failsafe_from_every_state_of_the_planned_path(demo, wind_name, forecast, record_property):
    """Every ~40 m of the mission's planned path: no crash, never out of the map, never within 10 m of anything."""
    states = _planned_states(demo, WINDS[wind_name], 40.0)
    worst, below_margin = np.inf, 0
    for start, heading in states:
        loiter, sim, t, xs, _ = _fly(demo, WINDS[wind_name], start, heading, duration_s=90.0, forecast=forecast)
        edge, obstacle = _distances(demo, xs[:, :2])
        least = float(min(edge.min(), obstacle.min()))
        worst, below_margin = min(worst, least), below_margin + (least < MARGIN_M)
        assert sim.events == [] and edge.min() > 0.0 and least >= 10.0, (start, heading, least, loiter.orbit.centre)
    record_property("states", len(states))
    record_property("worst_clearance_m", round(worst, 2))
    record_property("below_margin", below_margin)
    assert len(states) >= 30 and below_margin <= len(states) // 10


def test_every_chosen_circle_keeps_the_margin_and_allowance(demo):
    """Random plausible vehicle states over the demo map: the whole circle keeps margin + allowance (exact)."""
    rng = np.random.default_rng(5)
    ang = np.linspace(0.0, 2 * np.pi, 720, endpoint=False)
    through = elsewhere = 0
    while through + elsewhere < 16:
        p = rng.uniform(0.0, 1000.0, 2)
        edge, obstacle = _distances(demo, p[None])
        if min(edge[0], obstacle[0]) < MARGIN_M:
            continue  # the plan keeps 30 m
        orbit = choose_failsafe_orbit(demo, p, rng.uniform(-np.pi, np.pi), margin_m=MARGIN_M, max_wind_mps=7.0,
                                      airspeed_mps=AIRSPEED_MPS, max_bank_rad=0.7, clockwise=bool(rng.random() < 0.5))
        circle = orbit.centre + orbit.radius_m * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        edge, obstacle = _distances(demo, circle)
        assert min(edge.min(), obstacle.min()) >= MARGIN_M + TRACKING_ALLOWANCE_M - 1e-9, (p, orbit)
        assert orbit.clearance_m >= MARGIN_M + TRACKING_ALLOWANCE_M - 1e-9
        assert orbit.clearance_m <= min(edge.min(), obstacle.min()) + 1e-9  # a lower bound
        through += orbit.through_position
        elsewhere += not orbit.through_position
    assert elsewhere >= 8, (through, elsewhere)  # in this map most plausible points have no circle through them


def test_no_room_raises(demo):
    small = Workspace.empty(GridSpec.square((0.0, 0.0), 5.0, (40, 40)))  # 200 m: 100 m at its middle
    with pytest.raises(ValueError, match=r"no room for the failsafe orbit: a 93 m circle .* needs 128 m .* most 90 m"):
        choose_failsafe_orbit(small, (100.0, 100.0), 0.0, margin_m=MARGIN_M, max_wind_mps=7.0,
                              airspeed_mps=AIRSPEED_MPS, max_bank_rad=0.7)
    # calm air on the same map: a 27 m circle fits
    calm = choose_failsafe_orbit(small, (100.0, 100.0), 0.0, margin_m=MARGIN_M, max_wind_mps=0.0,
                                 airspeed_mps=AIRSPEED_MPS, max_bank_rad=0.7)
    assert calm.radius_m < 50.0
    with pytest.raises(ValueError, match="max_wind_mps"):
        loiter_radius_m(15.0, 15.0, 0.7)  # a wind at the airspeed carries any circle away
    with pytest.raises(ValueError, match="max_bank_rad"):
        loiter_radius_m(15.0, 5.0, 0.0)
    with pytest.raises(ValueError, match="2-D"):
        choose_failsafe_orbit(Workspace.empty(GridSpec.square((0.0, 0.0, 0.0), 5.0, (4, 40, 40))), (100.0, 100.0),
                              0.0, margin_m=MARGIN_M, max_wind_mps=0.0, airspeed_mps=AIRSPEED_MPS, max_bank_rad=0.7)
    with pytest.raises(ValueError, match="margin_m"):
        choose_failsafe_orbit(demo, (600.0, 450.0), 0.0, margin_m=-1.0, max_wind_mps=7.0, airspeed_mps=AIRSPEED_MPS,
                              max_bank_rad=0.7)


def test_loiter_direction_joins_the_circle():
    centre, radius = np.array([300.0, 300.0]), 90.0
    rng = np.random.default_rng(3)
    pts = centre + rng.uniform(-500.0, 500.0, (400, 2))
    for cw in (False, True):
        v = loiter_direction(pts, centre, radius, clockwise=cw)
        d = pts - centre
        r = np.hypot(d[:, 0], d[:, 1])
        assert np.allclose(np.hypot(v[:, 0], v[:, 1]), 1.0)
        radial = np.sum(v * d, axis=1) / r
        assert np.all(radial[r > radius] < 0) and np.all(radial[r < radius] > 0)  # r moves monotonically to R
        sense = (-1.0 if cw else 1.0) * (d[:, 0] * v[:, 1] - d[:, 1] * v[:, 0])
        assert np.all(sense > 0)
        inside = r <= radius  # Lawrence et al. there
        lyapunov = np.array([orbit_direction(p, centre, radius, clockwise=cw) for p in pts[inside]])
        assert np.allclose(v[inside], lyapunov, atol=1e-12)
        far = r > 1.5 * radius  # beyond the band: the line along v passes the centre at exactly R (tangent)
        miss = np.abs(d[far, 0] * v[far, 1] - d[far, 1] * v[far, 0])
        assert np.allclose(miss, radius)


def test_wind_peak_and_core_imports_without_ros(demo):
    assert peak_wind_mps(WindModel([make_scenario(WINDS["ccw_vortex"], demo.grid)])) == pytest.approx(7.0, abs=0.05)
    assert peak_wind_mps(WindModel()) == 0.0
    code = ("import sys; sys.modules['rclpy'] = None; sys.modules['nav_msgs'] = None; "
            "import hpf_controller.failsafe; print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr
