"""``hpf-plan``'s ``plan.png``, drawn by a second process while the plan is made.

The figure is the largest cost of ``hpf-plan`` outside the solve: at 1024^2 cells, importing matplotlib takes about
0.45 s and its first figure about 0.5 s (fonts, text layout; a second figure 0.25 s). :class:`FigureWorker` starts a
process before the plan; it imports matplotlib and draws a small warm-up figure while the solve runs in this one
(which is single-threaded, so a second core is idle). After the plan, :meth:`FigureWorker.submit` sends the
picklable :class:`~hpf_planner.plotting.PlanFigure` and :meth:`PendingFigure.result` waits for the PNG (``hpf-plan``
writes plan.json in between; :meth:`FigureWorker.draw` is the two at once). Before that, once the policy is
solved, :meth:`FigureWorker.begin` has the worker draw the figure's obstacles and contours of V while this process
completes the plan (the same calls in the same order, so the same PNG). The worker exits without the interpreter's
finalisation when told to stop, so :meth:`FigureWorker.close` does not wait for it.

The PNG is the same as one drawn here (the same calls on the same arrays). If the worker could not start, has died,
or failed to draw, the figure is drawn in this process instead (so a real plotting error is raised here, with its
traceback); :meth:`FigureWorker.close` stops the worker in any case (a plan that fails does not wait for it).
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import traceback
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from .plotting import FigureFields, PlanFigure, begin_plan_figure, draw_plan_figure, finish_plan_figure

__all__ = ["FigureWorker", "PendingFigure", "warm_up"]

_LOG = logging.getLogger(__name__)

#: Longest wait, s, for the worker to stop at close before it is killed.
JOIN_TIMEOUT_S = 2.0


def warm_up() -> None:
    """Import matplotlib (Agg) and draw a small figure with text, an image, contours and arrows into memory.

    What the first plan figure of a process would otherwise pay for: the imports, the font cache, the text layout.
    """
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(2.0, 2.0), dpi=40)
    grid = np.linspace(0.0, 1.0, 8)
    ax.imshow(np.outer(grid, grid), origin="lower", extent=(0, 1, 0, 1), cmap="Greys", interpolation="nearest")
    ax.contour(grid, grid, np.add.outer(grid, grid), levels=[0.5, 1.0])
    ax.quiver(grid[:3], grid[:3], grid[:3], grid[:3])
    ax.plot([0, 1], [0, 1], marker="*", label="warm-up")
    ax.set_title("warm-up", fontsize=10)
    ax.set_xlabel("x")
    ax.legend(loc="upper left", fontsize=8)
    fig.savefig(io.BytesIO(), format="png", bbox_inches="tight")
    plt.close(fig)


def _serve(jobs: Connection, answers: Connection) -> None:
    """The worker: warm up, say ``("ready", None)``, then serve the jobs received.

    ``("begin", FigureFields)``: :func:`~hpf_planner.plotting.begin_plan_figure` of them, kept for the next draw (no
    answer). ``("draw", PlanFigure, path, begun)``: the figure's PNG, finished on the kept beginning when ``begun``
    (the caller sent these fields with the last "begin") and one was kept, else drawn whole; answered ``("ok",
    path)`` or ``("error", traceback)``. It stops at ``None`` or when the pipe closes.
    """
    try:
        warm_up()
    except Exception:  # the draw below fails the same way, and is answered
        pass
    answers.send(("ready", None))
    kept: tuple[Any, Any] | None = None
    while True:
        try:
            job = jobs.recv()
        except (EOFError, OSError):
            return
        if job is None:
            return
        if job[0] == "begin":
            _drop(kept)
            try:
                kept = begin_plan_figure(job[1])
            except Exception:  # the draw then draws the whole figure, and answers its error
                kept = None
            continue
        _, figure, path, begun = job
        start = kept if begun else None
        if start is None:
            _drop(kept)
        kept = None
        try:
            out = finish_plan_figure(start, figure, path) if start is not None else draw_plan_figure(figure, path)
            answers.send(("ok", str(out)))
        except Exception:
            answers.send(("error", traceback.format_exc()))


def _drop(kept: tuple[Any, Any] | None) -> None:
    """Close a kept figure beginning that will not be finished."""
    if kept is not None:
        import matplotlib.pyplot as plt

        plt.close(kept[0])


class PendingFigure:
    """A figure sent to a :class:`FigureWorker` (:meth:`FigureWorker.submit`); :meth:`result` waits for the PNG."""

    def __init__(self, worker: FigureWorker, figure: PlanFigure, path: Path, sent: bool) -> None:
        self._worker, self._figure, self._path, self._sent = worker, figure, path, sent

    def result(self) -> Path:
        """The PNG's path, once written: by the worker, or here where the worker could not draw it."""
        if self._sent:
            self._sent = False
            try:
                status, detail = self._worker._answer()
            except (EOFError, OSError) as exc:
                status, detail = "error", f"the worker stopped ({exc!r})"
            if status == "ok":
                self._worker.drawn_by_worker += 1
                return self._path
            _LOG.info("figure worker failed, drawing in this process: %s", str(detail).strip().splitlines()[-1:])
        return draw_plan_figure(self._figure, self._path)

    def discard(self) -> None:
        """Wait for the worker's answer, if not yet read, and drop it (the caller's outputs failed; no PNG is made)."""
        if self._sent:
            self._sent = False
            try:
                self._worker._answer()
            except (EOFError, OSError):
                pass


class FigureWorker:
    """A process that draws plan figures (module docstring). Use as a context manager, or call :meth:`close`.

    The worker is ``python -m hpf_planner.figure_worker`` with two pipes (not :mod:`multiprocessing`'s spawn, which
    would run the caller's main script again in the worker when it has no ``__main__`` guard).
    """

    def __init__(self) -> None:
        job_r, job_w = os.pipe()
        ans_r, ans_w = os.pipe()
        self._proc: subprocess.Popen[bytes] | None
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "hpf_planner.figure_worker", str(job_r), str(ans_w)], pass_fds=(job_r, ans_w),
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        except OSError as exc:  # no process could be started: draw here
            _LOG.info("figure worker not started (%s); the figure is drawn in this process", exc)
            self._proc = None
        finally:
            os.close(job_r)
            os.close(ans_w)
        self._jobs = Connection(job_w, readable=False)
        self._answers = Connection(ans_r, writable=False)
        self._ready = False  # the worker has warmed up (its "ready" was read)
        self._begun: FigureFields | None = None  # the fields of the last begin() the worker has
        self.drawn_by_worker = 0

    def begin(self, fields: FigureFields) -> bool:
        """Have the worker begin a figure of ``fields`` now, if it has warmed up; whether it was sent.

        :func:`~hpf_planner.plotting.begin_plan_figure`; :meth:`submit` of a figure with these very fields finishes
        it. (A worker still warming up would leave this process waiting: then nothing is sent, and the figure is
        drawn whole after the plan, as without a beginning.)
        """
        self._begun = None
        if self._proc is None or self._proc.poll() is not None:
            return False
        try:
            while not self._ready and self._answers.poll():  # nothing but its "ready" can be waiting here
                self._ready = self._answers.recv()[0] == "ready"
            if not self._ready:
                return False
            self._jobs.send(("begin", fields))
        except (EOFError, OSError):
            return False
        self._begun = fields
        return True

    def _answer(self) -> tuple[str, Any]:
        """The worker's next answer to a job (its "ready" read on the way)."""
        while True:
            answer = self._answers.recv()
            if answer[0] != "ready":
                return answer  # type: ignore[no-any-return]
            self._ready = True

    def draw(self, figure: PlanFigure, path: str | Path) -> Path:
        """Write ``figure`` to ``path`` (PNG), by the worker if it can, else in this process."""
        return self.submit(figure, path).result()

    def submit(self, figure: PlanFigure, path: str | Path) -> PendingFigure:
        """Send ``figure`` to the worker and return at once; :meth:`PendingFigure.result` waits for the PNG.

        The caller can write its other outputs while the worker draws. One figure at a time: collect its result
        before the next ``submit``.
        """
        out = Path(path)
        sent = False
        begun, self._begun = self._begun is not None and figure.fields is self._begun, None
        if self._proc is not None and self._proc.poll() is None:
            try:
                self._jobs.send(("draw", figure, str(out), begun))
                sent = True
            except OSError as exc:
                _LOG.info("figure worker stopped (%r), drawing in this process", exc)
        return PendingFigure(self, figure, out, sent)

    def close(self) -> None:
        """Stop the worker (at once if it is still warming up)."""
        proc, self._proc = self._proc, None
        if proc is None:
            return
        try:
            self._jobs.send(None)
        except OSError:
            pass
        self._jobs.close()
        self._answers.close()
        try:
            proc.wait(0.05)
        except subprocess.TimeoutExpired:
            proc.terminate()
            try:
                proc.wait(JOIN_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()

    def __enter__(self) -> FigureWorker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


if __name__ == "__main__":  # the worker process: python -m hpf_planner.figure_worker JOBS_FD ANSWERS_FD
    _serve(Connection(int(sys.argv[1]), writable=False), Connection(int(sys.argv[2]), readable=False))
    # Nothing is left to flush (each PNG was written and closed before its answer; stdout and stderr are
    # /dev/null): skip the interpreter's finalisation of matplotlib and numpy (0.05-0.1 s, which close() waits for)
    os._exit(0)
