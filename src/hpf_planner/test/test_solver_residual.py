"""An independent residual check of eq. 10 / eq. 11: the discrete equations rebuilt from the returned potential.

The helper below does NOT use the solver's system, matrix, conductance or residual. From the workspace, the
drift, the options the solve reports and the potential V it returned, it rebuilds the finite-volume equations
of ``hpf_planner.solver`` (module docstring and ``_System``):

- unknowns: the cells in the system (eq. 10: the free cells of the goal's component; eq. 11: every cell)
  other than the Dirichlet start (V = 1) and goal (V = 0) cells;
- a face between two cells in the system is open and carries the conductance c_f; every other face (to an
  obstacle under eq. 10, to the map edge) is closed: zero flux (Neumann);
- ``face_rule="cell-harmonic"``: Fu at every cell from the cell gradient (per axis the mean of the two face
  differences, a closed face counting 0) and the cell's drift, floored at ``min_conductance`` (eq. 11: obstacle
  cells ``min_conductance * 1e-3``), c_f the harmonic mean of the two cells' Fu;
  ``face_rule="face"``: Fu at the face from the face gradient (normal part (V_b - V_a)/h, tangential part the
  mean of the two cell gradients) and the mean drift of the two cells, floored (eq. 11: a face touching an
  obstacle gets ``min_conductance * 1e-3``);
- Fu = 1 - w cos (eq. 8 times 2; the paper utility) or 1 - w + w g/va (ground speed), cos the cosine between
  grad V and the drift (0 where either direction is undefined);

and with c evaluated AT the returned V computes the flux balance of every unknown cell,
``r_i = sum_f c_f (V_i - V_nb)`` (zero for an exact solution), relative to ``||b||``, the flux the start
cell's Dirichlet value drives into its neighbours. That is the solver's stopping quantity
``||A(c(V)) V - b(c(V))|| / ||b(c(V))||``, recomputed here from first principles.
"""

from __future__ import annotations

import numpy as np
import pytest
from drift_forecast.maps import DEMO_MAP_BOXES, occupancy_from_boxes
from drift_forecast.scenarios import make_scenario
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate
from hpf_common.workspace import Workspace
from hpf_planner.solver import PotentialSolution, SolverOptions, solve_potential
from scipy import ndimage

#: the obstacle conductance of eq. 11 as a fraction of the floor (the paper's Fu = 0, kept > 0)
OBSTACLE_FRACTION = 1e-3
#: below this fraction of the largest |grad V| (or |Psi|) a direction is undefined: cos = 0
EPS = 1e-12


def _utility(cos: np.ndarray, speed: np.ndarray, opt: SolverOptions) -> np.ndarray:
    w = opt.drift_weight
    if opt.utility == "harmonic" or w == 0.0:
        return np.ones_like(cos)
    if opt.utility == "paper":
        return 1.0 - w * cos
    assert opt.utility == "ground-speed"
    va = opt.airspeed_mps
    disc = va * va - speed * speed * (1.0 - cos * cos)
    gs = -speed * cos + np.sqrt(np.maximum(disc, 0.0))
    return 1.0 - w + w * np.where((disc >= 0.0) & (gs > 0.0), gs / va, 0.0)


def _cos(g: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """cos(g, psi) over the last axis, 0 where |g| or |psi| is below EPS of its largest value."""
    gn = np.linalg.norm(g, axis=-1)
    pn = np.linalg.norm(psi, axis=-1)
    ok = (gn > EPS * max(gn.max(initial=0.0), 1e-300)) & (pn > EPS * max(pn.max(initial=0.0), 1e-300))
    dot = np.sum(g * psi, axis=-1)
    return np.clip(np.where(ok, dot / np.where(ok, gn * pn, 1.0), 0.0), -1.0, 1.0)


def independent_residual(ws: Workspace, drift: DriftTemplate | None, sol: PotentialSolution,
                         v: np.ndarray | None = None) -> float:
    """Relative residual of eq. 10/11 for ``v`` (default: the solution's potential); 2-D grids.

    Uses of ``sol`` only what defines the problem: its options (utility, weight, walls, floor, the face rule it
    used), its Dirichlet cells and nothing of the solve itself.
    """
    opt = sol.options
    assert opt is not None and opt.face_rule in ("cell-harmonic", "face") and opt.utility != "time-optimal"
    v = np.asarray(sol.potential if v is None else v, dtype=np.float64)
    ny, nx = ws.grid.shape
    h = ws.resolution_m
    free = ws.free
    if opt.boundary == "neumann":
        labels, _ = ndimage.label(free)  # face neighbours, as the fluxes
        active = labels == labels[sol.goal_index]
    else:
        active = np.ones(free.shape, dtype=bool)
    psi = np.zeros((ny, nx, 2)) if drift is None else np.moveaxis(np.asarray(drift.on_grid(ws.grid).components), 0, -1)
    speed = np.linalg.norm(psi, axis=-1)
    # face differences (V_hi - V_lo) / h on open faces, 0 on closed ones; x faces (ny, nx-1), y faces (ny-1, nx)
    open_x = active[:, :-1] & active[:, 1:]
    open_y = active[:-1, :] & active[1:, :]
    dx = np.where(open_x, (v[:, 1:] - v[:, :-1]) / h, 0.0)
    dy = np.where(open_y, (v[1:, :] - v[:-1, :]) / h, 0.0)
    # cell gradient: per axis the mean of the cell's two face differences (a missing face counts 0)
    gx = 0.5 * (np.pad(dx, ((0, 0), (1, 0))) + np.pad(dx, ((0, 0), (0, 1))))
    gy = 0.5 * (np.pad(dy, ((1, 0), (0, 0))) + np.pad(dy, ((0, 1), (0, 0))))
    g = np.stack([gx, gy], axis=-1)
    floor = opt.min_conductance
    nonlinear = opt.utility != "harmonic" and opt.drift_weight > 0.0
    if opt.face_rule == "cell-harmonic":
        fu = np.maximum(_utility(_cos(g, psi), speed, opt), floor) if nonlinear else np.ones((ny, nx))
        if opt.boundary == "zero-utility":
            fu = np.where(free, fu, floor * OBSTACLE_FRACTION)
        cx = 2.0 / (1.0 / fu[:, :-1] + 1.0 / fu[:, 1:])
        cy = 2.0 / (1.0 / fu[:-1, :] + 1.0 / fu[1:, :])
    else:
        # face gradients: normal part the face difference, tangential part the mean of the two cell gradients
        gfx = np.stack([dx, 0.5 * (gy[:, :-1] + gy[:, 1:])], axis=-1)
        gfy = np.stack([0.5 * (gx[:-1, :] + gx[1:, :]), dy], axis=-1)
        pfx, pfy = 0.5 * (psi[:, :-1] + psi[:, 1:]), 0.5 * (psi[:-1, :] + psi[1:, :])
        if nonlinear:
            # the undefined-direction thresholds are taken over the open faces of both axes together
            g_all = np.concatenate([gfx[open_x], gfy[open_y]])
            p_all = np.concatenate([pfx[open_x], pfy[open_y]])
            c_all = np.maximum(_utility(_cos(g_all, p_all), np.linalg.norm(p_all, axis=-1), opt), floor)
            cx, cy = np.zeros(open_x.shape), np.zeros(open_y.shape)
            cx[open_x], cy[open_y] = c_all[: open_x.sum()], c_all[open_x.sum():]
        else:
            cx, cy = np.ones(open_x.shape), np.ones(open_y.shape)
        if opt.boundary == "zero-utility":
            cx = np.where(free[:, :-1] & free[:, 1:], cx, floor * OBSTACLE_FRACTION)
            cy = np.where(free[:-1, :] & free[1:, :], cy, floor * OBSTACLE_FRACTION)
    cx, cy = np.where(open_x, cx, 0.0), np.where(open_y, cy, 0.0)
    # outflow of every cell: sum over its open faces of c_f (V_cell - V_neighbour) (face flux in +x / +y: c (-dV))
    fx = cx * (v[:, :-1] - v[:, 1:])  # flux through each x face towards +x
    fy = cy * (v[:-1, :] - v[1:, :])
    out = np.zeros((ny, nx))
    out[:, :-1] += fx
    out[:, 1:] -= fx
    out[:-1, :] += fy
    out[1:, :] -= fy
    unknown = active.copy()
    unknown[sol.start_index] = unknown[sol.goal_index] = False
    # b: the flux the start cell's V = 1 drives into each unknown neighbour (the eliminated Dirichlet column)
    start = np.zeros((ny, nx))
    start[sol.start_index] = 1.0
    b = np.zeros((ny, nx))
    b[:, :-1] += cx * start[:, 1:]
    b[:, 1:] += cx * start[:, :-1]
    b[:-1, :] += cy * start[1:, :]
    b[1:, :] += cy * start[:-1, :]
    nb = float(np.linalg.norm(b[unknown]))
    return float(np.linalg.norm(out[unknown])) / (nb if nb > 0 else 1.0)


def robustness_maps(n: int) -> dict[str, Workspace]:
    """The maps of ``benchmarks/bench_solver.py --robustness`` at n x n cells over 1 km (the same construction)."""
    grid = GridSpec.square((0.0, 0.0), 1000.0 / n, (n, n))
    rng = np.random.default_rng(3)
    clutter = np.zeros((n, n), dtype=bool)
    for _ in range(30):
        i, j = rng.integers(n // 25, n - n // 8, 2)
        clutter[i : i + rng.integers(n // 50, n // 10), j : j + rng.integers(n // 50, n // 10)] = True
    clutter[: n // 20, : n // 20] = False
    clutter[-(n // 20) :, -(n // 20) :] = False
    serpentine = np.zeros((n, n), dtype=bool)
    step, gap, width = max(n // 6, 4), max(n // 12, 2), max(n // 85, 1)
    for k, x in enumerate(range(n // 8, n - n // 12, step)):
        serpentine[:, x : x + width] = True
        rows = slice(0, gap) if k % 2 else slice(n - gap, n)
        serpentine[rows, x : x + width] = False
    demo = Workspace.from_occupancy(grid, occupancy_from_boxes(grid, DEMO_MAP_BOXES).data)
    return {"demo": demo, "clutter": Workspace(grid, clutter), "serpentine": Workspace(grid, serpentine)}


#: the drifts of the robustness table (bench_solver.ROBUSTNESS_DRIFTS)
ROBUSTNESS_DRIFTS = ("double-gyre:strength=6", "vortex:direction=cw,strength=6", "uniform:u=-6,v=-6")
#: 64 x 64 cells (15.6 m): the robustness grid at a size that solves in a tenth of a second
N = 64
MAPS = robustness_maps(N)
START, GOAL = (30.0, 30.0), (970.0, 970.0)


@pytest.mark.parametrize("walls", ["neumann", "zero-utility"])
@pytest.mark.parametrize("spec", ROBUSTNESS_DRIFTS)
@pytest.mark.parametrize("name", sorted(MAPS))
def test_residual_of_the_returned_potential_recomputed_independently(name: str, spec: str, walls: str) -> None:
    ws = MAPS[name]
    drift = make_scenario(spec, ws.grid)
    sol = solve_potential(ws, drift, START, GOAL, SolverOptions(boundary=walls))
    tol = SolverOptions().tolerance
    assert sol.converged, (sol.status, sol.residual)
    r = independent_residual(ws, drift, sol)
    assert r <= tol, (r, sol.residual, sol.options.face_rule if sol.options else None)
    # and the solver reports that residual (within rounding), not something smaller
    assert r == pytest.approx(sol.residual, rel=1e-3, abs=1e-12), (r, sol.residual)
    # the check discriminates: the same potential, off by 1e-4 of its range at the unknown cells, fails it by far
    # whatever the solver would say about it
    rng = np.random.default_rng(1)
    bad = sol.potential + 1e-4 * rng.standard_normal(sol.potential.shape)
    bad[sol.start_index], bad[sol.goal_index] = 1.0, 0.0
    assert independent_residual(ws, drift, sol, bad) > 100 * tol


@pytest.mark.parametrize("face_rule", ["cell-harmonic", "face"])
@pytest.mark.parametrize("utility", ["paper", "ground-speed"])
def test_independent_residual_per_face_rule_and_utility(face_rule: str, utility: str) -> None:
    # both conductance rules and both drift-aware utilities (the robustness grid's default solves all end with the
    # cell rule), on the clutter map in the cw vortex at the default weight 0.85, where eq. 8 and the ground-speed
    # utility (winds up to 0.4 va) are solved unchanged, without the monotone envelope the helper does not rebuild
    ws = MAPS["clutter"]
    drift = make_scenario("vortex:direction=cw,strength=6", ws.grid)
    sol = solve_potential(ws, drift, START, GOAL, SolverOptions(utility=utility, face_rule=face_rule))
    assert sol.converged and sol.options is not None and sol.options.face_rule == face_rule
    r = independent_residual(ws, drift, sol)
    assert r <= SolverOptions().tolerance and r == pytest.approx(sol.residual, rel=1e-3, abs=1e-12)
    # the residual at the conductance of V itself, not a frozen one: the harmonic potential of the same map has
    # a zero residual for Fu = 1 but not for the drift-aware Fu evaluated at it
    plain = solve_potential(ws, drift, START, GOAL, SolverOptions(utility="harmonic"))
    assert independent_residual(ws, drift, plain) < 1e-9
    assert independent_residual(ws, drift, sol, plain.potential) > 1e-3
