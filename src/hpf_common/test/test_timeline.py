"""The Forecast in time: which template holds when, and flight times through it (hpf_common.timeline)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate
from hpf_common.timeline import Forecast, zermelo_ground_speed

GRID = GridSpec.square((0.0, 0.0), 10.0, (20, 40))  # 400 m x 200 m
VA = 15.0


def _uniform(u: float, v: float = 0.0, t: float | None = 0.0, name: str = "") -> DriftTemplate:
    return DriftTemplate.from_uv(GRID, np.full(GRID.shape, u), np.full(GRID.shape, v), valid_from_s=t, name=name)


def test_windows_and_the_rule_before_the_first_stamp() -> None:
    fc = Forecast([_uniform(3.0, t=20.0, name="b"), _uniform(1.0, t=10.0, name="a"), _uniform(5.0, t=30.0, name="c")])
    assert [t.name for t in fc] == ["a", "b", "c"]
    np.testing.assert_array_equal(fc.bounds, [10.0, 20.0, 30.0, math.inf])
    # the FIRST template holds before its stamp (not calm); each stamp opens its window exactly
    times = [-1e9, 0.0, 9.999, 10.0, 15.0, 20.0, 29.9, 30.0, 1e9]
    expected = [0, 0, 0, 0, 0, 1, 1, 2, 2]
    assert [fc.index_at(t) for t in times] == expected
    np.testing.assert_array_equal(fc.indices_at(np.array(times)), expected)
    assert fc.window(1) == (20.0, 30.0) and fc.window(2) == (30.0, math.inf)
    assert fc.next_change_after(10.0) == 20.0 and fc.next_change_after(30.0) == math.inf
    pts = np.array([[50.0, 50.0], [60.0, 70.0]])
    np.testing.assert_allclose(fc.sample(pts, np.array([0.0, 25.0]))[:, 0], [1.0, 3.0])


def test_unstamped_template_holds_from_the_start_and_duplicates_are_errors() -> None:
    fc = Forecast([_uniform(2.0, t=5.0, name="later"), _uniform(1.0, t=None, name="now")])
    assert [t.name for t in fc] == ["now", "later"] and fc.index_at(-100.0) == 0 and fc.index_at(5.0) == 1
    with pytest.raises(ValueError, match="valid from 5.0 s"):
        Forecast([_uniform(1.0, t=5.0), _uniform(2.0, t=5.0)])
    with pytest.raises(ValueError, match="unstamped"):
        Forecast([_uniform(1.0, t=None), _uniform(2.0, t=None)])
    replaced = fc.with_template(_uniform(9.0, t=5.0, name="update"))
    assert [t.name for t in replaced] == ["now", "update"] and [t.name for t in fc] == ["now", "later"]
    assert len(Forecast([_uniform(1.0, t=float(k)) for k in range(5)]).keep_latest(2)) == 2
    with pytest.raises(ValueError, match="no templates"):
        Forecast().index_at(0.0)


def test_on_grid_is_done_once_and_relabels_float32_grids() -> None:
    fc = Forecast([_uniform(1.0, t=0.0), _uniform(2.0, t=10.0)])
    coarse = GridSpec.square((0.0, 0.0), 20.0, (10, 20))
    a = fc.on_grid(coarse)
    assert a is fc.on_grid(coarse) and a.on_grid(coarse) is a and a[0].grid == coarse
    assert a.starts.tolist() == [0.0, 10.0]
    off = GridSpec((1e-7, 0.0), GRID.spacing_m, GRID.shape)  # a wire grid: equal up to float32 rounding
    b = fc.on_grid(off)
    assert b[1].grid == off and b[1].components is fc[1].components  # relabelled, not resampled


def test_flight_times_analytic_one_template_and_a_switch_mid_path() -> None:
    line = np.stack([np.linspace(20.0, 380.0, 37), np.full(37, 100.0)], axis=1)  # 360 m east in 10 m legs
    calm_tail = Forecast([_uniform(5.0, t=0.0)])
    t = calm_tail.flight_times(line, 3.0, VA)
    np.testing.assert_allclose(t, 3.0 + (line[:, 0] - 20.0) / 20.0)
    # headwind 5 m/s until 10 s, tailwind after: 10 m legs take 1 s, then 0.5 s; a leg STARTED before 10 s is
    # flown in the headwind
    fc = Forecast([_uniform(-5.0, t=0.0), _uniform(5.0, t=10.0)])
    t = fc.flight_times(line, 0.0, VA)
    np.testing.assert_allclose(t[:11], np.arange(11.0))
    np.testing.assert_allclose(t[11:], 10.0 + 0.5 * np.arange(1, 27))
    # the same path from t = 9.5: the first leg is started in the headwind (1 s), every later one in the tailwind
    t = fc.flight_times(line, 9.5, VA)
    assert t[1] == pytest.approx(10.5) and t[2] == pytest.approx(11.0)


def test_flight_times_impassable_is_inf_and_ground_speed_rule() -> None:
    gale = Forecast([_uniform(0.0, v=20.0, t=0.0)])  # a 20 m/s crosswind: an eastward track cannot be held
    line = np.array([[20.0, 100.0], [30.0, 100.0], [40.0, 100.0]])
    assert np.all(np.isinf(gale.flight_times(line, 0.0, VA)[1:]))
    e = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
    w = np.array([[3.0, 4.0], [3.0, 4.0], [-20.0, 0.0]])
    gs = zermelo_ground_speed(e, w, VA)
    assert gs[0] == pytest.approx(3.0 + math.sqrt(VA**2 - 16.0))
    assert gs[1] == pytest.approx(4.0 + math.sqrt(VA**2 - 9.0))
    assert gs[2] == pytest.approx(20.0 + VA)
    assert zermelo_ground_speed(np.array([[1.0, 0.0]]), np.array([[-20.0, 0.0]]), VA)[0] == -math.inf


def test_fly_holds_an_impassable_leg_until_its_window_opens() -> None:
    """A 20 m/s headwind until 30 s on the second half: the vehicle holds at the gale's edge, then flies on."""
    u = np.where(GRID.cell_centres()[0] > 200.0, -20.0, 0.0)
    fc = Forecast([DriftTemplate.from_uv(GRID, u, np.zeros(GRID.shape), valid_from_s=0.0), _uniform(0.0, t=30.0)])
    line = np.stack([np.linspace(20.0, 380.0, 37), np.full(37, 100.0)], axis=1)
    assert np.isinf(fc.flight_times(line, 0.0, VA)[-1])
    times, held = fc.fly(line, 0.0, VA)
    edge = int(np.flatnonzero(line[:, 0] >= 200.0)[0])  # the leg from here crosses into the gale
    assert times[edge] == pytest.approx((line[edge, 0] - 20.0) / VA)  # arrival at the edge, before the hold
    assert held == pytest.approx(30.0 - times[edge])
    assert times[-1] == pytest.approx(30.0 + (380.0 - line[edge, 0]) / VA)
    assert np.all(np.diff(times) >= 0)
