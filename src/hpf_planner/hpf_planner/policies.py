"""One navigation policy per drift template (paper section IV, step 1), solved concurrently.

Each template Psi_i gets its own potential V_i (eq. 10/11), the guidance ``-grad V_i``
and the cost-to-go map U_i (:mod:`hpf_planner.cost_to_go`; solved in this process it is computed when first
read, :class:`LazyCostToGo`: a plan with one template reads none). The solves are
independent, so :class:`PolicySolver` runs them in a persistent process pool (one
worker per template up to the available cores; in-process for a single template or
``max_workers=1``) and warm-starts each from the previous potential of the same
template index when the grid, obstacles and goal are unchanged.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import hashlib
import logging
import math
import multiprocessing as mp
import os
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from hpf_common.guidance import GuidanceField
from hpf_common.template import DriftTemplate
from hpf_common.timeline import Forecast
from hpf_common.workspace import Workspace

from .cost_to_go import CostToGo, cost_to_go
from .navigation import guidance_field
from .plan_mode import solve_potential
from .solver import PotentialSolution, SolverOptions

__all__ = [
    "Policy",
    "LazyCostToGo",
    "PolicySolver",
    "PolicyCancelled",
    "solve_policy",
    "TemplateStore",
    "check_coverage",
    "MAX_TEMPLATES",
]

#: Warm-start from the previous potential of a template index only when the drift changed by at most
#: this fraction of its largest component (a forecast update), not for an unrelated field.
WARM_START_MAX_CHANGE = 0.5
#: Templates kept at once (the depth of the latched ``drift/templates`` topic).
MAX_TEMPLATES = 32
#: Per-window policies (optimal mode) kept for re-plans.
TARGET_CACHE = 64

_LOG = logging.getLogger(__name__)

class LazyCostToGo:
    """A policy's cost-to-go map U_i, computed when it is first read (then kept).

    Reads are those of the :class:`~hpf_planner.cost_to_go.CostToGo` that ``make()`` returns (``cost_at``, the
    arrays, ``seconds``, ...). A plan with one template reads no cost map: its start policy's path is traced instead
    (:func:`hpf_planner.breakaway.start_policy`), so the map costs nothing unless plan.json or a later step asks.
    Pickling computes it and sends the map itself (a worker's policy, a cache).
    """

    def __init__(self, make: Callable[[], CostToGo]) -> None:
        self._make: Callable[[], CostToGo] | None = make
        self._value: CostToGo | None = None
        self._lock = threading.Lock()

    @property
    def computed(self) -> bool:
        """Whether the map has been computed."""
        return self._value is not None

    def value(self) -> CostToGo:
        """The map (computed now if it was not)."""
        with self._lock:
            if self._value is None:
                assert self._make is not None
                self._value, self._make = self._make(), None
            return self._value

    def cost_at(self, points: np.ndarray) -> np.ndarray:
        """:meth:`CostToGo.cost_at` of the map."""
        return self.value().cost_at(points)

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self.value(), name)

    def __reduce__(self) -> tuple[Any, ...]:
        return (_itself, (self.value(),))


def _itself(value: Any) -> Any:
    return value


# worker-side shared generation counter (set by the pool initializer)
_GENERATION: Any = None


class PolicyCancelled(RuntimeError):
    """A newer request superseded the solve."""


@dataclass(frozen=True, eq=False)
class Policy:
    """Navigation policy i: potential, guidance and cost-to-go for template i.

    Attributes
    ----------
    index : int
        Position of the template in time order.
    template : DriftTemplate
        Psi_i (valid from ``template.valid_from_s``, T_i).
    solution : PotentialSolution
        V_i with the solver's numbers (converged, iterations, residual, seconds).
    field : GuidanceField
        Unit ``-grad V_i``.
    cost : CostToGo or LazyCostToGo
        U_i and the travel time to the target along the policy (solved in this process: computed when first read).
    seconds : float
        Solve + guidance (+ cost-to-go unless it is lazy) wall time.
    """

    index: int
    template: DriftTemplate
    solution: PotentialSolution
    field: GuidanceField
    cost: CostToGo | LazyCostToGo
    seconds: float

    @property
    def valid_from_s(self) -> float:
        """T_i; a template without a time holds from the start (-inf)."""
        t = self.template.valid_from_s
        return -math.inf if t is None else float(t)


def check_coverage(template: DriftTemplate, grid: Any) -> None:
    """``ValueError`` unless the template's extent covers every cell centre of the planning ``grid``.

    Only the horizontal extent is compared for a 2-D template on a 3-D grid.
    """
    tg = template.grid
    k = min(tg.ndim, grid.ndim)
    half = 0.5 * np.asarray(grid.spacing_m[:k])
    lo = np.asarray(grid.origin[:k]) + half
    hi = np.asarray(grid.upper[:k]) - half
    tlo, thi = np.asarray(tg.origin[:k]), np.asarray(tg.upper[:k])
    tol = 1e-6 * np.maximum(1.0, np.abs(hi))
    if np.any(lo < tlo - tol) or np.any(hi > thi + tol):
        raise ValueError(
            f"drift template '{template.name}' covers {tlo.tolist()}..{thi.tolist()} m, the map needs"
            f" {lo.tolist()}..{hi.tolist()} m"
        )


class TemplateStore:
    """The forecast as received: a message with the same stamp replaces the template (a :class:`Forecast`).

    Keeps at most ``MAX_TEMPLATES`` (the newest by stamp); ``version`` counts changes.
    """

    def __init__(self) -> None:
        self.forecast = Forecast()
        self.version = 0

    def put(self, template: DriftTemplate) -> bool:
        """Store (or replace); returns True when this is a new stamp."""
        new = all(t.valid_from_s != template.valid_from_s for t in self.forecast)
        self.forecast = self.forecast.with_template(template).keep_latest(MAX_TEMPLATES)
        self.version += 1
        return new

    def templates(self) -> list[DriftTemplate]:
        """In time order."""
        return list(self.forecast)

    def __len__(self) -> int:
        return len(self.forecast)


def solve_policy(
    ws: Workspace,
    template: DriftTemplate,
    index: int,
    start: np.ndarray,
    goal: np.ndarray,
    options: SolverOptions,
    *,
    initial: np.ndarray | None = None,
    target_radius_m: float | None = None,
    airspeed_mps: float | None = None,
    cancel: Callable[[], bool] | None = None,
    lazy_cost: bool = False,
) -> Policy:
    """Solve V_i (eq. 10/11), its guidance and U_i for one template (section IV, steps 1 and 4).

    ``lazy_cost``: U_i is a :class:`LazyCostToGo`, computed when first read (the same map).
    """
    t0 = time.perf_counter()
    drift = template.on_grid(ws.grid)
    solution = solve_potential(ws, drift, start, goal, options, initial=initial, cancel=cancel)
    if initial is not None and solution.status == "max-iterations":
        # a warm start skips the solver's drift-weight continuation; from a poor guess that can stall
        _LOG.info("policy %d: warm start did not converge (residual %.3g), solving cold", index, solution.residual)
        cold = solve_potential(ws, drift, start, goal, options, cancel=cancel)
        if cold.status == "cancelled" or cold.residual <= solution.residual:
            solution = cold
    if solution.status == "cancelled":
        raise PolicyCancelled(f"policy {index} cancelled")
    field = guidance_field(ws, solution, valid_from_s=template.valid_from_s, template_index=index)
    goal_pt = np.array(goal, dtype=np.float64)

    def make_cost() -> CostToGo:
        cost = cost_to_go(ws, field, drift, goal_pt, target_radius_m=target_radius_m,
                          airspeed_mps=airspeed_mps if airspeed_mps is not None or options.utility != "time-optimal"
                          else options.airspeed_mps)
        if options.utility == "time-optimal" and cost.time_s is not None:
            # the mode minimises flight time: its cost-to-go (what breakaway compares) is the time, s
            cost = dataclasses.replace(cost, cost=cost.time_s)
        return cost

    return Policy(index, template, solution, field, LazyCostToGo(make_cost) if lazy_cost else make_cost(),
                  time.perf_counter() - t0)


def _init_worker(generation: Any) -> None:
    global _GENERATION
    _GENERATION = generation


def _solve_in_worker(generation: int, args: tuple, kwargs: dict) -> Policy:
    shared = _GENERATION

    def cancelled() -> bool:
        return shared is not None and shared.value != generation

    return solve_policy(*args, cancel=cancelled, **kwargs)


def _mask_digest(ws: Workspace) -> str:
    return hashlib.blake2b(np.packbits(ws.occupied).tobytes(), digest_size=16).hexdigest()


class PolicySolver:
    """Solves all templates' policies, concurrently, with warm starts.

    Parameters
    ----------
    max_workers : int, optional
        Process pool size; default ``min(os.cpu_count(), 8)``. 1 = always in-process.
    warm_start : bool
        Warm-start a template's solve from its previous potential (default). Off, every solve is cold, so a
        plan depends on its inputs only, not on the plans before it (the deterministic lockstep).
    """

    def __init__(self, max_workers: int | None = None, *, warm_start: bool = True) -> None:
        self.warm_start = bool(warm_start)
        cpus = os.cpu_count() or 1
        self.max_workers = max(1, min(cpus, 8) if max_workers is None else int(max_workers))
        self._pool: cf.ProcessPoolExecutor | None = None
        self._ctx = mp.get_context("forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn")
        self._generation = self._ctx.Value("q", 0)
        self._warm: dict[int, tuple[Any, str, tuple[int, ...], np.ndarray, np.ndarray]] = {}
        self._targets: dict[tuple[tuple, tuple[float, ...]], Policy] = {}
        self.cache_hits = 0

    def _executor(self) -> cf.ProcessPoolExecutor:
        if self._pool is None:
            self._pool = cf.ProcessPoolExecutor(
                max_workers=self.max_workers, mp_context=self._ctx, initializer=_init_worker,
                initargs=(self._generation,),
            )
        return self._pool

    def cancel_running(self) -> None:
        """Make every running solve stop at its next iteration (they raise PolicyCancelled)."""
        with self._generation.get_lock():
            self._generation.value += 1

    def close(self) -> None:
        """Stop the pool's workers."""
        self.cancel_running()
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def solve(
        self,
        ws: Workspace,
        templates: Sequence[DriftTemplate] | Forecast,
        start: np.ndarray,
        goal: np.ndarray,
        options: SolverOptions,
        *,
        target_radius_m: float | None = None,
        airspeed_mps: float | None = None,
        cancel: Callable[[], bool] | None = None,
        warm_start: bool = True,
    ) -> list[Policy]:
        """Policies for ``templates`` (a Forecast: in time order, on ``ws.grid``), index = position in that order.

        Raises
        ------
        ValueError
            From the solver (start/goal, drift) or for an empty template list.
        PolicyCancelled
            When ``cancel()`` turned true while waiting, or ``cancel_running`` was called.
        """
        if not templates:
            raise ValueError("no drift templates to plan with")
        forecast = templates if isinstance(templates, Forecast) else Forecast(templates)
        ordered = list(forecast.on_grid(ws.grid))
        digest = _mask_digest(ws)
        goal_cell = ws.require_free("goal", goal)
        jobs = []
        for i, tpl in enumerate(ordered):
            initial = None
            prev = self._warm.get(i)
            if (warm_start and self.warm_start and prev is not None and prev[0] == ws.grid and prev[1] == digest
                    and prev[2] == goal_cell):
                comps = tpl.components
                scale = max(float(np.abs(comps).max(initial=0.0)), float(np.abs(prev[4]).max(initial=0.0)), 1e-9)
                if float(np.abs(comps - prev[4]).max(initial=0.0)) <= WARM_START_MAX_CHANGE * scale:
                    initial = prev[3]
            kwargs: dict[str, Any] = {"initial": initial, "target_radius_m": target_radius_m,
                                      "airspeed_mps": airspeed_mps}
            jobs.append(((ws, tpl, i, np.asarray(start, float), np.asarray(goal, float), options), kwargs))
        policies = self._run(jobs, cancel)
        for p in policies:
            self._warm[p.index] = (ws.grid, digest, goal_cell, p.solution.potential, p.template.components)
        return policies

    def solve_targets(
        self,
        ws: Workspace,
        jobs: Sequence[tuple[DriftTemplate, int, np.ndarray, np.ndarray, float]],
        options: SolverOptions,
        *,
        airspeed_mps: float | None = None,
        target_radius_m: float | None = None,
        cancel: Callable[[], bool] | None = None,
    ) -> list[tuple[Policy, np.ndarray]]:
        """One policy per ``(template, index, start, target, reuse_radius_m)`` (the optimal mode's windows).

        A policy already solved for the same grid, obstacles, options and template, with its target
        within the job's ``reuse_radius_m`` of the one asked for (and, for the utilities with a point source at
        the start, from the same start cell), is reused from a cache: a re-plan whose window end
        points moved less than that solves nothing. Returns ``(policy, the target it was solved
        for)`` per job (a reused policy's target is the cached one).
        """
        digest = _mask_digest(ws)
        keys, todo, out = [], [], {}
        for n, (tpl, index, start, target, reuse_radius_m) in enumerate(jobs):
            tgt = np.asarray(target, float)
            ws.require_free("target", tgt)
            scell = ws.require_free("start", np.asarray(start, float)) if options.utility != "time-optimal" else ()
            comps = hashlib.blake2b(np.ascontiguousarray(tpl.components).tobytes(), digest_size=16).hexdigest()
            key = (ws.grid, digest, options, comps, scell, index, airspeed_mps, target_radius_m)
            keys.append((key, tgt))
            hits = [(float(np.linalg.norm(np.asarray(t) - tgt)), np.asarray(t), pol)
                    for (k, t), pol in self._targets.items() if k == key]
            near = [h for h in hits if h[0] <= max(reuse_radius_m, 1e-9)]
            if near:
                _, t_hit, pol_hit = min(near, key=lambda h: h[0])
                out[n] = (pol_hit, t_hit)
            else:
                kwargs: dict[str, Any] = {"target_radius_m": target_radius_m, "airspeed_mps": airspeed_mps}
                todo.append((n, ((ws, tpl, int(index), np.asarray(start, float), tgt, options), kwargs)))
        solved = self._run([j for _, j in todo], cancel) if todo else []
        for (n, _), pol in zip(todo, solved):
            key, tgt = keys[n]
            out[n] = (pol, tgt)
            self._targets[(key, tuple(tgt.tolist()))] = pol
        while len(self._targets) > TARGET_CACHE:
            del self._targets[next(iter(self._targets))]
        self.cache_hits = len(jobs) - len(todo)
        return [out[n] for n in range(len(jobs))]

    def _run(self, jobs: list[tuple[tuple, dict]], cancel: Callable[[], bool] | None) -> list[Policy]:
        with self._generation.get_lock():
            self._generation.value += 1
            generation = int(self._generation.value)
        if len(jobs) == 1 or self.max_workers == 1:
            shared = self._generation

            def stop() -> bool:
                return shared.value != generation or (cancel is not None and bool(cancel()))

            policies = [solve_policy(*a, cancel=stop, lazy_cost=True, **kw) for a, kw in jobs]
        else:
            pool = self._executor()
            futures = [pool.submit(_solve_in_worker, generation, a, kw) for a, kw in jobs]
            pending = set(futures)
            while pending:
                _, pending = cf.wait(pending, timeout=0.05)
                if cancel is not None and cancel():
                    self.cancel_running()
                    for f in futures:
                        f.cancel()
                    raise PolicyCancelled("superseded while solving")
            policies = [f.result() for f in futures]
        return policies

    def __enter__(self) -> "PolicySolver":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
