"""GuidanceField sampling: unit vectors inside, zero at sinks, back into the map outside."""

from __future__ import annotations

import numpy as np
import pytest
from hpf_common.grid import GridSpec
from hpf_common.guidance import GuidanceField


def _east_field() -> GuidanceField:
    g = GridSpec.square((0.0, 0.0), 5.0, (10, 10))
    d = np.zeros((2, 10, 10))
    d[0] = 1.0
    d[:, 5, 5] = 0.0  # a sink cell (the target)
    return GuidanceField(g, np.zeros((10, 10)), d)


def test_inside_is_unit_and_sink_is_zero() -> None:
    f = _east_field()
    v = f.sample_direction(np.array([[12.0, 33.0], [27.5, 27.5]]))
    np.testing.assert_allclose(v[0], [1.0, 0.0])
    np.testing.assert_allclose(v[1], [0.0, 0.0], atol=1e-12)


@pytest.mark.parametrize(
    ("point", "expected"),
    [((25.0, -30.0), (0.0, 1.0)), ((80.0, 25.0), (-1.0, 0.0)), ((-10.0, -10.0), (2**-0.5, 2**-0.5))],
)
def test_outside_points_back_into_the_map(point: tuple[float, float], expected: tuple[float, float]) -> None:
    v = _east_field().sample_direction(np.array([point]))[0]
    np.testing.assert_allclose(v, expected, atol=1e-12)


def test_shape_checks() -> None:
    g = GridSpec.square((0.0, 0.0), 5.0, (4, 4))
    with pytest.raises(ValueError, match="direction shape"):
        GuidanceField(g, np.zeros((4, 4)), np.zeros((2, 3, 4)))
    with pytest.raises(ValueError, match="non-finite"):
        GuidanceField(g, np.full((4, 4), np.nan), np.zeros((2, 4, 4)))
