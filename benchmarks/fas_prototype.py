"""Scratch prototype (not product): FAS nonlinear multigrid for the drift-aware potential, issue 23's 1.5x target.

Usage::

    .venv/bin/python benchmarks/fas_prototype.py --table --sizes 256 512 --rounds 3    # the table of solver.md
    .venv/bin/python benchmarks/fas_prototype.py --table --sizes 1024 --rounds 3 --only 3 4
    .venv/bin/python benchmarks/fas_prototype.py --robust --sizes 256 [--coarse-rule all]  # Neumann robustness maps
    .venv/bin/python benchmarks/fas_prototype.py --sizes 256 --modes v fmg [--gamma 2] [--freeze] [--radius 8
        --local 8] [--adaptive 20 --fraction 0.01] [--ground 8] [--coarse-iterations 1]   # one variant, its history

The benchmark problem of ``bench_solver.py --ratio`` (demo map, double gyre, start (60, 60) m, goal (940, 940) m,
paper utility, w = 0.85, Neumann walls), the cell-harmonic face rule (the one ``face_rule="auto"`` solves it with).

FAS (full approximation scheme): on every level the same nonlinear FV operator ``N(V) = A(c(V)) V - b(c(V))`` is
re-discretised on a 2x coarser cell-centred grid (a coarse cell is in the system when any of its fine cells is,
the drift averaged, the coarse cells holding the start and the goal Dirichlet cells fixed at the restricted V so
that their correction is 0). Smoother: nonlinear (Picard) red-black Gauss-Seidel: c(V) evaluated, one red-black
sweep of A(c) V = f + b(c). Restriction of V: the mean over a block's active cells; of the residual: the block's
sum (the FV balances add up); prolongation of the correction: bilinear, renormalised over the active coarse cells.
Coarsest grid: Picard with a direct solve. Variants: V-cycles from the harmonic start, FMG (nested: solve the
coarse problem, prolong, V-cycles); optionally FAS as the start of the product's iteration (``initial=``).

Every variant is finished as the product finishes: an exact frozen-conductance solve (AMG set-up + PCG to 1e-10)
of the conductance of the FAS iterate, and the nonlinear residual of its V, so its residual is comparable to
``solve_potential``'s. CPU s (``time.process_time``), alternating with the default and the harmonic solve.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import logging  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402
from drift_forecast.maps import DEMO_MAP_BOXES, occupancy_from_boxes  # noqa: E402
from drift_forecast.scenarios import make_scenario  # noqa: E402
from hpf_common.grid import GridSpec  # noqa: E402
from hpf_common.workspace import Workspace  # noqa: E402
from hpf_planner.solver import SolverOptions, solve_potential  # noqa: E402
from hpf_planner.solver.multigrid import MultigridSolves  # noqa: E402
from hpf_planner.solver.system import FiniteVolumeSystem  # noqa: E402
from scipy.sparse.linalg import spsolve  # noqa: E402

START, GOAL = (60.0, 60.0), (940.0, 940.0)
W = 0.85
GAMMA = 1
ONLY: list[int] = []  # --table: the rows of TABLE to run (empty: all)
COARSE_RULE = "any"  # "any": a coarse cell in the system where any fine cell is; "all": where all are
GROUND = 0.0  # > 0: coarse cells holding the start or goal as unknowns tied by this conductance
COARSE_ITERATIONS = 30  # Picard iterations (direct solves) of the coarsest problem in a cycle
FREEZE = False  # the smoother's conductance evaluated once per smoothing phase, not per sweep
FLOOR = 1e-3


class Level:
    """One grid of the FAS hierarchy: masks, drift direction, Dirichlet cells (values held in V)."""

    def __init__(self, active: np.ndarray, drift: np.ndarray, dirichlet: np.ndarray) -> None:
        self.active = active
        self.dirichlet = dirichlet
        self.unk = active & ~dirichlet
        #: a coarse cell holding a fine Dirichlet cell, as an unknown tied to ``ground_ref`` by the conductance
        #: ``ground`` (``GROUND``; 0 elsewhere) instead of a Dirichlet cell whose whole block gets no correction
        self.ground = np.zeros(active.shape)
        self.ground_ref = np.zeros(active.shape)
        self.shape = active.shape
        self.open = [active[:-1, :] & active[1:, :], active[:, :-1] & active[:, 1:]]  # faces along y, x
        sp_ = np.sqrt(drift[0] ** 2 + drift[1] ** 2)
        ok = sp_ > 1e-12 * max(float(sp_.max()), 1e-300)
        self.unit = np.where(ok, drift / np.where(ok, sp_, 1.0), 0.0)  # (x, y) components
        par = np.add.outer(np.arange(self.shape[0]), np.arange(self.shape[1])) % 2
        self.colour = [self.unk & (par == 0), self.unk & (par == 1)]
        self.sweeps = 0
        self.fu_evals = 0

    def conductance(self, V: np.ndarray) -> list[np.ndarray]:
        """Face conductances (y faces, x faces) of the cell-harmonic rule, 0 at closed faces."""
        self.fu_evals += 1
        g = []
        for ax in (1, 0):  # world x = array axis 1, y = axis 0
            d = np.diff(V, axis=ax) * 0.5 * self.open[ax]
            s = np.zeros(self.shape)
            if ax == 0:
                s[1:, :] += d
                s[:-1, :] += d
            else:
                s[:, 1:] += d
                s[:, :-1] += d
            g.append(s)
        gn = np.sqrt(g[0] ** 2 + g[1] ** 2)
        dot = g[0] * self.unit[0] + g[1] * self.unit[1]
        ok = gn > 1e-12 * max(float(gn.max()), 1e-300)
        cos = np.clip(np.where(ok, dot / np.where(ok, gn, 1.0), 0.0), -1.0, 1.0)
        inv = 1.0 / np.maximum(1.0 - W * cos, FLOOR)
        cy = np.where(self.open[0], 2.0 / (inv[:-1, :] + inv[1:, :]), 0.0)
        cx = np.where(self.open[1], 2.0 / (inv[:, :-1] + inv[:, 1:]), 0.0)
        return [cy, cx]

    @staticmethod
    def sums(c: list[np.ndarray], V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(sum_f c_f V_nb, sum_f c_f) at every cell."""
        cy, cx = c
        S = np.zeros(V.shape)
        D = np.zeros(V.shape)
        S[1:, :] += cy * V[:-1, :]
        S[:-1, :] += cy * V[1:, :]
        S[:, 1:] += cx * V[:, :-1]
        S[:, :-1] += cx * V[:, 1:]
        D[1:, :] += cy
        D[:-1, :] += cy
        D[:, 1:] += cx
        D[:, :-1] += cx
        return S, D

    def operator(self, V: np.ndarray, c: list[np.ndarray] | None = None) -> np.ndarray:
        """N(V) = sum_f c_f (V_i - V_nb) at the unknowns (0 elsewhere): A x - b of the product's system."""
        c = self.conductance(V) if c is None else c
        S, D = self.sums(c, V)
        return np.where(self.unk, D * V - S + self.ground * (V - self.ground_ref), 0.0)

    def smooth(self, V: np.ndarray, f: np.ndarray, sweeps: int, where: np.ndarray | None = None,
               c0: list[np.ndarray] | None = None) -> None:
        """Nonlinear (Picard) red-black Gauss-Seidel: c(V) per sweep, one red-black sweep of N_c(V) = f.

        ``where``: only those cells (a local relaxation; not counted as sweeps of the level)."""
        c = c0 if c0 is not None else (self.conductance(V) if FREEZE else None)
        if where is not None and FREEZE:
            self.fu_evals -= 1
        for _ in range(sweeps):
            if not FREEZE:
                c = self.conductance(V)
                if where is not None:
                    self.fu_evals -= 1
            assert c is not None
            for m in self.colour:
                mm = m if where is None else (m & where)
                S, D = self.sums(c, V)
                S += self.ground * self.ground_ref
                D += self.ground
                V[mm] = ((f + S)[mm]) / D[mm]
            if where is None:
                self.sweeps += 1

    def matrix(self, c: list[np.ndarray]) -> tuple[sp.csr_matrix, np.ndarray]:
        """A(c) on the unknowns and the index grid (-1: not an unknown)."""
        idx = np.full(self.shape, -1)
        idx[self.unk] = np.arange(int(self.unk.sum()))
        rows, cols, vals = [], [], []
        S_, D = self.sums(c, np.zeros(self.shape))
        u = idx[self.unk]
        rows.append(u)
        cols.append(u)
        vals.append((D + self.ground)[self.unk])
        cy, cx = c
        for a, b_, cc in ((idx[:-1, :], idx[1:, :], cy), (idx[:, :-1], idx[:, 1:], cx)):
            m = (a >= 0) & (b_ >= 0) & (cc > 0)
            rows += [a[m], b_[m]]
            cols += [b_[m], a[m]]
            vals += [-cc[m], -cc[m]]
        n = int(self.unk.sum())
        A = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
        return A, idx

    def solve(self, V: np.ndarray, f: np.ndarray, iterations: int = 30, tol: float = 1e-10) -> None:
        """The coarsest level: Picard with a direct solve of N_c(V) = f (Dirichlet values from V)."""
        for _ in range(iterations):
            c = self.conductance(V)
            A, idx = self.matrix(c)
            S, D = self.sums(c, np.where(self.unk, 0.0, V))  # the Dirichlet neighbours' part
            rhs = (f + S + self.ground * self.ground_ref)[self.unk]
            x = spsolve(A.tocsc(), rhs)
            change = float(np.abs(x - V[self.unk]).max())
            V[self.unk] = x
            if change < tol:
                break


def coarsen(level: Level, drift: np.ndarray) -> tuple[Level, np.ndarray]:
    """The 2x coarser level (a coarse cell active where any of its fine cells is) and its drift."""
    ny, nx = level.shape
    act = level.active.reshape(ny // 2, 2, nx // 2, 2)
    a_c = act.any(axis=(1, 3))
    dir_c0 = level.dirichlet.reshape(ny // 2, 2, nx // 2, 2).any(axis=(1, 3)) | (
        (level.ground > 0).reshape(ny // 2, 2, nx // 2, 2).any(axis=(1, 3)))
    if COARSE_RULE == "all":  # a coarse cell in the system only where all its fine cells are (thin walls kept)
        from scipy import ndimage

        a_c = act.all(axis=(1, 3)) | dir_c0
        labels, _ = ndimage.label(a_c)
        keep = np.unique(labels[dir_c0 & (labels > 0)])
        a_c = np.isin(labels, keep[keep > 0])
    cnt = np.maximum(act.sum(axis=(1, 3)), 1)
    d_c = (drift * level.active).reshape(2, ny // 2, 2, nx // 2, 2).sum(axis=(2, 4)) / cnt
    dir_c = level.dirichlet.reshape(ny // 2, 2, nx // 2, 2).any(axis=(1, 3))
    if GROUND > 0:
        tied = dir_c | (level.ground > 0).reshape(ny // 2, 2, nx // 2, 2).any(axis=(1, 3))
        out = Level(a_c, d_c, np.zeros_like(dir_c))
        out.ground[tied] = GROUND
        return out, d_c
    return Level(a_c, d_c, dir_c), d_c


def restrict_v(fine: Level, V: np.ndarray) -> np.ndarray:
    ny, nx = fine.shape
    act = fine.active.reshape(ny // 2, 2, nx // 2, 2)
    s = (V * fine.active).reshape(ny // 2, 2, nx // 2, 2).sum(axis=(1, 3))
    return np.where(act.any(axis=(1, 3)), s / np.maximum(act.sum(axis=(1, 3)), 1), 1.0)


def restrict_r(fine: Level, r: np.ndarray) -> np.ndarray:
    ny, nx = fine.shape
    return (r * fine.unk).reshape(ny // 2, 2, nx // 2, 2).sum(axis=(1, 3))


def prolong(coarse: Level, e: np.ndarray, fine_shape: tuple[int, int]) -> np.ndarray:
    """Bilinear (9/16, 3/16, 3/16, 1/16) prolongation of a cell-centred correction, renormalised over the coarse
    unknowns (the others: no correction)."""
    m = coarse.unk.astype(np.float64)

    def bil(z: np.ndarray) -> np.ndarray:
        zp = np.pad(z, 1, mode="constant")
        out = np.zeros(fine_shape)
        for oy in (0, 1):
            for ox in (0, 1):
                sy = -1 if oy == 0 else 1
                sx = -1 if ox == 0 else 1
                c0 = zp[1:-1, 1:-1]
                cy = zp[1 + sy : zp.shape[0] - 1 + sy, 1:-1]
                cx = zp[1:-1, 1 + sx : zp.shape[1] - 1 + sx]
                cxy = zp[1 + sy : zp.shape[0] - 1 + sy, 1 + sx : zp.shape[1] - 1 + sx]
                out[oy::2, ox::2] = (9 * c0 + 3 * cy + 3 * cx + cxy) / 16.0
        return out

    num = bil(e * m)
    den = bil(m)
    pc = np.kron(e * m, np.ones((2, 2)))
    return np.where(den > 1e-12, num / np.where(den > 1e-12, den, 1.0), pc)


class Patch:
    """A window of a level around a singular cell (start, goal): local nonlinear Gauss-Seidel sweeps there only.

    The window's cells beyond ``radius`` (two rings: the Fu of the first ring needs V of the second) are held fixed.
    """

    def __init__(self, lv: Level, drift: np.ndarray, centre: tuple[int, int], radius: int) -> None:
        cy, cx = centre
        ny, nx = lv.shape
        self.win = (slice(max(cy - radius - 2, 0), min(cy + radius + 3, ny)),
                    slice(max(cx - radius - 2, 0), min(cx + radius + 3, nx)))
        fixed = np.ones(lv.shape, dtype=bool)
        fixed[max(cy - radius, 0) : cy + radius + 1, max(cx - radius, 0) : cx + radius + 1] = False
        self.level = Level(lv.active[self.win], drift[(slice(None), *self.win)], (lv.dirichlet | fixed)[self.win])
        self.parent = lv

    def smooth(self, V: np.ndarray, f: np.ndarray, sweeps: int) -> None:
        self.level.ground = self.parent.ground[self.win]
        self.level.ground_ref = self.parent.ground_ref[self.win]
        sub = V[self.win].copy()
        self.level.smooth(sub, f[self.win], sweeps)
        V[self.win] = sub


class FAS:
    def __init__(self, fine: Level, drift: np.ndarray, coarsest: int = 32, pre: int = 2, post: int = 2,
                 singular: tuple[tuple[int, int], ...] = (), radius: int = 0, local: int = 0) -> None:
        self.levels = [fine]
        drifts = [drift]
        d = drift
        while self.levels[-1].shape[0] > coarsest and self.levels[-1].shape[0] % 2 == 0:
            lv, d = coarsen(self.levels[-1], d)
            self.levels.append(lv)
            drifts.append(d)
        self.pre, self.post = pre, post
        self.local = local
        self.gamma = 1  # 1: V-cycle, 2: W-cycle
        self.adaptive = 0  # local sweeps on the highest-residual cells of the fine level after a cycle
        self.fraction = 0.01
        self.local_cells = 0
        self.patches: list[list[Patch]] = []
        for k, lv in enumerate(self.levels):
            f = fine.shape[0] // lv.shape[0]
            self.patches.append([Patch(lv, drifts[k], (cy // f, cx // f), radius) for cy, cx in singular]
                                if local and radius else [])

    def cycle(self, k: int, V: np.ndarray, f: np.ndarray, c0: list[np.ndarray] | None = None) -> None:
        lv = self.levels[k]
        if k == len(self.levels) - 1:
            lv.solve(V, f, iterations=COARSE_ITERATIONS)
            return
        lv.smooth(V, f, self.pre, c0=c0 if FREEZE else None)
        for p in self.patches[k]:
            p.smooth(V, f, self.local)
        r = f - lv.operator(V)
        co = self.levels[k + 1]
        VH0 = restrict_v(lv, V)
        co.ground_ref = VH0 * (co.ground > 0)
        VH = VH0.copy()
        fH = co.operator(VH0) + restrict_r(lv, r)
        for _ in range(self.gamma if k + 1 < len(self.levels) - 1 else 1):
            self.cycle(k + 1, VH, fH)
        V += np.where(lv.unk, prolong(co, VH - VH0, lv.shape), 0.0)
        lv.smooth(V, f, self.post)
        for p in self.patches[k]:
            p.smooth(V, f, self.local)
        if k == 0 and self.adaptive:
            from scipy import ndimage
            r2 = (f - lv.operator(V)) ** 2
            thr = np.quantile(r2[lv.unk], 1.0 - self.fraction)
            mask = ndimage.binary_dilation(r2 >= thr, iterations=2) & lv.unk
            self.local_cells += int(mask.sum()) * self.adaptive
            lv.smooth(V, f, self.adaptive, where=mask)

    def fmg(self, V_dir: list[np.ndarray], cycles: int = 1) -> np.ndarray:
        """Full multigrid: solve the coarsest problem, prolong (bilinear) and ``cycles`` V-cycles per level."""
        L = len(self.levels)
        V = V_dir[L - 1].copy()
        self.levels[-1].solve(V, np.zeros(V.shape))
        for k in range(L - 2, -1, -1):
            lv, co = self.levels[k], self.levels[k + 1]
            Vf = V_dir[k].copy()
            # prolong the coarse solution itself (renormalised bilinear on its unknowns), keep Dirichlet values
            Vf[lv.unk] = prolong(co, V, lv.shape)[lv.unk]
            V = Vf
            for _ in range(cycles):
                self.cycle(k, V, np.zeros(V.shape))
        return V


def workspace(n: int) -> Workspace:
    grid = GridSpec.square((0.0, 0.0), 1000.0 / n, (n, n))
    occ = occupancy_from_boxes(grid, DEMO_MAP_BOXES)
    return Workspace.from_occupancy(grid, occ.data)


class _Steps(logging.Handler):
    """The CG step count from the solver's log line."""

    def __init__(self) -> None:
        super().__init__()
        self.steps = 0

    def emit(self, record: logging.LogRecord) -> None:
        if record.args and "CG steps" in record.msg:
            self.steps += int(record.args[3])  # type: ignore[index]


def rhs_norm(lv: Level, c: list[np.ndarray], start: tuple[int, int]) -> float:
    """||b(c)||: the conductances of the start cell's faces to unknowns."""
    sy, sx = start
    cy, cx = c
    terms = []
    if sy > 0 and lv.unk[sy - 1, sx]:
        terms.append(cy[sy - 1, sx])
    if sy + 1 < lv.shape[0] and lv.unk[sy + 1, sx]:
        terms.append(cy[sy, sx])
    if sx > 0 and lv.unk[sy, sx - 1]:
        terms.append(cx[sy, sx - 1])
    if sx + 1 < lv.shape[1] and lv.unk[sy, sx + 1]:
        terms.append(cx[sy, sx])
    return float(np.linalg.norm(terms))


def product_residual(system: FiniteVolumeSystem, x: np.ndarray) -> float:
    A, b = system.assemble(system.conductance_of(x, W))
    return float(np.linalg.norm(b - A @ x) / np.linalg.norm(b))


def finish(system: FiniteVolumeSystem, x0: np.ndarray) -> tuple[np.ndarray, float, int]:
    """The product's finish: an exact frozen-conductance solve for c(x0) (AMG set-up + PCG), its residual."""
    c = system.conductance_of(x0, W)
    A, b = system.assemble(c)
    inner = MultigridSolves(A, c, system.n_red)
    x = inner.solve(A, b, x0, 1e-10, 1000)
    return x, product_residual(system, x), inner.cg_steps


def run_fas(ws: Workspace, drift_t: object, mode: str, cycles: int, pre: int, post: int,
            tol: float, radius: int = 0, local: int = 0, adaptive: int = 0,
            fraction: float = 0.01, coarsest: int = 16) -> dict[str, object]:
    s_idx = ws.require_free("start", START)
    g_idx = ws.require_free("goal", GOAL)
    opts = SolverOptions(face_rule="cell-harmonic")
    system = FiniteVolumeSystem(ws, s_idx, g_idx, opts, np.asarray(drift_t.components))  # type: ignore[attr-defined]
    dirichlet = np.zeros(ws.grid.shape, dtype=bool)
    dirichlet[s_idx] = dirichlet[g_idx] = True
    drift = np.asarray(drift_t.components)  # type: ignore[attr-defined]
    fine = Level(system.active.copy(), drift, dirichlet)
    fas = FAS(fine, drift, coarsest=coarsest, pre=pre, post=post, singular=(s_idx, g_idx), radius=radius,
              local=local)
    fas.adaptive, fas.fraction = adaptive, fraction
    fas.gamma = GAMMA
    # Dirichlet values on every level: 1 at the start's cell, 0 at the goal's (the V of a Dirichlet coarse cell is
    # the restricted V in a cycle; here, for FMG, the values themselves)
    V_dir = []
    for lv in fas.levels:
        v = np.where(lv.active, 0.5, 1.0)
        sy, sx = s_idx
        gy, gx = g_idx
        f = ws.grid.shape[0] // lv.shape[0]
        v[sy // f, sx // f] = 1.0
        v[gy // f, gx // f] = 0.0
        V_dir.append(v)
    history: list[float] = []
    if mode == "fmg-picard":  # FMG (one cycle a level) as the start of the product's iteration
        V = fas.fmg(V_dir, cycles=1)
        history.append(product_residual(system, system.unknowns_of(V)))
        sol = solve_potential(ws, drift_t, START, GOAL, initial=V)  # type: ignore[arg-type]
        return {"history": history + list(sol.residual_history), "r_fas": history[0], "r_final": sol.residual,
                "pcg": -1, "sweeps": fine.sweeps, "local_cells": 0, "fu": fine.fu_evals, "levels": len(fas.levels),
                "x": system.unknowns_of(sol.potential), "system": system, "updates": sol.iterations}
    if mode == "fmg":
        V = fas.fmg(V_dir, cycles=1)
        history.append(product_residual(system, system.unknowns_of(V)))
    else:
        # the harmonic start to 1e-2, as the product's (a direct solve here: its cost is not counted separately)
        V = system.full(np.full(system.n, 0.5))
    zero = np.zeros(V.shape)
    t0 = time.process_time()
    for _ in range(cycles):
        # the stopping test on the grid (its conductance reused by the next pre-smoothing): ||N(V)|| / ||b||
        c = fine.conductance(V)
        r = float(np.linalg.norm(fine.operator(V, c))) / rhs_norm(fine, c, s_idx)
        history.append(r)
        if r <= tol:
            break
        fas.cycle(0, V, zero, c0=c)
    t_fas = time.process_time() - t0
    x0 = system.unknowns_of(V)
    r_fas = product_residual(system, x0)
    t0 = time.process_time()
    x, r_fin, steps = finish(system, x0)
    t_finish = time.process_time() - t0
    return {"history": history, "r_fas": r_fas, "r_final": r_fin, "pcg": steps, "t_fas": t_fas, "t_finish": t_finish,
            "sweeps": fine.sweeps, "local_cells": fas.local_cells, "fu": fine.fu_evals, "levels": len(fas.levels),
            "x": x, "system": system}


def system_cells(out: dict[str, object]) -> int:
    return int(out["system"].n)  # type: ignore[attr-defined]


#: ``--table``: (label, mode, settings) of the variants measured side by side with the default and harmonic solves
TABLE = (
    ("FAS V(2,2) from V = 0.5, Picard smoother", "v", {}),
    ("FAS FMG + V(2,2), start/goal patches (r 8, 8 sweeps)", "fmg", {"radius": 8, "local": 8}),
    ("the same + 20 local sweeps on the top-1 % residual cells", "fmg", {"radius": 8, "local": 8, "adaptive": 20}),
    ("FAS FMG + W(2,2), frozen smoother c, coarsest 32^2", "fmg",
     {"gamma": 2, "freeze": True, "coarsest": 32, "coarse_iterations": 1}),
    ("FMG (one V-cycle a level) as the start of the product's iteration", "fmg-picard", {"radius": 8, "local": 8}),
)


def table(sizes: list[int], rounds: int, cycles: int, tol: float) -> None:
    """The variants of TABLE against the default and the harmonic solve, interleaved rounds, CPU s medians."""
    global GAMMA, FREEZE, COARSE_ITERATIONS
    log = logging.getLogger("hpf_planner.solver.loop")
    log.setLevel(logging.INFO)
    handler = _Steps()
    log.addHandler(handler)
    print("| n | method | updates / cycles | PCG steps | fine sweeps, fine Fu | CPU s | / harmonic (median, min-max)"
          " | final residual | max abs(V - V_default) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for n in sizes:
        ws = workspace(n)
        drift = make_scenario("double-gyre:strength=6", ws.grid)
        times: dict[str, list[float]] = {}
        rows: dict[str, str] = {}
        for r in range(rounds):
            handler.steps = 0
            c0 = time.process_time()
            solve_potential(ws, drift, START, GOAL, SolverOptions(utility="harmonic"))
            c1 = time.process_time()
            t_h = c1 - c0
            times.setdefault("harmonic", []).append(t_h)
            rows["harmonic"] = f"| {n} | harmonic (AMG set-up + PCG to 1e-10) | - | {handler.steps} | - |"
            handler.steps = 0
            c0 = time.process_time()
            ref = solve_potential(ws, drift, START, GOAL)
            c1 = time.process_time()
            times.setdefault("default", []).append((c1 - c0) / t_h)
            rows["default"] = (f"| {n} | default (Picard/Anderson) | {ref.iterations} | {handler.steps} | - |"
                               f" {c1 - c0:.3f} |", f" {ref.residual:.1e} | 0 |")  # type: ignore[assignment]
            chosen = [TABLE[k] for k in ONLY] if ONLY else list(TABLE)
            order = chosen[r % len(chosen):] + chosen[: r % len(chosen)]
            for label, mode, cfg in order:
                GAMMA = int(cfg.get("gamma", 1))  # type: ignore[call-overload]
                FREEZE = bool(cfg.get("freeze", False))
                COARSE_ITERATIONS = int(cfg.get("coarse_iterations", 30))  # type: ignore[call-overload]
                handler.steps = 0
                c0 = time.process_time()
                out = run_fas(ws, drift, mode, cycles, 2, 2, tol, int(cfg.get("radius", 0)),  # type: ignore[call-overload]
                              int(cfg.get("local", 0)), int(cfg.get("adaptive", 0)),  # type: ignore[call-overload]
                              coarsest=int(cfg.get("coarsest", 16)))  # type: ignore[call-overload]
                c1 = time.process_time()
                times.setdefault(label, []).append((c1 - c0) / t_h)
                sysm = out["system"]
                dv = float(np.abs(sysm.full(out["x"]) - ref.potential)[sysm.active].max())  # type: ignore[union-attr]
                if "updates" in out:
                    its, steps = f"FMG + {out['updates']} updates", str(handler.steps)
                else:
                    its, steps = f"{len(out['history']) - 1} cycles", f"{out['pcg']} (the finish)"  # type: ignore[arg-type]
                rows[label] = (f"| {n} | {label} | {its} | {steps} | {out['sweeps']}, {out['fu']} | {c1 - c0:.3f} |",
                               f" {out['r_final']:.1e} | {dv:.1e} |")  # type: ignore[assignment]
        t_harm = float(np.median(times["harmonic"]))
        print(rows["harmonic"] + f" {t_harm:.3f} | 1 | - | - |")
        for key in ["default"] + [t[0] for t in TABLE if t[0] in rows]:
            q = np.asarray(times[key])
            head, tail = rows[key]
            print(f"{head} {np.median(q):.2f} ({q.min():.2f}-{q.max():.2f}) |{tail}", flush=True)


def robust(n: int, cycles: int, tol: float, rule: str = "any") -> None:
    """The W-cycle variant of TABLE on the Neumann half of ``bench_solver.py --robustness`` (this prototype has no
    eq. 11 walls): converged (final residual <= 1e-6) or not, cycles, against the default solve's updates."""
    import importlib.util
    import pathlib

    global START, GOAL, GAMMA, FREEZE, COARSE_ITERATIONS, COARSE_RULE
    COARSE_RULE = rule
    spec = importlib.util.spec_from_file_location("bench_solver", pathlib.Path(__file__).with_name("bench_solver.py"))
    bench = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(bench)  # type: ignore[union-attr]
    START, GOAL = (30.0, 30.0), (970.0, 970.0)
    GAMMA, FREEZE, COARSE_ITERATIONS = 2, True, 1
    print("| map | drift | default: status, updates, CPU s | FAS W: cycles, final residual, CPU s |"
          " FMG start + product: status, updates, CPU s |")
    print("|---|---|---|---|---|")
    ok = ok_start = 0
    for name, ws in bench.robustness_maps(n).items():
        for dspec in bench.ROBUSTNESS_DRIFTS:
            drift = make_scenario(dspec, ws.grid)
            c0 = time.process_time()
            ref = solve_potential(ws, drift, START, GOAL)
            c1 = time.process_time()
            out = run_fas(ws, drift, "fmg", cycles, 2, 2, tol, coarsest=32)
            c2 = time.process_time()
            conv = float(out["r_final"]) <= 1e-6  # type: ignore[arg-type]
            ok += conv
            GAMMA, FREEZE, COARSE_ITERATIONS = 1, False, 30
            c3 = time.process_time()
            started = run_fas(ws, drift, "fmg-picard", cycles, 2, 2, tol, 8, 8)
            c4 = time.process_time()
            GAMMA, FREEZE, COARSE_ITERATIONS = 2, True, 1
            conv_s = float(started["r_final"]) <= 1e-6  # type: ignore[arg-type]
            ok_start += conv_s
            print(f"| {name} | {dspec} | {ref.status}, {ref.iterations}, {c1 - c0:.2f} |"
                  f" {len(out['history']) - 1}, {out['r_final']:.1e}{'' if conv else ' (not converged)'},"  # type: ignore[arg-type]
                  f" {c2 - c1:.2f} | {'converged' if conv_s else 'not converged'}, {started['updates']},"
                  f" {c4 - c3:.2f} |", flush=True)
    print(f"FAS W converged: {ok} of 9; the FMG start + product: {ok_start} of 9")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[128, 256])
    ap.add_argument("--cycles", type=int, default=12)
    ap.add_argument("--pre", type=int, default=2)
    ap.add_argument("--post", type=int, default=2)
    ap.add_argument("--tol", type=float, default=1.5e-6)
    ap.add_argument("--modes", nargs="+", default=["v", "fmg"])
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--radius", type=int, default=0, help="local sweeps around the start and goal: window radius")
    ap.add_argument("--local", type=int, default=0, help="local sweeps around the start and goal: sweeps")
    ap.add_argument("--adaptive", type=int, default=0, help="local sweeps on the top --fraction residual cells")
    ap.add_argument("--fraction", type=float, default=0.01)
    ap.add_argument("--ground", type=float, default=0.0, help="> 0: coarse start/goal cells tied, not Dirichlet")
    ap.add_argument("--coarse-iterations", type=int, default=30, help="Picard steps of the coarsest solve in a cycle")
    ap.add_argument("--freeze", action="store_true", help="one conductance per smoothing phase, not per sweep")
    ap.add_argument("--gamma", type=int, default=1, help="1: V-cycles, 2: W-cycles")
    ap.add_argument("--coarse-rule", choices=("any", "all"), default="any",
                    help="--robust: a coarse cell in the system where any / all of its fine cells are")
    ap.add_argument("--robust", action="store_true", help="instead: the W variant on the Neumann robustness maps")
    ap.add_argument("--only", type=int, nargs="*", default=[], help="--table: these rows of TABLE only")
    ap.add_argument("--table", action="store_true", help="instead: the variants of TABLE side by side, --rounds")
    args = ap.parse_args()
    if args.robust:
        robust(args.sizes[0], max(args.cycles, 30), args.tol, args.coarse_rule)
        return
    if args.table:
        ONLY[:] = args.only
        table(args.sizes, args.rounds, max(args.cycles, 20), args.tol)
        return
    global GAMMA, FREEZE, GROUND, COARSE_ITERATIONS
    COARSE_ITERATIONS = args.coarse_iterations
    GROUND = args.ground
    GAMMA = args.gamma
    FREEZE = args.freeze
    log = logging.getLogger("hpf_planner.solver.loop")
    log.setLevel(logging.INFO)
    handler = _Steps()
    log.addHandler(handler)
    for n in args.sizes:
        ws = workspace(n)
        drift = make_scenario("double-gyre:strength=6", ws.grid)
        rows: dict[str, list[float]] = {}
        info: dict[str, str] = {}
        for _ in range(args.rounds):
            handler.steps = 0
            c0 = time.process_time()
            ref = solve_potential(ws, drift, START, GOAL)
            c1 = time.process_time()
            solve_potential(ws, drift, START, GOAL, SolverOptions(utility="harmonic"))
            c2 = time.process_time()
            rows.setdefault("default", []).append(c1 - c0)
            rows.setdefault("harmonic", []).append(c2 - c1)
            info["default"] = (f"{ref.iterations} updates, {handler.steps - 0} PCG steps (with the harmonic solve's),"
                               f" r = {ref.residual:.1e}, rule {ref.options.face_rule}")
            for mode in args.modes:
                c0 = time.process_time()
                out = run_fas(ws, drift, mode, args.cycles, args.pre, args.post, args.tol, args.radius, args.local,
                              args.adaptive, args.fraction)
                c1 = time.process_time()
                rows.setdefault(mode, []).append(c1 - c0)
                hist = " ".join(f"{h:.1e}" for h in out["history"])  # type: ignore[union-attr]
                sysm = out["system"]
                dv = float(np.abs(sysm.full(out["x"]) - ref.potential)[sysm.active].max())  # type: ignore[union-attr]
                lead = (f"FMG + {out['updates']} product updates," if "updates" in out
                        else f"{len(out['history']) - 1} cycles,")
                lead += f" (FAS {out.get('t_fas', 0):.3f} s, finish {out.get('t_finish', 0):.3f} s)"
                info[mode] = (f"{lead} {out['sweeps']} fine sweeps, {out['fu']} fine Fu,"  # type: ignore[arg-type]
                              f" {out['levels']} levels,"
                              f" {out['local_cells'] / max(system_cells(out), 1):.2f} sweep-equiv local,"  # type: ignore[operator]
                              f" r_fas {out['r_fas']:.1e}, finish {out['pcg']} PCG ->"
                              f" r {out['r_final']:.1e}, max |V - V_default| {dv:.1e}; history {hist}")
        h = float(np.median(rows["harmonic"]))
        for name, t in rows.items():
            med = float(np.median(t))
            print(f"n={n} {name:9s} CPU {med:.3f} s  ratio {med / h:.2f}  {info.get(name, '')}", flush=True)


if __name__ == "__main__":
    main()
