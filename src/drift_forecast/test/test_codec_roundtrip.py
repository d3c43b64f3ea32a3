"""Codec round trips: drift templates <-> PointCloud2, OccupancyMap <-> OccupancyGrid, CDR."""

from __future__ import annotations

import numpy as np
import pytest
from drift_forecast.codec import (
    grid_from_cloud,
    grid_to_cloud,
    occupancy_from_msg,
    occupancy_to_msg,
    seconds_to_stamp,
    stamp_to_seconds,
    template_from_cdr,
    template_from_msg,
    template_to_cdr,
    template_to_msg,
)
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate
from hpf_common.workspace import OccupancyMap
from hypothesis import given, settings
from hypothesis import strategies as st

spacing = st.floats(min_value=0.05, max_value=500.0, allow_nan=False)
origin = st.floats(min_value=-1e4, max_value=1e4, allow_nan=False)
speed = st.floats(min_value=-80.0, max_value=80.0, allow_nan=False, width=32)


@st.composite
def templates(draw: st.DrawFn, ndim: int = 2) -> DriftTemplate:
    shape = tuple(draw(st.integers(2, 12)) for _ in range(ndim))
    sp = tuple(draw(spacing) for _ in range(ndim))
    org = tuple(draw(origin) for _ in range(ndim))
    grid = GridSpec(org, sp, shape)
    comps = np.asarray(draw(st.lists(speed, min_size=ndim * int(np.prod(shape)), max_size=ndim * int(np.prod(shape)))))
    t = draw(st.one_of(st.none(), st.floats(min_value=0.0, max_value=1e6, allow_nan=False)))
    return DriftTemplate(grid, comps.reshape(ndim, *shape), valid_from_s=t, name="h")


def _assert_same(a: DriftTemplate, b: DriftTemplate) -> None:
    assert b.grid.shape == a.grid.shape
    # float32 coordinates: origin and spacing come back to float32 precision of the coordinates
    scale = max(max(abs(o) for o in a.grid.origin), max(a.grid.upper, key=abs), 1.0)
    np.testing.assert_allclose(b.grid.spacing_m, a.grid.spacing_m, rtol=1e-4, atol=4e-7 * abs(scale))
    atol = 1e-6 * abs(scale) + 1e-4 * min(a.grid.spacing_m)
    np.testing.assert_allclose(b.grid.origin, a.grid.origin, rtol=0, atol=atol)
    np.testing.assert_array_equal(b.components, a.components.astype(np.float32).astype(np.float64))
    assert b.valid_from_s == pytest.approx(a.valid_from_s or 0.0, abs=1e-9)


@settings(max_examples=60, deadline=None)
@given(templates(2))
def test_template_round_trip_2d(template: DriftTemplate) -> None:
    msg = template_to_msg(template)
    assert (msg.height, msg.width) == template.grid.shape
    assert [f.name for f in msg.fields] == ["x", "y", "u", "v"]
    assert msg.is_dense and not msg.is_bigendian and msg.header.frame_id == "map"
    assert len(msg.data) == msg.row_step * msg.height == 16 * template.grid.shape[0] * template.grid.shape[1]
    _assert_same(template, template_from_msg(msg))


@settings(max_examples=30, deadline=None)
@given(templates(3))
def test_template_round_trip_3d(template: DriftTemplate) -> None:
    msg = template_to_msg(template)
    nz, ny, nx = template.grid.shape
    assert (msg.height, msg.width) == (nz * ny, nx)
    assert [f.name for f in msg.fields] == ["x", "y", "z", "u", "v", "w"]
    _assert_same(template, template_from_msg(msg))


@settings(max_examples=20, deadline=None)
@given(templates(2))
def test_cdr_round_trip(template: DriftTemplate) -> None:
    _assert_same(template, template_from_cdr(template_to_cdr(template)))


def test_row_index_is_y_and_cell_centres() -> None:
    grid = GridSpec((100.0, -20.0), (2.0, 5.0), (3, 4))
    u = np.arange(12.0).reshape(3, 4)
    msg = template_to_msg(DriftTemplate.from_uv(grid, u, -u, valid_from_s=1.5))
    table = np.frombuffer(bytes(msg.data), dtype="<f4").reshape(3, 4, 4)
    # point (row i, col j): x = 100 + (j + .5) * 2, y = -20 + (i + .5) * 5, u = 4 i + j
    np.testing.assert_allclose(table[..., 0], 100 + (np.arange(4) + 0.5)[None, :] * 2 + 0 * u)
    np.testing.assert_allclose(table[..., 1], -20 + (np.arange(3) + 0.5)[:, None] * 5 + 0 * u)
    np.testing.assert_array_equal(table[..., 2], u)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1, 500_000_000)


def test_extra_fields_and_padding_are_ignored() -> None:
    grid = GridSpec.square((0.0, 0.0), 1.0, (3, 5))
    src = DriftTemplate.from_uv(grid, np.ones((3, 5)), 2 * np.ones((3, 5)))
    msg = grid_to_cloud(grid, {"extra": np.full((3, 5), 7.0), "v": src.v, "u": src.u}, stamp_s=0, frame_id="map")
    back = template_from_msg(msg)
    np.testing.assert_array_equal(back.components, src.components)


def test_generic_fields_round_trip() -> None:
    grid = GridSpec((-5.0, 3.0), (0.5, 0.25), (6, 7))
    rng = np.random.default_rng(3)
    fields = {"potential": rng.random((6, 7)), "gx": rng.random((6, 7))}
    g, arrays, stamp = grid_from_cloud(grid_to_cloud(grid, fields, stamp_s=12.25, frame_id="odom"),
                                       ("potential", "gx"), frame_id="odom")
    assert g.shape == grid.shape and stamp == 12.25
    np.testing.assert_allclose(g.origin, grid.origin, atol=1e-5)
    for k, v in fields.items():
        np.testing.assert_array_equal(arrays[k], v.astype(np.float32))


@pytest.mark.parametrize("seconds", [0.0, 1e-9, 0.999999999, 12.5, 1.7e9 + 0.123456789])
def test_stamp_round_trip(seconds: float) -> None:
    stamp = seconds_to_stamp(seconds)
    assert 0 <= stamp.nanosec < 1_000_000_000
    assert stamp_to_seconds(stamp) == pytest.approx(seconds, abs=2e-7 * max(1.0, seconds) * 1e-6 + 1e-9)


@settings(max_examples=40, deadline=None)
@given(
    st.integers(1, 9), st.integers(1, 9), st.floats(0.01, 100.0), origin, origin,
    st.data(),
)
def test_occupancy_round_trip(ny: int, nx: int, res: float, ox: float, oy: float, data: st.DataObject) -> None:
    cells = np.asarray(data.draw(st.lists(st.integers(-1, 100), min_size=nx * ny, max_size=nx * ny)), dtype=np.int8)
    occ = OccupancyMap(GridSpec.square((ox, oy), res, (ny, nx)), cells.reshape(ny, nx))
    msg = occupancy_to_msg(occ, stamp_s=3.0)
    assert (msg.info.width, msg.info.height) == (nx, ny) and msg.header.frame_id == "map"
    assert msg.info.origin.orientation.w == 1.0
    assert list(msg.data[:nx]) == cells[:nx].tolist()  # first row of data = bottom row (row 0)
    back = occupancy_from_msg(msg)
    np.testing.assert_array_equal(back.data, occ.data)
    assert back.grid.shape == occ.grid.shape
    assert back.grid.origin == pytest.approx(occ.grid.origin)
    assert back.resolution_m == pytest.approx(res, rel=1e-6)  # resolution is float32 on the wire


@pytest.mark.parametrize("mode", ["trinary", "raw"])
def test_map_yaml_to_msg_and_back(tmp_path, mode: str) -> None:
    from drift_forecast.codec import map_yaml_to_msg, msg_to_map_yaml

    rng = np.random.default_rng(5)
    values = rng.choice([-1, 0, 100], size=(6, 9)) if mode == "trinary" else rng.integers(-1, 101, size=(6, 9))
    occ = OccupancyMap(GridSpec.square((12.5, -7.0), 0.25, (6, 9)), values.astype(np.int8))
    msg = occupancy_to_msg(occ)
    yaml = msg_to_map_yaml(msg, tmp_path / "m.yaml", mode=mode)
    back = map_yaml_to_msg(yaml)
    assert (back.info.width, back.info.height) == (9, 6)
    assert back.info.origin.position.x == pytest.approx(12.5) and back.info.origin.position.y == pytest.approx(-7.0)
    assert list(back.data) == list(msg.data)
