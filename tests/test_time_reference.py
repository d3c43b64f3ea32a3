"""The time-dependent reference and the flight evaluator of benchmarks/time_varying.py against hand-solved cases."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import time_varying as tv  # noqa: E402
from hpf_common.grid import GridSpec  # noqa: E402
from hpf_common.template import DriftTemplate  # noqa: E402
from hpf_common.timeline import Forecast  # noqa: E402
from hpf_common.workspace import Workspace  # noqa: E402

VA = 15.0
H = 10.0  # 10 m cells, centres at 5 + 10 i


def _grid(nx: int = 60, ny: int = 9) -> GridSpec:
    return GridSpec((0.0, 0.0), (H, H), (ny, nx))


def _uniform(grid: GridSpec, u: float, v: float = 0.0, t: float | None = 0.0) -> DriftTemplate:
    return DriftTemplate.from_uv(grid, np.full(grid.shape, u), np.full(grid.shape, v), valid_from_s=t)


START, GOAL = (55.0, 45.0), (555.0, 45.0)  # on the grid line y = 45 m, 50 cells apart: L = 500 m
L = 500.0


@pytest.mark.parametrize("u", [0.0, 5.0, -6.0, 8.0])
def test_uniform_wind_along_the_line(u: float) -> None:
    grid = _grid()
    ref = tv.time_dependent_reference(Workspace.empty(grid), [_uniform(grid, u)], START, GOAL, airspeed_mps=VA)
    assert ref.arrival_s == pytest.approx(L / (VA + u), rel=1e-12)
    assert ref.wait_s == 0.0 and ref.switches == 0
    assert np.allclose(ref.points[:, 1], 45.0)  # straight along the grid line
    assert ref.points[0].tolist() == list(START) and ref.points[-1].tolist() == list(GOAL)


def test_crosswind_exact_zermelo_speed() -> None:
    grid = _grid()
    ref = tv.time_dependent_reference(Workspace.empty(grid), [_uniform(grid, 3.0, 9.0)], START, GOAL,
                                      airspeed_mps=VA)
    assert ref.arrival_s == pytest.approx(L / (3.0 + math.sqrt(VA**2 - 81.0)), rel=1e-12)


def test_headwind_then_tailwind_flying_on_wins() -> None:
    """Headwind 5 until T1 = 20 s, tailwind 5 after. Fly on: 20 s at 10 m/s (200 m, 20 whole edges), then 300 m at
    20 m/s: 35 s. Wait at the start until T1: 20 + 500 / 20 = 45 s. The reference takes the minimum, 35 s."""
    grid = _grid()
    fly_on = 20.0 + (L - 10.0 * 20.0) / 20.0
    wait = 20.0 + L / 20.0
    assert (fly_on, wait) == (35.0, 45.0)
    ref = tv.time_dependent_reference(Workspace.empty(grid), [_uniform(grid, -5.0, 0.0, 0.0),
                                                              _uniform(grid, 5.0, 0.0, 20.0)], START, GOAL,
                                      airspeed_mps=VA)
    assert ref.arrival_s == pytest.approx(min(fly_on, wait), abs=1e-9)
    assert ref.wait_s == pytest.approx(0.0, abs=1e-9)
    assert ref.switches == 1


def test_headwind_then_tailwind_split_edge() -> None:
    """T1 = 20.5 s falls inside an edge (1 s per edge in the headwind): fly 20 edges (20 s), then either start
    edge 21 in the headwind (ends at 21 s, 29 edges left at 0.5 s: 35.5 s) or wait 0.5 s for the tailwind
    (20.5 + 30 * 0.5 = 35.5 s): a tie, both beat waiting at the start (20.5 + 25 = 45.5 s)."""
    grid = _grid()
    ref = tv.time_dependent_reference(Workspace.empty(grid), [_uniform(grid, -5.0, 0.0, 0.0),
                                                              _uniform(grid, 5.0, 0.0, 20.5)], START, GOAL,
                                      airspeed_mps=VA)
    assert ref.arrival_s == pytest.approx(35.5, abs=1e-9)


@pytest.mark.parametrize("head", [15.0, 20.0])
def test_headwind_at_or_above_airspeed_waiting_wins(head: float) -> None:
    """A headwind of at least the airspeed cannot be flown into (gs <= 0: no edge east); so the only way is to wait
    until T1 = 12 s, then 500 m at va + 5: 12 + 25 = 37 s. Flying on would never arrive (inf)."""
    grid = _grid()
    wait = 12.0 + L / (VA + 5.0)
    ref = tv.time_dependent_reference(Workspace.empty(grid), [_uniform(grid, -head, 0.0, 0.0),
                                                              _uniform(grid, 5.0, 0.0, 12.0)], START, GOAL,
                                      airspeed_mps=VA)
    assert ref.arrival_s == pytest.approx(wait, abs=1e-9)
    assert ref.wait_s == pytest.approx(12.0, abs=1e-9)
    assert len(ref.waits) == 1 and ref.waits[0][0] == 0  # at the start


def test_wait_at_a_closed_stretch_not_before() -> None:
    """Calm, but the east half (x >= 305 m) has a 20 m/s headwind until 30 s, calm after: fly to the last cell
    before it (x = 295 m, 24 edges of 10 m at 15 m/s: 16 s), wait there until 30 s, then 260 m at 15 m/s."""
    grid = _grid()
    x, _ = grid.cell_centres()
    closed = DriftTemplate.from_uv(grid, np.where(x >= 300.0, -20.0, 0.0), np.zeros(grid.shape), valid_from_s=0.0)
    ref = tv.time_dependent_reference(Workspace.empty(grid), [closed, _uniform(grid, 0.0, 0.0, 30.0)], START, GOAL,
                                      airspeed_mps=VA)
    assert ref.arrival_s == pytest.approx(30.0 + 260.0 / VA, abs=1e-9)
    assert ref.wait_s == pytest.approx(30.0 - 240.0 / VA, abs=1e-9)
    assert ref.waits[0][1] == pytest.approx(295.0)


def test_obstacle_detour_and_label_field() -> None:
    """A wall across the line with a gap: the path goes through the gap, never through an obstacle cell, and the
    full label map is the arrival of every free cell (the goal's equals the answer)."""
    grid = _grid(60, 21)
    occ = np.zeros(grid.shape, bool)
    occ[:, 30] = True
    occ[18, 30] = False  # gap at y = 185 m
    ws = Workspace(grid, occ)
    start, goal = (55.0, 105.0), (555.0, 105.0)
    ref = tv.time_dependent_reference(ws, [_uniform(grid, 0.0)], start, goal, airspeed_mps=VA, full=True)
    assert not np.any(occ[ref.cells[:, 0], ref.cells[:, 1]])
    assert (18, 30) in {tuple(c) for c in ref.cells}
    assert ref.label_s[10, 55] == pytest.approx(ref.arrival_s)
    assert np.all(np.isinf(ref.label_s[occ]))
    # through the gap: at least the two straight legs to and from the gap's cell
    assert ref.arrival_s >= (math.hypot(250.0, 80.0) + math.hypot(250.0, 80.0)) / VA - 1e-9
    assert ref.arrival_s <= 1.03 * (math.hypot(250.0, 80.0) * 2) / VA


def test_evaluator_straight_line_uniform_wind() -> None:
    grid = _grid()
    fc = Forecast([_uniform(grid, 5.0)])
    flight = tv.fly_legs(Workspace.empty(grid), fc, [tv.Leg(tv.straight_field(grid, GOAL))], START, GOAL,
                         airspeed_mps=VA, dt_s=0.5)
    assert flight.reached and flight.switches == 0 and flight.wait_s == 0.0
    assert flight.arrival_s == pytest.approx(L / (VA + 5.0), rel=1e-6)


def test_evaluator_crosswind_and_hold() -> None:
    """A hold until 10 s at the start, then the line in a crosswind (3, 9): 10 + L / (3 + 12)."""
    grid = _grid()
    fc = Forecast([_uniform(grid, 3.0, 9.0)])
    leg = tv.Leg(tv.uniform_field(grid, (1.0, 0.0)), None, hold_until_s=10.0)
    flight = tv.fly_legs(Workspace.empty(grid), fc, [leg], START, GOAL, airspeed_mps=VA, dt_s=0.5)
    assert flight.reached and flight.wait_s == pytest.approx(10.0)
    assert flight.arrival_s == pytest.approx(10.0 + L / 15.0, rel=1e-6)


def test_evaluator_switches_wind_in_time_and_legs_at_the_breakaway() -> None:
    """Headwind 5 until 20 s, tailwind after (the true wind changes mid-flight): 35 s, as the reference. Two legs
    (east to a point at x = 305 m, then toward the goal) give one switch and the same time."""
    grid = _grid()
    fc = Forecast([_uniform(grid, -5.0, 0.0, 0.0), _uniform(grid, 5.0, 0.0, 20.0)])
    legs = [tv.Leg(tv.uniform_field(grid, (1.0, 0.0)), np.array([305.0, 45.0])), tv.Leg(tv.straight_field(grid, GOAL))]
    flight = tv.fly_legs(Workspace.empty(grid), fc, legs, START, GOAL, airspeed_mps=VA, dt_s=0.5)
    assert flight.reached and flight.switches == 1
    assert flight.arrival_s == pytest.approx(35.0, abs=1e-6)
