"""The time-optimal mode on a 3-D grid: the travel time T from ONE linear PDE solve, and its guidance.

The scheme of :mod:`.varadhan` (Bonnans, Bonnet, Mirebeau 2021) in three dimensions:
``u - eps^2 Tr(A Hess u) - 2 eps <w, grad u> = 0`` with ``A = va^2 I - w w^T``, ``u = 1`` at the goal and 0 in
obstacles, ``T = -eps log u``. ``Tr(A Hess u)`` is taken along the six offsets of the 3-D Selling decomposition
of A (:func:`.selling.selling_decomposition_3d`), the drift term centred on the same offsets where that keeps the
matrix an M-matrix (``|<A^-1 w, h e_k>| <= eps``) and upwind elsewhere; an offset whose segment leaves the free
cells is not used (no stencil through a wall). The matrix is then an M-matrix: ``u`` lies in (0, 1], T has no
local minimum but the goal, and the ground-track guidance strictly decreases T (see :mod:`.guidance`).

What the 2-D mode has and this one has not (docs/three_d.md): no log-domain scaling (the solve holds ``u``
itself, so a grid whose travel time exceeds about 690 eps is refused: ``u`` would underflow), no plane-wave fitted
stencil (the automatic eps is the 2-D rule), no guidance smoothing.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import scipy.sparse as sp
from hpf_common.guidance import GuidanceField
from hpf_common.template import DriftTemplate

from ..walls import drop_into_blocked
from .selling import selling_decomposition_3d
from .varadhan import TimeOptimalOptions, TimeOptimalSolution, _linear_solve, auto_epsilon
from .zermelo import clear_for_offset, prepare_wind, wind_note, workspace_parts

__all__ = ["solve_time_optimal_3d", "time_optimal_guidance_3d", "MIN_LOG_U"]

#: The 2-D rule's constants as they were before the second part of issue 23 (auto_epsilon's ``cells_at_200`` and
#: ``wind_exponent``): the 3-D solve keeps its eps (not re-measured in 3-D).
CELLS_AT_200_3D = 1.0
WIND_EXPONENT_3D = 0.5

#: The smallest ``log u`` the 3-D solve accepts (float64 holds u down to about 1e-308).
MIN_LOG_U = -690.0
_DEFAULT_OPTIONS = TimeOptimalOptions()
#: Segment samples per cell when deciding whether a stencil offset stays in free cells.
SEGMENT_SAMPLES = 8


def solve_time_optimal_3d(
    workspace: Any, drift: DriftTemplate | None, goal: Any, options: TimeOptimalOptions = _DEFAULT_OPTIONS
) -> TimeOptimalSolution:
    """Minimum flight time to ``goal`` on a 3-D grid by one linear solve (the 3-D :func:`.solve_time_optimal`).

    Parameters
    ----------
    workspace : Workspace
        3-D workspace (``.grid``, ``.free``, ``.require_free``); cells may be of any per-axis size.
    drift : DriftTemplate or None
        Wind (u, v[, w]), resampled onto the grid; None = still air.
    goal : array_like
        Target (x, y, z), m, in a free cell.
    options : TimeOptimalOptions
        Airspeed, eps (None: the 2-D rule :func:`.auto_epsilon`), wind clipping, linear solver.

    Returns
    -------
    TimeOptimalSolution
        ``travel_time_s`` T = -eps log u less the point-source bias ``(eps/2) log(1 + T/eps)``; inf where the
        goal cannot be reached; ``wind_mps`` (3, nz, ny, nx). T is biased low in strong wind (the drift term is
        upwind where centring is not monotone: half the time against a 0.72 va headwind); the guidance keeps plans
        within 3 % of the 26-connected search there too, and a plan's times are computed along its path.

    Raises
    ------
    ValueError
        Not a 3-D workspace, goal outside or blocked, bad drift, or ``u`` below ``exp(MIN_LOG_U)`` somewhere (the
        grid is too long for eps without log-domain scaling: plan on a coarser grid or give a larger epsilon).
    """
    from scipy import ndimage

    t_start = time.perf_counter()
    grid, free = workspace_parts(workspace, 3)
    va = float(options.airspeed_mps)
    goal_cell = tuple(int(i) for i in workspace.require_free("goal", goal))
    wind, max_ratio, uncontrollable, clipped = prepare_wind(drift, grid, free, va, options.wind_clip_ratio)
    labels, _ = ndimage.label(free)
    reach = labels == labels[goal_cell]
    cells = np.argwhere(reach)  # (n, 3) array order, row-major
    w = wind[:, reach].T  # (n, 3) world order
    lam = va * va - np.sum(w * w, axis=1)
    spacing = np.asarray(grid.spacing_m, dtype=np.float64)  # (dx, dy, dz)
    # in cell units the operator is sum_k rho_k (u(x + e_k) - 2u + u(x - e_k)) with D = S^-1 A S^-1, S = diag(h)
    scale = 1.0 / spacing
    tensors = (va * va * np.eye(3)[None] - w[:, :, None] * w[:, None, :]) * scale[None, :, None] * scale[None, None, :]
    rho, off = selling_decomposition_3d(tensors)
    drift_c = np.einsum("ni,nki->nk", w / lam[:, None], off * spacing)  # <A^-1 w, S e_k>, s
    max_wind = float(np.sqrt(np.max(np.sum(w * w, axis=1), initial=0.0)))
    # the 2-D rule (the drift term upwind where centring would break monotonicity: measured, raising eps to keep it
    # centred everywhere biases T far more, +11 eps median at 0.63 va, and underflows u in a 0.72 va headwind)
    eps = (float(options.epsilon) if options.epsilon is not None
           else auto_epsilon(grid, va, max_wind, cells_at_200=CELLS_AT_200_3D, wind_exponent=WIND_EXPONENT_3D))
    n = cells.shape[0]
    pos = np.full(grid.shape, -1, dtype=np.int64)
    pos[reach] = np.arange(n)
    diag = np.ones(n)
    rows, cols, vals = [], [], []
    shape = np.asarray(grid.shape)
    clear: dict[tuple[int, ...], np.ndarray] = {}
    for k in range(6):
        r, c = rho[:, k], drift_c[:, k]
        centred = np.abs(c) <= eps
        plus = np.where(centred, eps * r * (eps + c), eps * r * (eps + 2.0 * np.maximum(c, 0.0)))
        minus = np.where(centred, eps * r * (eps - c), eps * r * (eps + 2.0 * np.maximum(-c, 0.0)))
        for sign, coef in ((1, plus), (-1, minus)):
            step = sign * off[:, k]  # world order
            nb = cells + step[:, ::-1]
            ok = np.all((nb >= 0) & (nb < shape), axis=1)
            for o in {tuple(int(v) for v in s) for s in step[ok]}:
                if o not in clear:
                    clear[o] = clear_for_offset(reach, *o, samples_per_cell=SEGMENT_SAMPLES)
                sel = ok & np.all(step == np.asarray(o), axis=1)
                ok[sel] = clear[o][tuple(cells[sel].T)]
            diag += coef  # an offset to a wall or outside: u = 0 there (Dirichlet), only the diagonal keeps it
            keep = ok & (coef > 0)
            rows.append(np.flatnonzero(keep))
            cols.append(pos[tuple(nb[keep].T)])
            vals.append(-coef[keep])
    r_all, c_all, v_all = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
    g = int(pos[goal_cell])
    keep = r_all != g
    diag[g] = 1.0
    mat = sp.csr_matrix((np.concatenate([v_all[keep], diag]),
                         (np.concatenate([r_all[keep], np.arange(n)]), np.concatenate([c_all[keep], np.arange(n)]))),
                        shape=(n, n))
    rhs = np.zeros(n)
    rhs[g] = 1.0
    u, iterations, converged = _linear_solve(mat, rhs, options)
    residual = float(np.max(np.abs(mat @ u - rhs)))
    with np.errstate(divide="ignore", invalid="ignore"):
        log_u = np.log(u)
    if not np.all(np.isfinite(log_u)) or float(log_u.min()) < MIN_LOG_U:
        low = float(np.nanmin(np.where(np.isfinite(log_u), log_u, -np.inf)))
        raise ValueError(f"3-D time-optimal mode: u = exp(-T/eps) underflows on this grid (log u down to {low:.0f},"
                         f" eps = {eps:.3g} s): the longest travel time is beyond {-MIN_LOG_U:.0f} eps; plan on a"
                         " coarser grid or give a larger epsilon")
    raw = np.full(grid.shape, np.inf)
    raw[reach] = np.maximum(-eps * log_u, 0.0)
    raw[goal_cell] = 0.0
    # point-source bias: the 2-D correction fits this 3-D stencil best (measured in uniform winds, 5-95 % of cells:
    # still air -0.98..+0.73 eps with it, +0.47..+2.25 without, -2.53..-0.69 with the continuous 3-D asymptotics'
    # eps log(1 + T/eps)); increasing in raw, so it changes the times, not the guidance (made from raw)
    travel = np.where(np.isfinite(raw),
                      np.maximum(raw - 0.5 * eps * np.log1p(np.where(np.isfinite(raw), raw, 0.0) / eps), 0.0), np.inf)
    finite = np.isfinite(travel)
    tmax = float(travel[finite].max()) if finite.any() else 1.0
    nfree = max(int(free.sum()), 1)
    unreachable = float(np.count_nonzero(free & ~reach)) / nfree
    note = wind_note(uncontrollable, clipped, max_ratio, options.wind_clip_ratio)
    notes = [] if note is None else [note]
    if unreachable > 0:
        notes.append(f"{100 * unreachable:.1f}% of free cells are not connected to the goal (T = inf)")
    if not converged:
        notes.append(f"linear solve not converged (residual {residual:.2e})")
    return TimeOptimalSolution(
        travel_time_s=travel, potential=np.where(finite, travel / max(tmax * (1.0 + 1e-6), 1e-300), 1.0),
        raw_travel_time_s=raw, controllable=uncontrollable == 0.0, max_wind_ratio=max_ratio, epsilon=eps,
        seconds=time.perf_counter() - t_start, status="ok" if not notes else "; ".join(notes), converged=converged,
        iterations=iterations, residual=residual, uncontrollable_fraction=uncontrollable, clipped_fraction=clipped,
        unreachable_fraction=unreachable, min_log10_u=float(log_u.min() / np.log(10.0)),
        scaled_log10_range=(float(log_u.min() / np.log(10.0)), float(log_u.max() / np.log(10.0))),
        goal_index=goal_cell, wind_mps=wind, airspeed_mps=va,
    )


def time_optimal_guidance_3d(workspace: Any, solution: TimeOptimalSolution, *, valid_from_s: float | None = None,
                             template_index: int = 0) -> GuidanceField:
    """Unit ground-track direction ``va h + w`` (h = -grad T / |grad T|, the optimal heading) on a 3-D grid.

    grad T by central differences where both neighbours along an axis are reached, one-sided otherwise; no
    component toward a blocked face neighbour; where that cancels the direction (a pocket), toward the neighbour
    of lowest T; zero in obstacles and at the goal. Along it T strictly decreases for ``|w| < va``.
    """
    from ..navigation import descent_direction_cells

    grid, free = workspace_parts(workspace, 3)
    # the raw T_eps: the point-source correction is increasing in it, so the heading is the same in theory, and
    # the differences of T_eps are the scheme's own (the corrected T bends them near the goal)
    raw = solution.raw_travel_time_s
    travel = np.asarray(solution.travel_time_s if raw is None else raw, dtype=np.float64)
    if travel.shape != grid.shape:
        raise ValueError(f"solution travel_time_s shape {travel.shape} does not match workspace grid {grid.shape}")
    finite = np.isfinite(travel) & free
    grads = []
    for ax in range(3):  # array axes z, y, x
        fwd, bwd = np.roll(travel, -1, axis=ax), np.roll(travel, 1, axis=ax)
        fok, bok = np.roll(finite, -1, axis=ax), np.roll(finite, 1, axis=ax)
        hi = [slice(None)] * 3
        lo = [slice(None)] * 3
        hi[ax], lo[ax] = slice(-1, None), slice(0, 1)
        fok[tuple(hi)] = False
        bok[tuple(lo)] = False
        with np.errstate(invalid="ignore"):
            g = np.where(fok & bok, (fwd - bwd) / 2, np.where(fok, fwd - travel, np.where(bok, travel - bwd, 0.0)))
        grads.append(np.where(finite, g, 0.0) / grid.spacing_m[2 - ax])
    heading = -np.stack(grads[::-1])  # world order
    norm = np.sqrt(np.sum(heading**2, axis=0))
    heading = np.where(norm > 0, heading / np.where(norm > 0, norm, 1.0), 0.0)
    wind = solution.wind_mps if solution.wind_mps is not None else np.zeros((3, *grid.shape))
    d = drop_into_blocked(np.where(norm > 0, solution.airspeed_mps * heading + wind, 0.0), finite)
    goal = tuple(int(i) for i in solution.goal_index)
    potential = np.where(finite, np.asarray(solution.potential), 1.0)
    norm = np.sqrt(np.sum(d**2, axis=0))
    stuck = finite & (norm <= 1e-12 * max(float(norm.max()), 1.0))
    stuck[goal] = False
    if np.any(stuck):
        d = np.where(stuck[None], descent_direction_cells(potential, finite, goal), d)
        norm = np.sqrt(np.sum(d**2, axis=0))
    d = np.where(norm > 0, d / np.where(norm > 0, norm, 1.0), 0.0)
    d[:, goal[0], goal[1], goal[2]] = 0.0
    return GuidanceField(grid, potential, d, valid_from_s=valid_from_s, template_index=template_index,
                         goal_cell=goal)
