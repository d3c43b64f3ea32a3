"""hpf/guidance: GuidanceField <-> PointCloud2 in 2-D and 3-D (x, y, z, potential, gx, gy, gz), any layer thickness."""

from __future__ import annotations

import array

import numpy as np
import pytest
from hpf_common.grid import GridSpec
from hpf_common.guidance import GuidanceField
from hpf_planner.codec import CodecError, guidance_from_msg, guidance_to_msg
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import PointCloud2


def _field(grid: GridSpec, seed: int = 0) -> GuidanceField:
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(grid.ndim, *grid.shape))
    d /= np.linalg.norm(d, axis=0)
    d[:, rng.random(grid.shape) < 0.2] = 0.0  # obstacles and the target: zero vectors
    return GuidanceField(grid, rng.random(grid.shape), d, valid_from_s=7.25)


@pytest.mark.parametrize("grid", [
    GridSpec.square((10.0, -4.0), 2.0, (5, 6)),
    GridSpec((-60.0, 35.0, 100.0), (5.0, 5.0, 10.0), (8, 24, 24)),
    GridSpec((0.0, 0.0, 0.0), (2.5, 2.5, 0.625), (4, 3, 5)),
], ids=["2-D", "3-D dz=2dx", "3-D dz=dx/4"])
def test_guidance_round_trip(grid: GridSpec) -> None:
    field = _field(grid)
    msg = guidance_to_msg(field)
    names = ["x", "y", "z"][: grid.ndim] + ["potential"] + ["gx", "gy", "gz"][: grid.ndim]
    assert [f.name for f in msg.fields] == names
    assert (msg.height, msg.width) == (int(np.prod(grid.shape[:-1])), grid.shape[-1])
    assert msg.header.stamp.sec == 7 and msg.header.stamp.nanosec == 250_000_000
    back = guidance_from_msg(deserialize_message(serialize_message(msg), PointCloud2))
    assert back.grid == grid and back.valid_from_s == 7.25
    np.testing.assert_array_equal(back.direction, field.direction.astype(np.float32).astype(np.float64))
    np.testing.assert_array_equal(back.potential, field.potential.astype(np.float32).astype(np.float64))


def test_a_3d_guidance_without_gz_is_rejected() -> None:
    msg = guidance_to_msg(_field(GridSpec((0.0, 0.0, 0.0), (5.0, 5.0, 10.0), (3, 4, 5))))
    msg.fields = [f for f in msg.fields if f.name != "gz"]
    with pytest.raises(CodecError, match=r"missing fields \['gz'\]"):
        guidance_from_msg(msg)


def test_non_unit_3d_vectors_are_rejected() -> None:
    grid = GridSpec((0.0, 0.0, 0.0), (5.0, 5.0, 10.0), (3, 4, 5))
    msg = guidance_to_msg(_field(grid))
    t = np.frombuffer(bytes(msg.data), dtype="<f4").reshape(msg.height, msg.width, -1).copy()
    t[2, 3, 4:7] = (0.5, 0.5, 0.0)  # gx, gy, gz of one voxel: |g| = 0.71
    msg.data = array.array("B", t.tobytes())
    with pytest.raises(CodecError, match="1 vectors that are neither unit nor zero"):
        guidance_from_msg(msg)
