"""A large map's figure is drawn from a decimated field: the full field sampled at those points, walls kept."""

from __future__ import annotations

import numpy as np
import pytest
from hpf_planner.plotting import FIGURE_MAX_CELLS, figure_fields


def _fields(nx: int, ny: int, h: float = 2.0):
    x = (np.arange(nx) + 0.5) * h + 100.0
    y = (np.arange(ny) + 0.5) * h - 50.0
    rng = np.random.default_rng(7)
    v = rng.random((ny, nx))
    occ = np.zeros((ny, nx), dtype=bool)
    occ[:, min(1001, nx - 1)] = True  # a one-cell wall between two sampled columns (at 2500 x 1300)
    occ[400:420, 30:60] = True
    grown = occ.copy()
    grown[398:422, 28:62] = True
    return x, y, v, occ, grown


@pytest.mark.parametrize("nx, ny, step", [(2500, 1300, 3), (1000, 600, 1), (1001, 40, 2)])
def test_decimated_field_is_the_full_field_sampled(nx: int, ny: int, step: int) -> None:
    x, y, v, occ, grown = _fields(nx, ny)
    got = figure_fields(x, y, v, occ, grown)
    assert got.step == step == max(1, -(-max(nx, ny) // FIGURE_MAX_CELLS))
    cols = np.unique(np.r_[np.arange(0, nx, step), nx - 1])
    rows = np.unique(np.r_[np.arange(0, ny, step), ny - 1])
    np.testing.assert_array_equal(got.x, x[cols])
    np.testing.assert_array_equal(got.y, y[rows])
    assert got.potential.shape == (rows.size, cols.size)
    np.testing.assert_array_equal(got.potential.mask, grown[np.ix_(rows, cols)])
    np.testing.assert_array_equal(got.potential.data, v[np.ix_(rows, cols)])
    assert max(got.potential.shape) <= FIGURE_MAX_CELLS + 1


def test_pooled_masks_keep_thin_walls_and_cover_the_map() -> None:
    x, y, v, occ, grown = _fields(2500, 1300)
    got = figure_fields(x, y, v, occ, grown)
    step = got.step
    assert got.occupied[:, 1001 // step].all()  # the one-cell wall is drawn in every block row
    # a block is blocked iff one of its cells is; margin blocks are those with a margin cell and no obstacle
    blocks_y, blocks_x = got.occupied.shape
    pad = np.zeros((blocks_y * step, blocks_x * step), dtype=bool)
    pad[: occ.shape[0], : occ.shape[1]] = occ
    np.testing.assert_array_equal(got.occupied, pad.reshape(blocks_y, step, blocks_x, step).any(axis=(1, 3)))
    assert got.margin.any() and not (got.margin & got.occupied).any()
    x0, x1, y0, y1 = got.extent
    assert x0 == pytest.approx(100.0) and y0 == pytest.approx(-50.0)
    assert x1 >= x[-1] + 1.0 and y1 >= y[-1] + 1.0  # past the map's edge by at most the last partial block
    assert x1 - (x[-1] + 1.0) < step * 2.0 and y1 - (y[-1] + 1.0) < step * 2.0


def test_small_maps_are_drawn_at_full_resolution() -> None:
    x, y, v, occ, grown = _fields(1200, 300)
    got = figure_fields(x, y, v, occ, grown, max_cells=2000)
    assert got.step == 1 and got.occupied is occ
    np.testing.assert_array_equal(got.potential.data, v)
    assert got.extent == pytest.approx((100.0, 100.0 + 2400.0, -50.0, -50.0 + 600.0))
