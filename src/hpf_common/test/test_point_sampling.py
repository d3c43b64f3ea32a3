"""One-point sampling (the controller's and the simulator's every step) against the vectorised interpolation."""

from __future__ import annotations

import numpy as np
import pytest
from hpf_common.grid import GridSpec
from hpf_common.guidance import GuidanceField
from hpf_common.interpolate import PointSampler, interpolate


def _field(ndim: int, seed: int = 0) -> GuidanceField:
    shape = (7, 9) if ndim == 2 else (4, 7, 9)
    grid = GridSpec(shape=shape, spacing_m=(5.0,) * ndim, origin=(10.0, -20.0, 0.0)[:ndim])
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(ndim, *shape))
    d[:, 3, 4] = 0.0  # a vanishing vector (the target, an obstacle)
    d /= np.maximum(np.linalg.norm(d, axis=0), 1e-12)
    return GuidanceField(grid=grid, potential=rng.random(shape), direction=d)


def _points(grid: GridSpec, n: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(grid.origin), np.asarray(grid.upper)
    pts = rng.uniform(lo - 12.0, hi + 12.0, (n, grid.ndim))  # about a third of them off the map
    centres = [c for c in np.stack(np.meshgrid(*grid.axis_centres(), indexing="ij"), -1).reshape(-1, grid.ndim)]
    return np.vstack([pts, centres[:20], lo, hi])  # cell centres and the exact corners of the extent


@pytest.mark.parametrize("ndim", [2, 3])
def test_point_sampler_equals_the_vectorised_interpolation_inside_and_gives_outside_beyond(ndim: int) -> None:
    field = _field(ndim)
    pts = _points(field.grid, 300)
    sampler = PointSampler(field.grid, field.direction, outside=-7.0)
    got = np.array([sampler(p) for p in pts])
    want = interpolate(field.grid, field.direction, pts, outside=-7.0)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert np.any(got == -7.0) and np.any(got != -7.0)


@pytest.mark.parametrize("ndim", [2, 3])
def test_direction_at_gives_sample_direction_on_and_off_the_map(ndim: int) -> None:
    field = _field(ndim)
    pts = _points(field.grid, 300)
    got = np.array([field.direction_at(p) for p in pts])
    want = field.sample_direction(pts)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    norms = np.linalg.norm(got, axis=1)
    assert np.all((np.abs(norms - 1.0) < 1e-12) | (norms == 0.0))
    off = ~field.grid.contains(pts)
    assert off.sum() > 50 and np.all(np.abs(norms[off] - 1.0) < 1e-12)  # off the map: always a way back
    if ndim == 2:  # the vanishing vector (array cell (3, 4): x index 4, y index 3) stays zero at its centre
        xs, ys = field.grid.axis_centres()
        np.testing.assert_array_equal(field.direction_at(np.array([xs[4], ys[3]])), [0.0, 0.0])


def test_direction_at_refuses_a_non_finite_point() -> None:
    field = _field(2)
    with pytest.raises(ValueError, match="non-finite"):
        field.direction_at(np.array([np.nan, 1.0]))
