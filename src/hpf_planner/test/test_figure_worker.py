"""hpf-plan's figure worker: a second process draws the same PNG as this one; any failure of it draws here."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from drift_forecast.sources import load_drift
from hpf_common.workspace import Workspace
from hpf_planner.figure_worker import FigureWorker
from hpf_planner.planning import plan
from hpf_planner.plotting import draw_plan_figure, plan_figure


@pytest.fixture(scope="module")
def figure():
    """The figure of a small two-template plan (contours, walls, arrows, two path pieces, a breakaway point)."""
    from hpf_common.grid import GridSpec

    grid = GridSpec((0.0, 0.0), (10.0, 10.0), (40, 60))
    occ = np.zeros(grid.shape, dtype=bool)
    occ[10:30, 28:32] = True
    ws = Workspace.from_occupancy(grid, occ)
    first = load_drift("vortex:direction=ccw", grid)[0].with_time(0.0)
    second = load_drift("uniform:u=4,v=-2", grid)[0].with_time(20.0)
    result = plan(ws, [first, second], (40.0, 200.0), (560.0, 200.0))
    return plan_figure(result)


def test_the_worker_draws_the_same_png_as_this_process(figure, tmp_path) -> None:
    assert len(figure.lines) >= 1 and figure.arrows is not None
    here = draw_plan_figure(figure, tmp_path / "here.png")
    with FigureWorker() as worker:
        there = worker.draw(figure, tmp_path / "there.png")
        assert worker.drawn_by_worker == 1
    assert there.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert there.read_bytes() == here.read_bytes()


def test_a_dead_worker_means_the_figure_is_drawn_here(figure, tmp_path) -> None:
    worker = FigureWorker()
    try:
        worker._proc.kill()
        worker._proc.wait()
        out = worker.draw(figure, tmp_path / "plan.png")
        assert worker.drawn_by_worker == 0
        assert out.read_bytes() == draw_plan_figure(figure, tmp_path / "ref.png").read_bytes()
    finally:
        worker.close()


def test_a_figure_that_cannot_be_drawn_raises_here_with_its_own_error(figure, tmp_path) -> None:
    broken = dataclasses.replace(figure, lines=((np.zeros(3), "tab:red", "path"),))  # points not (k, 2)
    with FigureWorker() as worker:
        with pytest.raises(IndexError):
            worker.draw(broken, tmp_path / "plan.png")
        assert worker.drawn_by_worker == 0
        worker.draw(figure, tmp_path / "next.png")  # the worker keeps serving after a failed figure
        assert worker.drawn_by_worker == 1


def test_close_stops_a_worker_that_is_still_warming_up() -> None:
    worker = FigureWorker()
    proc = worker._proc
    worker.close()
    assert proc is not None and proc.poll() is not None
    worker.close()  # twice is harmless


def test_a_script_without_a_main_guard_runs_once(tmp_path) -> None:
    """The worker is its own module: the caller's script is not run again in it (as multiprocessing's spawn would)."""
    import subprocess
    import sys

    marks = tmp_path / "marks.txt"
    script = tmp_path / "plan_it.py"
    script.write_text(
        "from hpf_planner.cli import main\n"
        f"open({str(marks)!r}, 'a').write('ran\\n')\n"
        f"rc = main(['--size', '300', '200', '--resolution', '10', '--out', {str(tmp_path / 'o')!r}, '-q'])\n"
        "raise SystemExit(rc)\n")
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert marks.read_text() == "ran\n"
    assert (tmp_path / "o" / "plan.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_one_cpu_or_no_plot_starts_no_worker(tmp_path, monkeypatch) -> None:
    """With one CPU the worker has no core to run on, and --no-plot draws nothing: neither starts one."""
    import os

    from hpf_planner import cli

    def refuse() -> None:
        raise AssertionError("a figure worker was started")

    monkeypatch.setattr(cli, "FigureWorker", refuse)
    args = ["--size", "300", "200", "--resolution", "10", "-q"]
    assert cli.main([*args, "--out", str(tmp_path / "a"), "--no-plot"]) == 0
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0}, raising=False)
    assert cli.main([*args, "--out", str(tmp_path / "b")]) == 0
    assert (tmp_path / "b" / "plan.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"  # drawn in this process
