"""hpf-plan's time outside the solve (issue 23, "Scale"): the shortcuts change no output.

The default start and goal from the rows that can hold them, the cost-to-go's wind held once and its columns solved in
place, plan.json written while the figure worker draws: the same cells, maps and files as before.
"""

from __future__ import annotations

import json

import hpf_planner.cost_to_go as ctg_mod
import numpy as np
import pytest
from hpf_common.grid import GridSpec
from hpf_common.workspace import Workspace
from pyamg.amg_core import gauss_seidel

from hpf_planner import cli


def _full_argmin_point(grid: GridSpec, ws: Workspace, frac: float) -> np.ndarray:
    """The former ``_default_point``: one distance per cell, the first ``argmin``."""
    target = np.asarray(grid.origin) + frac * np.asarray(grid.size_m)
    axes = grid.axis_centres()
    squared = np.zeros(grid.shape)
    for k, centres in enumerate(axes):
        along = [1] * grid.ndim
        along[grid.ndim - 1 - k] = centres.size
        squared = squared + ((centres - target[k]) ** 2).reshape(along)
    dist = np.where(ws.free, np.sqrt(squared), np.inf)
    cell = int(np.argmin(dist))
    if not np.isfinite(dist.flat[cell]):
        raise ValueError("the map has no free cell")
    index = np.unravel_index(cell, grid.shape)
    return np.array([axes[k][index[grid.ndim - 1 - k]] for k in range(grid.ndim)])


def test_default_points_are_the_cells_of_the_full_argmin(monkeypatch) -> None:
    """Open, cluttered, nearly blocked and symmetric (tied) maps, blocks of a few rows: the same cell every time."""
    monkeypatch.setattr(cli, "_NEAREST_BLOCK_CELLS", 64)
    rng = np.random.default_rng(23)
    checked = 0
    for trial in range(150):
        ny, nx = (int(v) for v in rng.integers(2, 70, 2))
        if trial % 5 == 0:  # integer centres round a centred target: exact ties
            grid = GridSpec.square((0.0, 0.0), 1.0, (ny, nx))
        else:
            grid = GridSpec.square((float(rng.normal(0, 50)), float(rng.normal(0, 50))),
                                   float(rng.choice([0.1, 1.0, 5.0])), (ny, nx))
        occ = rng.random((ny, nx)) < float(rng.choice([0.0, 0.4, 0.95, 0.999]))
        ws = Workspace(grid, occ)
        for frac in (0.06, 0.94, 0.5, 0.0, 1.0):
            try:
                want = _full_argmin_point(grid, ws, frac)
            except ValueError:
                with pytest.raises(ValueError, match="no free cell"):
                    cli._default_point(grid, ws, frac)
                continue
            got = cli._default_point(grid, ws, frac)
            assert np.array_equal(got, want), (ny, nx, frac)
            checked += 1
    assert checked > 500


def test_a_blocked_map_has_no_default_point() -> None:
    grid = GridSpec.square((0.0, 0.0), 1.0, (4, 5))
    ws = Workspace(grid, np.ones(grid.shape, dtype=bool))
    with pytest.raises(ValueError, match="no free cell"):
        cli._default_point(grid, ws, 0.5)


@pytest.fixture(scope="module")
def policy():
    """A drift-aware policy round a block and a thin wall: one-step, stepped, one-ring and fallback rows."""
    from drift_forecast.scenarios import make_scenario
    from hpf_planner.navigation import guidance_field
    from hpf_planner.solver import SolverOptions, solve_potential

    grid = GridSpec.square((0.0, 0.0), 1.0, (72, 80))
    occ = np.zeros(grid.shape, dtype=bool)
    occ[28:44, 30:46] = True
    occ[10, 5:25] = True
    ws = Workspace(grid, occ)
    start, goal = np.array([6.5, 4.5]), np.array([74.5, 66.5])
    drift = make_scenario("vortex:direction=ccw,strength=6", grid, valid_from_s=0.0)
    sol = solve_potential(ws, drift, start, goal, SolverOptions())
    return ws, guidance_field(ws, sol), drift, goal


def test_2d_tables_hold_the_wind_once_and_sample_as_before(policy) -> None:
    """The 2-D tables read the direction from the (direction, wind) table itself: no second copy of either, and
    every sample the former separate columns gave, to the bit."""
    ws, field, drift, _ = policy
    grid = ws.grid
    direction = field.direction.reshape(2, -1)
    wind = drift.on_grid(grid).components.reshape(2, -1)
    rank = np.arange(grid.shape[0] * grid.shape[1], dtype=np.int32)
    tab = ctg_mod._Tables(grid, direction, wind, ws.free.ravel(), rank, field.potential.ravel(), 15.0)
    assert tab._both is not None and tab._packed_wind == []
    assert len(tab._packed_dir) == 1 and np.shares_memory(tab._packed_dir[0], tab._both)
    assert np.array_equal(tab._both[:, 0], ctg_mod._pairs([direction[1], direction[0]])[0])
    assert np.array_equal(tab._both[:, 1], ctg_mod._pairs([wind[1], wind[0]])[0])
    rng = np.random.default_rng(3)
    pos = [rng.uniform(-1.0, grid.shape[a], 500) for a in range(2)]
    alone = ctg_mod._Tables(grid, direction, wind, ws.free.ravel(), rank, field.potential.ravel(), 15.0)
    alone._packed_dir = [np.ascontiguousarray(tab._both[:, 0])]  # the former contiguous direction column
    for a, b in zip(tab.sample(pos), alone.sample(pos)):
        assert np.array_equal(a, b)


def test_a_column_solved_in_place_equals_the_solve_into_zeros() -> None:
    """``_solve`` writes x over each column of b: the same numbers as the sweep from x = 0 into a separate array."""
    rng = np.random.default_rng(7)
    n_all, k = 400, 4
    order = rng.permutation(n_all).astype(np.int32)
    rank = np.empty(n_all, dtype=np.int32)
    rank[order] = np.arange(n_all, dtype=np.int32)
    movers = np.sort(order[5:])
    own = rank[movers]
    cidx = (own[:, None] * rng.random((movers.size, k))).astype(np.int32)  # ranks below the own one
    cw = np.where(rng.random((movers.size, k)) < 0.25, 0.0, rng.random((movers.size, k)))
    cw /= np.maximum(cw.sum(axis=1, keepdims=True), 1e-12)
    system = ctg_mod._system(n_all, own, rank, cidx, cw, ranked=True)
    rhs = rng.random((movers.size, 3))
    stuck = rng.random(movers.size) < 0.1
    b = ctg_mod._right_hand_sides(n_all, own, rhs, stuck)
    want = [np.zeros(n_all) for _ in b]
    for x, col in zip(want, b):
        gauss_seidel(system.indptr, system.indices, system.data, x, col.copy(), 0, n_all, 1)
    got = ctg_mod._solve(system, b)
    assert got is b  # the columns themselves, solved in place
    for x, col in zip(want, got):
        assert np.array_equal(x, col)


def _timeless(value: object) -> object:
    """plan.json without its wall times (``solve_seconds``, ...)."""
    if isinstance(value, dict):
        return {k: None if "seconds" in k else _timeless(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_timeless(v) for v in value]
    return value


def test_plan_json_is_written_while_the_worker_draws(tmp_path) -> None:
    """``--size`` with a figure worker: plan.json and plan.png as drawn in this process, no temporary folder left."""
    args = ["--size", "400", "300", "--resolution", "10", "--drift", "double-gyre", "-q"]
    assert cli.main([*args, "--out", str(tmp_path / "worker")]) == 0
    ws = cli._workspace_from_args(cli.build_parser().parse_args(args))
    start, goal = cli._default_point(ws.grid, ws, 0.06), cli._default_point(ws.grid, ws, 0.94)
    result = cli.plan(ws, cli._templates_from_args(cli.build_parser().parse_args(args), ws.grid), start, goal)
    here = cli._write_outputs(result, tmp_path / "here", plot=True)
    by_worker = json.loads((tmp_path / "worker" / "plan.json").read_text())
    by_here = json.loads(here[0].read_text())
    assert _timeless(by_worker) == _timeless(by_here)
    assert (tmp_path / "worker" / "plan.png").read_bytes() == here[1].read_bytes()
    assert not list(tmp_path.glob(".hpf-plan-*"))


def test_an_output_error_waits_for_the_figure_and_leaves_nothing(tmp_path, monkeypatch) -> None:
    """plan.json cannot be written: the error is raised, the worker's figure is waited for, no file and no temporary
    folder is left, and the worker draws the next figure."""
    from hpf_planner.figure_worker import FigureWorker

    args = ["--size", "200", "200", "--resolution", "10", "-q"]
    ws = cli._workspace_from_args(cli.build_parser().parse_args(args))
    start, goal = cli._default_point(ws.grid, ws, 0.06), cli._default_point(ws.grid, ws, 0.94)
    result = cli.plan(ws, cli._templates_from_args(cli.build_parser().parse_args(args), ws.grid), start, goal)
    with FigureWorker() as worker:
        def broken(self: object) -> dict:
            raise RuntimeError("plan.json failed")

        monkeypatch.setattr(type(result), "to_json", broken)
        with pytest.raises(RuntimeError, match="plan.json failed"):
            cli._write_outputs(result, tmp_path / "out", plot=True, figures=worker)
        assert not (tmp_path / "out").exists() and not list(tmp_path.glob(".hpf-plan-*"))
        monkeypatch.undo()
        written = cli._write_outputs(result, tmp_path / "out", plot=True, figures=worker)
        assert worker.drawn_by_worker == 1
    assert [p.name for p in written] == ["plan.json", "plan.png"]


def _former_system(nfree: int, own: np.ndarray, cidx: np.ndarray, cw: np.ndarray) -> tuple[np.ndarray, ...]:
    """The CSR arrays of the former one-pass ``_system`` (ranked corners), row by row."""
    k = cidx.shape[1]
    cols = np.repeat(np.arange(nfree, dtype=np.int32)[:, None], k + 1, axis=1)
    vals = np.zeros((nfree, k + 1))
    vals[:, :k] = -0.0
    vals[:, k] = 1.0
    for m, r in enumerate(own):
        w = cw[m].copy()
        c = cidx[m].copy()
        c[w == 0.0] = r
        cols[r, :k], vals[r, :k] = c, -w
    return np.arange(0, (k + 1) * nfree + 1, k + 1, dtype=np.int32), cols.reshape(-1), vals.reshape(-1)


@pytest.mark.parametrize("block", [5, 1 << 17], ids=["5 cells, many runs", "default"])
def test_the_two_pass_system_is_the_former_one_and_releases_its_inputs(monkeypatch, block: int) -> None:
    """Values first, then columns from the values' zeros: the same CSR to the bit (target rows between the runs,
    zero and negative-zero weights); the weights and corners handed over are released."""
    import gc
    import weakref

    monkeypatch.setattr(ctg_mod, "BLOCK_CELLS", block)
    rng = np.random.default_rng(11)
    nfree, k = 300, 4
    targets = rng.choice(nfree, 40, replace=False)
    own = rng.permutation(np.setdiff1d(np.arange(nfree), targets)).astype(np.int32)
    cidx = (own[:, None] * rng.random((own.size, k))).astype(np.int32)
    cw = np.where(rng.random((own.size, k)) < 0.3, 0.0, rng.random((own.size, k)))
    cw[rng.random((own.size, k)) < 0.05] = -0.0
    want = _former_system(nfree, own, cidx, cw)
    stencil = [cidx, cw]
    gone = weakref.ref(cw)
    del cw
    got = ctg_mod._system_of(nfree, own, np.arange(nfree, dtype=np.int32), stencil, ranked=True)
    gc.collect()
    assert stencil == [] and gone() is None
    for a, b in zip((got.indptr, got.indices, got.data), want):
        assert a.dtype == b.dtype and np.array_equal(a, b)
        assert a.tobytes() == b.tobytes()  # the signs of the zeros too


def _ready_worker(fields) -> "object":
    """A figure worker that has warmed up and holds the beginning of a figure of ``fields``."""
    import time

    from hpf_planner.figure_worker import FigureWorker

    worker = FigureWorker()
    deadline = time.monotonic() + 60.0
    while not worker.begin(fields):
        assert time.monotonic() < deadline, "the figure worker did not warm up"
        time.sleep(0.05)
    return worker


@pytest.fixture(scope="module")
def small_figure():
    """The figure of a small plan round a wall (obstacle image, contours, arrows, the path)."""
    from drift_forecast.sources import load_drift
    from hpf_planner.planning import plan
    from hpf_planner.plotting import plan_figure

    grid = GridSpec((0.0, 0.0), (10.0, 10.0), (40, 60))
    occ = np.zeros(grid.shape, dtype=bool)
    occ[10:30, 28:32] = True
    ws = Workspace(grid, occ)
    result = plan(ws, load_drift("vortex:direction=ccw", grid)[0].with_time(0.0), (40.0, 200.0), (560.0, 200.0))
    return plan_figure(result)


def test_a_figure_begun_early_is_the_png_drawn_at_once(small_figure, tmp_path) -> None:
    """begin() then submit() of a figure with those fields: the worker finishes its beginning, the same PNG; a figure
    with other fields is drawn whole (the beginning dropped), the same PNG again."""
    import dataclasses

    from hpf_planner.plotting import draw_plan_figure, figure_fields

    here = draw_plan_figure(small_figure, tmp_path / "here.png").read_bytes()
    worker = _ready_worker(small_figure.fields)
    try:
        assert worker.submit(small_figure, tmp_path / "begun.png").result().read_bytes() == here
        assert worker.drawn_by_worker == 1
        f = small_figure.fields
        other = figure_fields(f.x, f.y, f.potential * 0.5, f.occupied, f.occupied | f.margin)
        assert worker.begin(other)
        twin = dataclasses.replace(small_figure, fields=dataclasses.replace(f))  # equal fields, not those sent
        assert worker.submit(twin, tmp_path / "whole.png").result().read_bytes() == here
        assert worker.drawn_by_worker == 2
    finally:
        worker.close()


def test_a_begun_figure_that_cannot_be_finished_raises_here(small_figure, tmp_path) -> None:
    import dataclasses

    broken = dataclasses.replace(small_figure, lines=((np.zeros(3), "tab:red", "path"),))  # points not (k, 2)
    worker = _ready_worker(small_figure.fields)
    try:
        with pytest.raises(IndexError):
            worker.submit(broken, tmp_path / "plan.png").result()
        assert worker.drawn_by_worker == 0
        assert worker.submit(small_figure, tmp_path / "next.png").result().exists()  # it keeps serving
        assert worker.drawn_by_worker == 1
    finally:
        worker.close()


def test_hpf_plan_begins_the_figure_while_it_traces_the_path(tmp_path, monkeypatch) -> None:
    """With a warmed-up worker, hpf-plan sends the fields at the start choice and the worker finishes that
    beginning: plan.png is the one drawn in this process (one CPU); a margin sends nothing early."""
    import os

    from hpf_planner import figure_worker

    sent: list[bool] = []
    real_begin = figure_worker.FigureWorker.begin

    def begin(self, fields):  # noqa: ANN001, ANN202
        sent.append(real_begin(self, fields))
        return sent[-1]

    monkeypatch.setattr(figure_worker.FigureWorker, "begin", begin)
    args = ["--size", "600", "400", "--resolution", "10", "--drift", "double-gyre", "-q"]
    workers = []

    def ready_worker():  # noqa: ANN202  (warmed up by a probe's beginning, which the plan's then replaces)
        from hpf_planner.plotting import figure_fields

        x = np.arange(3.0)
        w = _ready_worker(figure_fields(x, x, np.zeros((3, 3)), np.zeros((3, 3), bool), np.zeros((3, 3), bool)))
        workers.append(w)
        return w

    monkeypatch.setattr(cli, "FigureWorker", ready_worker)
    assert cli.main([*args, "--out", str(tmp_path / "early")]) == 0
    assert sent.count(True) == 2 and sent[-1] and workers[-1].drawn_by_worker == 1  # the probe, the plan's fields
    assert cli.main([*args, "--inflation-radius", "20", "--out", str(tmp_path / "margin")]) == 0
    assert sent.count(True) == 3 and workers[-1].drawn_by_worker == 1  # the probe alone: nothing early with a margin
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0}, raising=False)
    assert cli.main([*args, "--out", str(tmp_path / "here")]) == 0
    assert (tmp_path / "early" / "plan.png").read_bytes() == (tmp_path / "here" / "plan.png").read_bytes()
