"""The pure-pursuit carrot's line-of-sight test: the clearance shortcuts give exactly the sampled test's answer.

``pursuit.pursuit_directions`` proves most segments free from a distance transform (two balls round
the ends, or round the points of a few bisections, that span the segment) and looks for the farthest
clear carrot from the look-ahead back. The reference below is the plain rule it replaces: every
carrot from one cell ahead to the look-ahead, every segment sampled every h/2 (at the spacing of the
longest of that carrot's segments), the farthest clear one kept. They must agree exactly.
"""

from __future__ import annotations

import numpy as np
import pytest
from hpf_common.grid import GridSpec
from hpf_common.guidance import GuidanceField
from hpf_common.workspace import Workspace
from hpf_planner.navigation import MAP_CACHE
from hpf_planner.pursuit import launch_guidance, pure_pursuit_field, pursuit_directions, resample
from hpf_planner.walls import clamp_into_free
from scipy import ndimage
from scipy.spatial import cKDTree

from hpf_planner import pursuit


def _reference_directions(path: np.ndarray, ws: Workspace, cells: np.ndarray, lookahead_m: float) -> np.ndarray:
    grid = ws.grid
    h = grid.resolution_m
    dist, idx = cKDTree(path).query(cells)
    k_max = max(int(np.ceil(lookahead_m / h)), 1)
    last = path.shape[0] - 1
    ahead = np.minimum(idx + k_max, last)
    near = np.flatnonzero(dist <= lookahead_m)
    if np.any(ws.occupied) and near.size:
        ny, nx = grid.shape
        best = np.minimum(idx[near] + 1, last)
        for k in range(2, k_max + 1):
            target = np.minimum(idx[near] + k, last)
            seg = path[target] - cells[near]
            n_s = int(np.ceil(np.max(np.linalg.norm(seg, axis=1)) / (0.5 * h))) + 1
            frac = np.linspace(0.0, 1.0, n_s)
            samples = cells[near, None, :] + frac[None, :, None] * seg[:, None, :]
            rc = grid.cell_index(samples.reshape(-1, 2)).reshape(near.size, n_s, 2)
            inside = (rc[..., 0] >= 0) & (rc[..., 0] < ny) & (rc[..., 1] >= 0) & (rc[..., 1] < nx)
            blocked = ~inside
            blocked[inside] = ws.occupied[rc[..., 0][inside], rc[..., 1][inside]]
            best = np.where(~np.any(blocked, axis=1), target, best)
        ahead[near] = best
    vec = path[ahead] - cells
    norm = np.linalg.norm(vec, axis=1, keepdims=True)
    return np.where(norm > 1e-9, vec / np.maximum(norm, 1e-9), 0.0)


def _world(seed: int, fraction: float) -> tuple[Workspace, np.ndarray]:
    grid = GridSpec.square((0.0, 0.0), 2.0, (70, 90))
    rng = np.random.default_rng(seed)
    occ = rng.random(grid.shape) < fraction
    occ[30:38, 20:60] = True  # and one long wall the path runs along
    path = np.array([[6.0, 6.0], [60.0, 50.0], [95.0, 58.0], [170.0, 130.0]])
    cells = np.clip(grid.cell_index(path), 0, np.asarray(grid.shape) - 1)
    occ[tuple(cells.T)] = False
    return Workspace(grid, occ), path


@pytest.mark.parametrize("whole_map", [True, False])  # the kept transform of the whole map, or the box's (large maps)
@pytest.mark.parametrize("seed, fraction, lookahead_m", [(1, 0.02, 40.0), (2, 0.08, 40.0), (3, 0.08, 15.0),
                                                          (4, 0.0, 40.0)])
def test_carrots_equal_the_sampled_rule(seed: int, fraction: float, lookahead_m: float, whole_map: bool,
                                        monkeypatch) -> None:
    if not whole_map:
        monkeypatch.setattr(pursuit._Clearance, "WHOLE_MAP_CELLS", 0)
    ws, path = _world(seed, fraction)
    dense, _ = resample(path, ws.resolution_m)
    cells = ws.grid.points()
    got, _, _ = pursuit_directions(dense, ws, cells, lookahead_m)
    ref = _reference_directions(dense, ws, cells, lookahead_m)
    assert np.array_equal(got, ref)


def test_launch_guidance_equals_the_full_grid_rule() -> None:
    """The launch blend computed on the disc's box equals the blend computed on the whole grid."""
    ws, path = _world(5, 0.05)
    grid = ws.grid
    x, y = grid.cell_centres()
    ang = np.arctan2(120.0 - y, 160.0 - x)
    field = GuidanceField(grid, np.hypot(x, y) / 300.0,
                          clamp_into_free(np.stack([np.cos(ang), np.sin(ang)]), ws.free))
    radius, lookahead = 50.0, 20.0
    got = launch_guidance(field, ws, path, radius_m=radius, lookahead_m=lookahead)
    # the rule on the whole grid
    centres = grid.points()
    r = np.linalg.norm(centres - path[0], axis=1)
    old = field.direction.reshape(2, -1).T
    live = np.linalg.norm(old, axis=1) > 0
    sel = np.flatnonzero((r < radius) & live)
    dense, _ = resample(path, grid.resolution_m)
    out = np.flatnonzero(np.linalg.norm(dense - path[0], axis=1) > radius + lookahead)
    dense = dense[: max((int(out[0]) if out.size else dense.shape[0] - 1) + 1, 2)]
    unit = _reference_directions(dense, ws, centres[sel], lookahead)
    w = np.clip((radius - r[sel]) / (0.3 * radius), 0.0, 1.0)[:, None]
    mixed = w * unit + (1.0 - w) * old[sel]
    norm = np.linalg.norm(mixed, axis=1, keepdims=True)
    new = old.copy()
    new[sel] = np.where(norm > 1e-9, mixed / np.maximum(norm, 1e-9), old[sel])
    clamped = clamp_into_free(new.T.reshape(2, *grid.shape), ws.free & live.reshape(grid.shape)).reshape(2, -1).T
    keep = np.linalg.norm(clamped[sel], axis=1) > 0
    new[sel] = np.where(keep[:, None], clamped[sel], old[sel])
    assert np.array_equal(got.direction, new.T.reshape(2, *grid.shape))
    assert got.potential is field.potential or np.array_equal(got.potential, field.potential)


def test_pure_pursuit_field_equals_the_sampled_rule() -> None:
    ws, path = _world(6, 0.05)
    field = pure_pursuit_field(path, ws, lookahead_m=30.0)
    dense, _ = resample(path, ws.resolution_m)
    ref = _reference_directions(dense, ws, ws.grid.points(), 30.0)
    ref[ws.occupied.ravel()] = 0.0
    assert np.array_equal(field.direction, ref.T.reshape(2, *ws.grid.shape))


def test_the_kept_clearance_follows_the_map() -> None:
    """The whole map's distance transform is kept for the next plans on the same map and made again for another one
    (a cell blocked or freed): the carrots stay those of the sampled rule on each map, in any order."""
    ws_a, path = _world(7, 0.05)
    occ = ws_a.occupied.copy()
    occ[10:14, 40:70] = True  # a wall across the path's first stretch
    occ[tuple(np.clip(ws_a.grid.cell_index(path), 0, np.asarray(occ.shape) - 1).T)] = False
    ws_b = Workspace(ws_a.grid, occ)
    dense, _ = resample(path, ws_a.resolution_m)
    cells = ws_a.grid.points()
    refs = {id(w): _reference_directions(dense, w, cells, 40.0) for w in (ws_a, ws_b)}
    assert not np.array_equal(refs[id(ws_a)], refs[id(ws_b)])
    MAP_CACHE.clear()
    for ws in (ws_a, ws_b, ws_a, Workspace(ws_b.grid, ws_b.occupied.copy()), ws_b):
        got, _, _ = pursuit_directions(dense, ws, cells, 40.0)
        ref = refs[id(ws_a)] if np.array_equal(ws.occupied, ws_a.occupied) else refs[id(ws_b)]
        assert np.array_equal(got, ref)
        kept = pursuit._Clearance(ws, cells, 10.0).dist
        fresh = ndimage.distance_transform_edt(~np.pad(ws.occupied, 1, constant_values=True),
                                               sampling=ws.resolution_m) - np.sqrt(2.0) * ws.resolution_m
        assert np.array_equal(kept, fresh) and not kept.flags.writeable
    assert MAP_CACHE.misses >= 2
