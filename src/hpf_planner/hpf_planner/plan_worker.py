"""The plan worker both replanners share (ROS-free): one request waits, a worker thread or the caller makes it.

A newer request replaces the waiting one and supersedes a running one (the request's generation: the running
solve sees it and cancels). :class:`~hpf_planner.replanner.Replanner` (2-D, breakaway plans) and
:class:`~hpf_planner.replanner_3d.Replanner3D` fill in what a request is, how it is solved (``_solve``), how a
failure is said (``_error``) and what follows a finished request (``_plan_done``).
"""

from __future__ import annotations

import threading
from typing import Generic, TypeVar

from .policies import PolicyCancelled

__all__ = ["PlanWorker"]

Request = TypeVar("Request")


class PlanWorker(Generic[Request]):
    """The waiting request, the busy flag, the stop flag and the worker thread, under the subclass's ``_lock``."""

    _lock: threading.Condition
    #: the worker thread's name
    worker_name = "planner-solve"

    def _init_worker(self) -> None:
        self._generation = 0
        self._pending: Request | None = None
        self._busy = False
        self._stop = False
        self._worker: threading.Thread | None = None

    def start(self) -> None:
        """Start the worker thread that makes the plans."""
        self._worker = threading.Thread(target=self._work, name=self.worker_name, daemon=True)
        self._worker.start()

    def _stop_worker(self) -> bool:
        """Tell the worker to stop and a running solve to cancel; False when it was told already."""
        with self._lock:
            if self._stop:
                return False
            self._stop = True
            self._generation += 1
            self._lock.notify()
        return True

    def _join_worker(self) -> None:
        if self._worker is not None:
            self._worker.join(timeout=5.0)

    def solve_pending(self) -> bool:
        """Make the pending plan in the calling thread (no worker thread); False when none is pending."""
        with self._lock:
            req, self._pending = self._pending, None
            if req is None:
                return False
            self._busy = True
        self._run(req)
        return True

    def _work(self) -> None:
        while True:
            with self._lock:
                while self._pending is None and not self._stop:
                    self._lock.wait()
                if self._stop:
                    return
                req, self._pending = self._pending, None
                self._busy = True
            assert req is not None
            self._run(req)

    def _run(self, req: Request) -> None:
        try:
            self._solve(req)
        except PolicyCancelled:
            pass
        except ValueError as exc:
            self._error(f"planning failed ({getattr(req, 'reason', '')}), keeping the last plan: {exc}")
        except Exception as exc:  # a bug must not kill the worker; report it like bad input
            self._error(f"planning crashed ({getattr(req, 'reason', '')}): {type(exc).__name__}: {exc}")
        self._plan_done()

    # ---------------------------------------------------------------- what the replanners fill in
    def _solve(self, req: Request) -> None:
        raise NotImplementedError

    def _error(self, text: str) -> None:
        raise NotImplementedError

    def _plan_done(self) -> None:
        raise NotImplementedError
