"""map_3d: VoxelMap <-> organized PointCloud2 (x, y, z, occupancy, ground), exact round trips and every rejection."""

from __future__ import annotations

import array
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from drift_forecast.codec import CodecError, template_to_msg, voxels_from_msg, voxels_to_msg
from drift_forecast.terrain import load_terrain
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate
from hpf_common.workspace import VoxelMap
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import PointCloud2, PointField

TERRAIN = Path(__file__).resolve().parents[1] / "config" / "maps" / "terrain"
#: 24 x 24 columns of 5 m, 8 layers of 10 m (dz != dx), origin off zero
GRID = GridSpec((-60.0, 35.0, 100.0), (5.0, 5.0, 10.0), (8, 24, 24))


def _ridge(grid: GridSpec = GRID) -> VoxelMap:
    """Ground at the bottom layer, a ridge of 5 layers across the map at x = 10..13 cells, a 37.3 m ground there."""
    occ = np.zeros(grid.shape, dtype=bool)
    occ[0] = True
    occ[:5, :, 10:14] = True
    ground = np.full(grid.shape[1:], grid.origin[2] + 4.7)
    ground[:, 10:14] = grid.origin[2] + 37.3
    return VoxelMap(grid, occ, ground)


def _table(msg: PointCloud2) -> np.ndarray:
    return np.frombuffer(bytes(msg.data), dtype="<f4").reshape(msg.height, msg.width, msg.point_step // 4).copy()


def _set_table(msg: PointCloud2, table: np.ndarray) -> None:
    msg.data = array.array("B", table.astype("<f4").tobytes())


def _column(msg: PointCloud2, name: str) -> int:
    return next(f.offset for f in msg.fields if f.name == name) // 4


@pytest.mark.parametrize("grid", [
    GRID,
    GridSpec((0.0, 0.0, 0.0), (20.0, 20.0, 20.0), (12, 6, 9)),  # cubic
    GridSpec((512.0, -256.0, -30.0), (2.5, 2.5, 0.625), (4, 3, 5)),  # layers thinner than the columns
], ids=["dz=2dx", "cubic", "dz=dx/4"])
def test_round_trip_is_exact(grid: GridSpec) -> None:
    vm = _ridge(grid) if grid.shape[2] > 14 else VoxelMap.from_occupied(
        grid, np.random.default_rng(3).random(grid.shape) < 0.3)
    msg = voxels_to_msg(vm, stamp_s=12.5)
    nz, ny, nx = grid.shape
    assert (msg.height, msg.width) == (nz * ny, nx), "layers stacked bottom-up, one row per y"
    assert [f.name for f in msg.fields] == ["x", "y", "z", "occupancy", "ground"]
    assert all(f.datatype == PointField.FLOAT32 for f in msg.fields) and msg.point_step == 20
    assert msg.is_dense and not msg.is_bigendian and msg.header.frame_id == "map"
    back = voxels_from_msg(msg)
    assert back.grid == grid, "origin and spacing come back exactly (values exact in float32)"
    np.testing.assert_array_equal(back.occupied, vm.occupied)
    np.testing.assert_array_equal(back.ground_m, vm.ground_m.astype(np.float32).astype(np.float64))
    # through CDR, as a bag or the wire carries it
    again = voxels_from_msg(deserialize_message(serialize_message(msg), PointCloud2))
    assert again.grid == grid and np.array_equal(again.occupied, vm.occupied)


def test_the_layout_is_z_blocks_of_y_rows() -> None:
    msg = voxels_to_msg(_ridge())
    t = _table(msg)
    nz, ny, _ = GRID.shape
    z = t[:, 0, _column(msg, "z")].reshape(nz, ny)
    assert np.all(z == GRID.axis_centres()[2][:, None]), "rows k*ny .. (k+1)*ny - 1 are layer k"
    y = t[:, 0, _column(msg, "y")].reshape(nz, ny)
    assert np.all(y == GRID.axis_centres()[1][None, :])
    occ = t[..., _column(msg, "occupancy")]
    assert set(np.unique(occ)) == {0.0, 100.0}
    assert np.all(occ[:ny] == 100.0), "the bottom layer is ground"


def test_shipped_terrain_round_trips() -> None:
    vm = load_terrain(TERRAIN / "ridge.yaml")
    back = voxels_from_msg(voxels_to_msg(vm))
    assert back.grid == vm.grid
    np.testing.assert_array_equal(back.occupied, vm.occupied)
    np.testing.assert_array_equal(back.ground_m, vm.ground_m.astype(np.float32))


spacing = st.floats(min_value=0.05, max_value=500.0, allow_nan=False)
origin = st.floats(min_value=-1e4, max_value=1e4, allow_nan=False)


@settings(max_examples=40, deadline=None)
@given(st.tuples(st.integers(2, 6), st.integers(2, 7), st.integers(2, 7)), spacing, spacing,
       st.tuples(origin, origin, origin), st.integers(0, 2**32 - 1))
def test_any_grid_round_trips_to_float32(shape: tuple[int, int, int], dx: float, dz: float,
                                         org: tuple[float, float, float], seed: int) -> None:
    grid = GridSpec(org, (dx, dx, dz), shape)
    vm = VoxelMap.from_occupied(grid, np.random.default_rng(seed).random(shape) < 0.4)
    back = voxels_from_msg(voxels_to_msg(vm))
    np.testing.assert_array_equal(back.occupied, vm.occupied)
    scale = max(max(abs(o) for o in grid.origin), max(grid.upper, key=abs), 1.0)
    np.testing.assert_allclose(back.grid.spacing_m, grid.spacing_m, rtol=1e-4, atol=4e-7 * abs(scale))
    np.testing.assert_allclose(back.grid.origin, grid.origin, rtol=0,
                               atol=1e-6 * abs(scale) + 1e-4 * min(grid.spacing_m))


def test_occupancy_values_follow_the_occupancy_grid() -> None:
    """-1 unknown (an obstacle unless told otherwise), 0..100 with nav2's 0.65 threshold."""
    msg = voxels_to_msg(VoxelMap.from_occupied(GRID, np.zeros(GRID.shape, dtype=bool)))
    t = _table(msg)
    k = _column(msg, "occupancy")
    t[0, 0, k], t[0, 1, k], t[0, 2, k], t[0, 3, k] = -1.0, 64.0, 65.0, 100.0
    _set_table(msg, t)
    assert voxels_from_msg(msg).occupied[0, 0, :4].tolist() == [True, False, True, True]
    assert voxels_from_msg(msg, unknown_is_obstacle=False).occupied[0, 0, :4].tolist() == [False, False, True, True]


def test_ground_is_optional() -> None:
    msg = voxels_to_msg(_ridge())
    t = _table(msg)
    keep = [_column(msg, n) for n in ("x", "y", "z", "occupancy")]
    msg.fields = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1)
                  for i, n in enumerate(("x", "y", "z", "occupancy"))]
    msg.point_step, msg.row_step = 16, 16 * msg.width
    _set_table(msg, t[..., keep])
    back = voxels_from_msg(msg)
    np.testing.assert_array_equal(back.ground_m, VoxelMap.from_occupied(GRID, _ridge().occupied).ground_m)


def _edit(fn: Callable[[np.ndarray, PointCloud2], None]) -> Callable[[PointCloud2], None]:
    def edit(msg: PointCloud2) -> None:
        t = _table(msg)
        fn(t, msg)
        _set_table(msg, t)

    return edit


def _set(name: str, row: int, col: int, value: float) -> Callable[[PointCloud2], None]:
    def fn(t: np.ndarray, msg: PointCloud2) -> None:
        t[row, col, _column(msg, name)] = value

    return _edit(fn)


def _retype(name: str, datatype: int) -> Callable[[PointCloud2], None]:
    def edit(msg: PointCloud2) -> None:
        next(f for f in msg.fields if f.name == name).datatype = datatype

    return edit


def _drop(name: str) -> Callable[[PointCloud2], None]:
    def edit(msg: PointCloud2) -> None:
        msg.fields = [f for f in msg.fields if f.name != name]

    return edit


def _frame(msg: PointCloud2) -> None:
    msg.header.frame_id = "odom"


def _ground_varies(t: np.ndarray, msg: PointCloud2) -> None:
    t[GRID.shape[1] * 3 + 2, 5, _column(msg, "ground")] += 10.0  # layer 3 of one column


BAD = {
    "occupancy missing": (_drop("occupancy"), r"missing fields \['occupancy'\]"),
    "no z": (_drop("z"), "3-D voxel grid"),
    "occupancy as uint8": (_retype("occupancy", PointField.UINT8), "'occupancy' must be float32.*uint8"),
    "occupancy NaN": (_set("occupancy", 3, 4, float("nan")), "'occupancy' has 1 non-finite"),
    "x inf": (_set("x", 0, 0, float("inf")), "'x' has 1 non-finite"),
    "occupancy 50.5": (_set("occupancy", 3, 4, 50.5), "occupancy must be -1.*50.5"),
    "occupancy 101": (_set("occupancy", 3, 4, 101.0), "occupancy must be -1.*101"),
    "occupancy -2": (_set("occupancy", 3, 4, -2.0), "occupancy must be -1.*-2"),
    "a point off the grid": (_set("x", 30, 7, -20.0), "not a regular row-major grid"),
    "a layer with its own z": (_set("z", GRID.shape[1], 0, 900.0), "z levels|regular"),
    "ground varies along a column": (_edit(_ground_varies), "'ground' must be the same on every layer"),
    "another frame": (_frame, "frame_id is 'odom'"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_voxel_cloud_is_rejected(case: str) -> None:
    edit, pattern = BAD[case]
    msg = voxels_to_msg(_ridge())
    edit(msg)
    with pytest.raises(CodecError, match=pattern):
        voxels_from_msg(msg)


def test_a_drift_template_is_not_a_voxel_map() -> None:
    msg = template_to_msg(DriftTemplate.zeros(GRID))
    with pytest.raises(CodecError, match=r"missing fields \['occupancy'\]"):
        voxels_from_msg(msg)
    with pytest.raises(CodecError, match="needs a VoxelMap"):
        voxels_to_msg(GRID)  # type: ignore[arg-type]


def test_map_3d_is_latched() -> None:
    from hpf_common.ros.qos import qos
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    q = qos("map_3d")
    assert (q.depth, q.reliability, q.durability) == (1, ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL)
