"""load_drift front door and the .npz drift format (DESIGN.md section 6)."""

import logging

import numpy as np
import pytest
from drift_forecast.scenarios import make_scenario
from drift_forecast.sources import is_file_spec, load_drift, load_npz, save_npz
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

GRID = GridSpec.square((0.0, 0.0), 10.0, (30, 40))


def test_is_file_spec():
    assert is_file_spec("a/b/wind.npz") and is_file_spec("ERA5.NC ") and is_file_spec("x.nc4")
    assert not is_file_spec("vortex:direction=cw") and not is_file_spec("none")


def test_scenario_through_load_drift():
    (t,) = load_drift("vortex:direction=cw", GRID, valid_from_s=5.0)
    ref = make_scenario("vortex:direction=cw", GRID)
    np.testing.assert_array_equal(t.components, ref.components)
    assert t.valid_from_s == 5.0


def test_scenario_needs_grid_and_takes_no_file_options():
    with pytest.raises(ValueError, match="needs a planning grid"):
        load_drift("vortex")
    with pytest.raises(ValueError, match="NetCDF files only"):
        load_drift("vortex", GRID, level=850)


def test_single_round_trip(tmp_path):
    t = make_scenario("random:seed=3,scale=50", GRID)
    p = save_npz(tmp_path / "one.npz", t)
    (back,) = load_npz(p)
    assert back.grid == GRID and back.valid_from_s is None and back.name == t.name
    np.testing.assert_array_equal(back.components, t.components)
    with np.load(p) as z:
        assert "t" not in z.files and z["u"].shape == (30, 40)


def test_sequence_round_trip_and_time_shift(tmp_path):
    seq = [make_scenario(f"double-gyre:t={k}", GRID, valid_from_s=60.0 * k) for k in range(3)]
    p = save_npz(tmp_path / "seq", seq)
    assert p.name == "seq.npz"
    back = load_drift(p)
    assert [b.valid_from_s for b in back] == [0.0, 60.0, 120.0]
    for a, b in zip(seq, back):
        np.testing.assert_array_equal(a.components, b.components)
    shifted = load_drift(str(p), valid_from_s=1000.0)
    assert [b.valid_from_s for b in shifted] == [1000.0, 1060.0, 1120.0]


def test_3d_round_trip(tmp_path):
    g3 = GridSpec((0.0, 0.0, 100.0), (10.0, 10.0, 50.0), (3, 8, 9))
    t = make_scenario("uniform:u=1,v=2,w=-0.5", g3)
    (back,) = load_npz(save_npz(tmp_path / "three.npz", t))
    assert back.grid == g3
    np.testing.assert_array_equal(back.components, t.components)


def test_hand_written_file_descending_y(tmp_path):
    x = np.arange(5) * 20.0 + 10.0
    y = (np.arange(4) * 20.0 + 10.0)[::-1]  # north first, as many gridded products do
    X, Y = np.meshgrid(x, y)
    np.savez(tmp_path / "d.npz", x=x, y=y, u=X / 100.0, v=Y / 100.0)
    (t,) = load_npz(tmp_path / "d.npz")
    assert t.grid.origin == pytest.approx((0.0, 0.0)) and t.grid.shape == (4, 5)
    Xc, Yc = t.grid.cell_centres()
    np.testing.assert_allclose(t.u, Xc / 100.0)
    np.testing.assert_allclose(t.v, Yc / 100.0)


def test_resampled_onto_grid_with_warning(tmp_path, caplog):
    small = GridSpec.square((0.0, 0.0), 10.0, (10, 10))  # covers 100 m x 100 m
    x, y = small.cell_centres()
    lin = DriftTemplate.from_uv(small, 0.01 * x + 1.0, 0.02 * y)
    p = save_npz(tmp_path / "lin.npz", lin)
    planning = GridSpec.square((0.0, 0.0), 5.0, (40, 40))  # 200 m x 200 m
    with caplog.at_level(logging.WARNING):
        (t,) = load_drift(p, planning)
    assert "cells outside get zero drift" in caplog.text
    assert t.grid == planning
    px, py = planning.cell_centres()
    inside = (px >= 5) & (px <= 95) & (py >= 5) & (py <= 95)
    np.testing.assert_allclose(t.u[inside], 0.01 * px[inside] + 1.0, rtol=1e-12)  # bilinear is exact on linear
    np.testing.assert_allclose(t.v[inside], 0.02 * py[inside], rtol=1e-12)
    assert np.all(t.u[(px > 100) | (py > 100)] == 0.0)


def test_2d_file_on_3d_grid(tmp_path):
    p = save_npz(tmp_path / "u.npz", make_scenario("uniform:u=2", GRID))
    g3 = GridSpec((0.0, 0.0, 0.0), (10.0, 10.0, 20.0), (2, 30, 40))
    (t,) = load_drift(p, g3)
    assert np.all(t.u == 2.0) and np.all(t.w == 0.0)


def _write(path, **arrays):
    np.savez(path, **arrays)
    return path


@pytest.mark.parametrize(
    ("arrays", "needle"),
    [
        ({"x": np.arange(3.0), "y": np.arange(2.0), "u": np.zeros((2, 3))}, r"missing arrays \['v'\]"),
        ({"x": np.arange(3.0), "y": np.arange(2.0), "u": np.zeros((3, 2)), "v": np.zeros((3, 2))}, "expected"),
        ({"x": np.array([0.0, 1.0, 3.0]), "y": np.arange(2.0), "u": np.zeros((2, 3)), "v": np.zeros((2, 3))},
         "not a regular grid"),
        ({"x": np.array([0.0, 2.0, 1.0]), "y": np.arange(2.0), "u": np.zeros((2, 3)), "v": np.zeros((2, 3))},
         "not strictly monotonic"),
        ({"x": np.arange(3.0), "y": np.arange(2.0), "u": np.full((2, 3), np.nan), "v": np.zeros((2, 3))}, "NaN"),
        ({"x": np.arange(3.0), "y": np.arange(2.0), "t": np.array([0.0, 0.0]), "u": np.zeros((2, 2, 3)),
          "v": np.zeros((2, 2, 3))}, "strictly increasing"),
        ({"x": np.arange(3.0), "y": np.arange(2.0), "t": np.array([0.0, 1.0]), "u": np.zeros((2, 3)),
          "v": np.zeros((2, 3))}, "expected"),
        ({"x": np.arange(1.0), "y": np.arange(2.0), "u": np.zeros((2, 1)), "v": np.zeros((2, 1))}, "at least 2"),
        ({"x": np.arange(3.0), "y": np.arange(2.0), "z": np.arange(2.0), "u": np.zeros((2, 2, 3)),
          "v": np.zeros((2, 2, 3))}, r"missing arrays \['w'\]"),
    ],
)
def test_bad_files_named_in_error(tmp_path, arrays, needle):
    p = _write(tmp_path / "bad.npz", **arrays)
    with pytest.raises(ValueError, match=needle) as info:
        load_drift(p)
    assert "bad.npz" in str(info.value)


def test_unreadable_files(rejects_missing_and_junk):
    junk = rejects_missing_and_junk(load_drift, ".npz", b"this is not a zip archive", "junk.npz", load_junk=load_npz)
    with pytest.raises(ValueError, match="NetCDF files only"):
        load_drift(junk, level=850)


def test_save_rejects_inconsistent_sequences(tmp_path):
    a = make_scenario("none", GRID, valid_from_s=0.0)
    with pytest.raises(ValueError, match="at least one"):
        save_npz(tmp_path / "e.npz", [])
    with pytest.raises(ValueError, match="valid_from_s"):
        save_npz(tmp_path / "e.npz", [a, make_scenario("none", GRID)])
    with pytest.raises(ValueError, match="strictly increasing"):
        save_npz(tmp_path / "e.npz", [a, a])
    with pytest.raises(ValueError, match="one grid"):
        save_npz(tmp_path / "e.npz", [a, make_scenario("none", GridSpec.square((0, 0), 5, (3, 3)), valid_from_s=1)])
    assert not list(tmp_path.iterdir())  # nothing half-written


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    nx=st.integers(2, 9),
    ny=st.integers(2, 9),
    nt=st.integers(0, 3),
    dx=st.floats(0.01, 500.0),
    dy=st.floats(0.01, 500.0),
    ox=st.floats(-1e5, 1e5),
    oy=st.floats(-1e5, 1e5),
    seed=st.integers(0, 2**31),
)
def test_npz_round_trip_property(tmp_path, nx, ny, nt, dx, dy, ox, oy, seed):
    grid = GridSpec((ox, oy), (dx, dy), (ny, nx))
    rng = np.random.default_rng(seed)
    if nt == 0:
        items = [DriftTemplate(grid, rng.normal(0, 5, (2, ny, nx)))]
    else:
        times = np.cumsum(rng.uniform(0.5, 100.0, nt))
        items = [DriftTemplate(grid, rng.normal(0, 5, (2, ny, nx)), float(t)) for t in times]
    back = load_npz(save_npz(tmp_path / f"p{seed}.npz", items))
    assert len(back) == len(items)
    for a, b in zip(items, back):
        assert b.valid_from_s == a.valid_from_s
        np.testing.assert_array_equal(b.components, a.components)
        np.testing.assert_allclose(b.grid.origin, grid.origin, rtol=1e-9, atol=1e-9 * max(dx, dy))
        np.testing.assert_allclose(b.grid.spacing_m, grid.spacing_m, rtol=1e-9)
        assert b.grid.shape == grid.shape
