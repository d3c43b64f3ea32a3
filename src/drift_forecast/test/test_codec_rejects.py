"""Every off-contract message is rejected with a message that says what is wrong."""

from __future__ import annotations

import array
import copy
import math
from collections.abc import Callable

import numpy as np
import pytest
from drift_forecast.codec import (
    CodecError,
    grid_to_cloud,
    occupancy_from_msg,
    occupancy_to_msg,
    seconds_to_stamp,
    template_from_cdr,
    template_from_msg,
    template_to_cdr,
    template_to_msg,
)
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate
from hpf_common.workspace import OccupancyMap
from sensor_msgs.msg import PointCloud2, PointField

GRID = GridSpec((10.0, -4.0), (2.0, 3.0), (4, 5))
GRID3 = GridSpec((0.0, 0.0, 0.0), (1.0, 1.0, 2.0), (3, 4, 5))


def _good(grid: GridSpec = GRID) -> PointCloud2:
    rng = np.random.default_rng(0)
    return template_to_msg(DriftTemplate(grid, rng.normal(size=(grid.ndim, *grid.shape)), valid_from_s=5.0))


def _table(msg: PointCloud2) -> np.ndarray:
    return np.frombuffer(bytes(msg.data), dtype="<f4").reshape(msg.height, msg.width, msg.point_step // 4).copy()


def _set_table(msg: PointCloud2, table: np.ndarray) -> None:
    msg.data = array.array("B", table.astype("<f4").tobytes())


def _edit_table(fn: Callable[[np.ndarray], None]) -> Callable[[PointCloud2], None]:
    def edit(msg: PointCloud2) -> None:
        t = _table(msg)
        fn(t)
        _set_table(msg, t)

    return edit


def _field(name: str, **kw: int) -> Callable[[PointCloud2], None]:
    def edit(msg: PointCloud2) -> None:
        f = next(f for f in msg.fields if f.name == name)
        for k, v in kw.items():
            setattr(f, k, v)

    return edit


def _attr(**kw: object) -> Callable[[PointCloud2], None]:
    def edit(msg: PointCloud2) -> None:
        for k, v in kw.items():
            setattr(msg, k, v)

    return edit


def _frame(msg: PointCloud2) -> None:
    msg.header.frame_id = "odom"


def _drop_v(msg: PointCloud2) -> None:
    msg.fields = [f for f in msg.fields if f.name != "v"]


def _duplicate_u(msg: PointCloud2) -> None:
    msg.fields = [*msg.fields, PointField(name="u", offset=8, datatype=PointField.FLOAT32, count=1)]


def _overlap(msg: PointCloud2) -> None:
    msg.fields[3].offset = msg.fields[2].offset


def _short(msg: PointCloud2) -> None:
    msg.data = msg.data[:-4]


def _irregular_x(t: np.ndarray) -> None:
    t[:, 3, 0] += 0.7


def _decreasing_y(t: np.ndarray) -> None:
    t[:] = t[::-1]


def _transposed(t: np.ndarray) -> None:
    x = t[..., 0].copy()
    t[..., 0] = x[::-1, :]  # rows fine, then x drifts per row: rows are not identical
    t[1, :, 0] += 1.0


def _nan_u(t: np.ndarray) -> None:
    t[2, 2, 2] = np.nan


def _inf_x(t: np.ndarray) -> None:
    t[0, 1, 0] = np.inf


CASES = {
    "wrong frame": (_frame, "frame_id is 'odom'"),
    "big endian": (_attr(is_bigendian=True), "big-endian"),
    "missing v": (_drop_v, "missing fields \\['v'\\]"),
    "u is float64": (_field("u", datatype=PointField.FLOAT64), "'u' must be float32.*float64"),
    "u has count 2": (_field("u", count=2), "'u' must be float32 with count 1.*count 2"),
    "u offset unaligned": (_field("u", offset=9), "offset 9"),
    "duplicate u": (_duplicate_u, "'u' appears twice"),
    "overlapping fields": (_overlap, "fields overlap"),
    "one row": (_attr(height=1), "height=1"),
    "one column": (_attr(width=1), "width=1"),
    "point_step too small": (_attr(point_step=12, row_step=60), "point_step 12"),
    "row_step wrong": (_attr(row_step=81), "row_step 81"),
    "data short": (_short, "data has 316 bytes, expected 320"),
    "NaN u": (_edit_table(_nan_u), "'u' has 1 non-finite"),
    "inf x": (_edit_table(_inf_x), "'x' has 1 non-finite"),
    "irregular x": (_edit_table(_irregular_x), "regular grid.*axis x"),
    "decreasing y": (_edit_table(_decreasing_y), "regular grid.*axis y"),
    "x varies across rows": (_edit_table(_transposed), "not a regular row-major grid"),
}


@pytest.mark.parametrize("case", CASES)
def test_bad_template_cloud_is_rejected(case: str) -> None:
    edit, pattern = CASES[case]
    msg = copy.deepcopy(_good())
    template_from_msg(msg)  # the unedited message is fine
    edit(msg)
    with pytest.raises(CodecError, match=pattern):
        template_from_msg(msg)


def test_frame_check_can_be_disabled_and_changed() -> None:
    msg = _good()
    msg.header.frame_id = "odom"
    assert template_from_msg(msg, frame_id=None).grid.shape == GRID.shape
    assert template_from_msg(msg, frame_id="odom").grid.shape == GRID.shape


def test_3d_with_unequal_levels_is_rejected() -> None:
    msg = _good(GRID3)
    t = _table(msg)
    t[4, :, 2] = t[0, :, 2]  # the first row of level 1 claims level 0's z
    _set_table(msg, t)
    with pytest.raises(CodecError, match="z levels|regular"):
        template_from_msg(msg)


def test_3d_without_w_is_rejected() -> None:
    msg = _good(GRID3)
    msg.fields = [f for f in msg.fields if f.name != "w"]
    with pytest.raises(CodecError, match="missing fields \\['w'\\]"):
        template_from_msg(msg)


def test_truncated_cdr_is_rejected() -> None:
    data = template_to_cdr(DriftTemplate.zeros(GRID))
    with pytest.raises(CodecError, match="not a valid CDR PointCloud2"):
        template_from_cdr(data[: len(data) // 3])


@pytest.mark.parametrize(
    ("make", "pattern"),
    [
        (lambda: grid_to_cloud(GRID, {"u": np.full(GRID.shape, np.nan)}, stamp_s=0, frame_id="map"), "not finite"),
        (lambda: grid_to_cloud(GRID, {"u": np.full(GRID.shape, 1e39)}, stamp_s=0, frame_id="map"), "not finite"),
        (lambda: grid_to_cloud(GRID, {"u": np.zeros((2, 2))}, stamp_s=0, frame_id="map"), "shape"),
        (lambda: grid_to_cloud(GRID, {"x": np.zeros(GRID.shape)}, stamp_s=0, frame_id="map"), "duplicate"),
        (lambda: grid_to_cloud(GRID, {}, stamp_s=0, frame_id=""), "frame_id"),
        (lambda: grid_to_cloud(GridSpec.square((0, 0), 1.0, (1, 5)), {}, stamp_s=0, frame_id="map"), "< 2 cells"),
        (lambda: grid_to_cloud(GridSpec.square((5e6, 0), 1.0, (3, 3)), {}, stamp_s=0, frame_id="map"), "float32"),
        (lambda: seconds_to_stamp(-1.0), "stamp"),
        (lambda: seconds_to_stamp(math.nan), "stamp"),
    ],
    ids=["nan field", "overflow float32", "shape", "duplicate name", "empty frame", "one-cell axis", "far origin",
         "negative stamp", "nan stamp"],
)
def test_encoder_refuses_what_a_decoder_would_reject(make: Callable[[], object], pattern: str) -> None:
    with pytest.raises(CodecError, match=pattern):
        make()


def _good_map() -> object:
    cells = np.zeros((3, 4), dtype=np.int8)
    cells[1, 2] = 100
    cells[0, 0] = -1
    return occupancy_to_msg(OccupancyMap(GridSpec.square((-1.0, 2.0), 0.5, (3, 4)), cells))


def _yaw(msg: object) -> None:
    msg.info.origin.orientation.z = math.sin(0.25)  # type: ignore[attr-defined]
    msg.info.origin.orientation.w = math.cos(0.25)  # type: ignore[attr-defined]


MAP_CASES = {
    "wrong frame": (lambda m: setattr(m.header, "frame_id", "odom"), "frame_id is 'odom'"),
    "zero resolution": (lambda m: setattr(m.info, "resolution", 0.0), "resolution"),
    "nan resolution": (lambda m: setattr(m.info, "resolution", math.nan), "resolution"),
    "empty": (lambda m: (setattr(m.info, "width", 0), setattr(m, "data", array.array("b"))), "empty map"),
    "data length": (lambda m: setattr(m, "data", m.data[:-1]), "11 cells, expected width\\*height = 12"),
    "value 101": (lambda m: m.data.__setitem__(3, 101), "outside"),
    "value -2": (lambda m: m.data.__setitem__(3, -2), "outside"),
    "rotated origin": (_yaw, "rotated"),
    "nan origin": (lambda m: setattr(m.info.origin.position, "x", math.nan), "non-finite"),
}


@pytest.mark.parametrize("case", MAP_CASES)
def test_bad_occupancy_grid_is_rejected(case: str) -> None:
    edit, pattern = MAP_CASES[case]
    msg = _good_map()
    occupancy_from_msg(msg)
    edit(msg)
    with pytest.raises(CodecError, match=pattern):
        occupancy_from_msg(msg)
