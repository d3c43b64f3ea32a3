"""Helpers shared by hpf_planner's unit tests (pytest loads this file; the tests take its fixtures by name).

``recorder``: the :class:`Recorder` class, the ``PlannerOutputs`` the replanner cores (2-D and 3-D) write to in
the tests; ``imports_without_ros``: the check that a replanner core's modules load without ROS; ``fv_reference``:
an independent 3-D finite-volume solve (scipy's spsolve) to check the solver against; ``assert_paths_free``: 3-D
paths sampled finely stay in free voxels and cut no voxel's edge or corner. The tests run
with ``--import-mode=importlib``, so this folder is not on ``sys.path``: a test names :class:`Recorder` for its
annotations only, under ``TYPE_CHECKING``.
"""

from __future__ import annotations

import itertools
import subprocess
import sys

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla


class Recorder:
    """PlannerOutputs that keep every output in order; each guidance gets the digest ``digest-<n>`` (n from 1)."""

    def __init__(self) -> None:
        self.events: list[tuple] = []

    def guidance(self, field, stamp_s: float) -> str:
        self.events.append(("guidance", field, stamp_s))
        return f"digest-{len(self.guidances())}"

    def path(self, points, pass_times_s) -> None:
        self.events.append(("path", np.array(points), np.array(pass_times_s)))

    def breakaway_points(self, points, stamp_s: float) -> None:
        self.events.append(("breaks", np.array(points), stamp_s))

    def markers(self, field, path, start, goal, breakaway_points, stamp_s: float) -> None:
        self.events.append(("markers", field, stamp_s))

    def status(self, level: str, message: str, values: dict, stamp_s: float) -> None:
        self.events.append(("status", level, message, dict(values), stamp_s))

    def kinds(self) -> list[str]:
        return [e[0] for e in self.events]

    def of(self, kind: str) -> list[tuple]:
        """The outputs of one kind ('guidance', 'path', 'breaks', 'markers', 'status'), in order."""
        return [e for e in self.events if e[0] == kind]

    def guidances(self) -> list[tuple]:
        return self.of("guidance")

    def statuses(self) -> list[tuple]:
        return self.of("status")

    def last_status(self) -> tuple[str, str, dict]:
        _, level, message, values, _ = self.statuses()[-1]
        return level, message, values


@pytest.fixture
def recorder() -> type[Recorder]:
    """The :class:`Recorder` class: call it for a new, empty recorder (a test may make several cores)."""
    return Recorder


ROS_IMPORTS = ("rclpy", "sensor_msgs", "nav_msgs", "diagnostic_msgs")  # importing one raises in the check
ROS_LOADED = ("rclpy", "rcl_interfaces", "builtin_interfaces")  # no module of these may be loaded after it


@pytest.fixture
def imports_without_ros():
    """imports_without_ros(*modules): a fresh interpreter imports them with no ROS (ROS_IMPORTS) and loads none.

    It fails where one of them imports a package of ROS_IMPORTS or leaves a module of ROS_LOADED loaded.
    """

    def check(*modules: str) -> None:
        code = (f"import sys\nsys.modules.update(dict.fromkeys({ROS_IMPORTS!r}))\nimport {', '.join(modules)}\n"
                f"assert not [m for m, v in sys.modules.items() if v and m.split('.')[0] in {ROS_LOADED!r}]\n"
                "print('ok')")
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr

    return check


def fv_reference_solve(occupied: np.ndarray, spacing: tuple[float, float, float], start: tuple[int, ...],
                       goal: tuple[int, ...], fu: np.ndarray | None = None, vertical: float = 1.0) -> np.ndarray:
    """Independent FV solve of ``div(Fu K grad V) = 0`` on cells (dx, dy, dz): Neumann walls, V = 1 / 0 at the cells.

    Face conductance: the harmonic mean of the two cells' Fu (1 without ``fu``) times face area / centre distance,
    the vertical faces times ``vertical`` (K = diag(1, 1, vertical): an anisotropic conductance).
    """
    dx, dy, dz = spacing
    geometry = {2: dy * dz / dx, 1: dx * dz / dy, 0: vertical * dx * dy / dz}  # array axis -> area / distance
    cell_fu = np.ones(occupied.shape) if fu is None else fu
    free = ~occupied
    idx = np.full(occupied.shape, -1)
    idx[free] = np.arange(free.sum())
    rows, cols, vals = [], [], []
    for ax in range(3):
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[ax], hi[ax] = slice(0, -1), slice(1, None)
        both = free[tuple(lo)] & free[tuple(hi)]
        a, b = idx[tuple(lo)][both], idx[tuple(hi)][both]
        fa, fb = cell_fu[tuple(lo)][both], cell_fu[tuple(hi)][both]
        c = geometry[ax] * 2.0 / (1.0 / fa + 1.0 / fb)
        rows += [a, b, a, b]
        cols += [a, b, b, a]
        vals += [c, c, -c, -c]
    n = int(free.sum())
    A = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)).tolil()
    rhs = np.zeros(n)
    for cell, value in ((start, 1.0), (goal, 0.0)):
        r = idx[cell]
        A.rows[r], A.data[r] = [r], [1.0]
        rhs[r] = value
    out = np.full(occupied.shape, np.nan)
    out[free] = spla.spsolve(A.tocsr(), rhs)
    return out


@pytest.fixture
def fv_reference():
    """:func:`fv_reference_solve`."""
    return fv_reference_solve


def assert_paths_free_of(ws, paths: list[np.ndarray], max_step_cells: float | None = None) -> None:
    """Every 3-D path, cut into pieces of at most a quarter of the thinnest cell, stays in free voxels of the grid,
    and so does every cell of the box between consecutive pieces' cells (no cut through an edge or a corner).

    ``max_step_cells``: also no path step longer than that many of the thinnest cells.
    """
    grid = ws.grid
    quarter = 0.25 * min(grid.spacing_m)
    a = np.concatenate([p[:-1] for p in paths])
    b = np.concatenate([p[1:] for p in paths])
    pieces = np.clip(np.ceil(np.linalg.norm(b - a, axis=1) / quarter).astype(np.int64), 1, None)
    if max_step_cells is not None:
        assert pieces.max() <= 4 * max_step_cells, f"a path step longer than {max_step_cells} cells"
    for k in np.unique(pieces):
        sel = pieces == k
        t = np.linspace(0.0, 1.0, int(k) + 1)[None, :, None]
        pts = (a[sel][:, None] * (1.0 - t) + b[sel][:, None] * t).reshape(-1, 3)
        assert np.all(grid.contains(pts)), "a path leaves the grid"
        cells = np.clip(grid.cell_index(pts), 0, np.asarray(grid.shape) - 1).reshape(-1, int(k) + 1, 3)
        assert not np.any(ws.occupied[tuple(cells.reshape(-1, 3).T)]), "a path point lies in an occupied voxel"
        c0, c1 = cells[:, :-1].reshape(-1, 3), cells[:, 1:].reshape(-1, 3)
        assert np.all(np.abs(c1 - c0) <= 1)
        for corner in itertools.product((False, True), repeat=3):
            mid = np.where(np.asarray(corner)[None], c1, c0)
            assert not np.any(ws.occupied[tuple(mid.T)]), "a path cuts an occupied voxel's edge or corner"


@pytest.fixture
def assert_paths_free():
    """:func:`assert_paths_free_of`."""
    return assert_paths_free_of
