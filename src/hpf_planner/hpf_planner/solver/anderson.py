"""Anderson acceleration of a fixed-point iteration ``x -> g(x)`` (H. F. Walker, P. Ni, SIAM J. Numer. Anal. 2011).

With the residual ``f = g(x) - x`` and the last ``m`` differences ``dF_j = f_j - f_(j-1)`` and
``dG_j = g(x_j) - g(x_(j-1))``, the next iterate is

    x_new = g(x) - dG gamma,    gamma = argmin || f - dF gamma ||,

with gamma from the small normal equations ``(dF dF^T + 1e-12 tr I) gamma = dF f``. Where they cannot be
solved (``dF = 0``: an update that changed nothing) or give a non-finite gamma, the history is dropped and the
step is the plain one, ``x_new = g(x)``.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import blas

__all__ = ["Anderson"]


class Anderson:
    """Anderson mixing with memory ``depth`` (0 = plain Picard) over vectors of length ``n``.

    The histories are ring buffers of rows; the Gram matrix ``dF dF^T`` gets one new row and column per update.
    A mixed iterate is clipped to ``[lower, upper]`` (the potential's range); a plain step is ``g(x)`` itself.
    """

    def __init__(self, depth: int, n: int, *, lower: float = 0.0, upper: float = 1.0) -> None:
        if isinstance(depth, bool) or not isinstance(depth, int | np.integer) or depth < 0:
            raise ValueError(f"depth must be an integer >= 0, got {depth!r}")
        self.depth = int(depth)
        self.lower = lower
        self.upper = upper
        self._dG = np.empty((self.depth, n))  # g(x) - g(x_prev)
        self._dF = np.empty((self.depth, n))  # f - f_prev
        self._gram = np.zeros((self.depth, self.depth))  # dF dF^T
        self._filled = 0  # updates recorded since the last reset (row filled % depth is written next)
        self._gx_prev: np.ndarray | None = None
        self._f_prev: np.ndarray | None = None

    @property
    def memory(self) -> int:
        """Differences the next step mixes (0 right after a reset)."""
        return min(self._filled, self.depth)

    def step(self, x: np.ndarray, gx: np.ndarray) -> np.ndarray:
        """The next iterate from the current one ``x`` and its image ``gx = g(x)`` (neither is modified)."""
        f = gx - x
        depth = self.depth
        if depth > 0 and self._gx_prev is not None and self._f_prev is not None:
            col = self._filled % depth
            np.subtract(f, self._f_prev, out=self._dF[col])
            np.subtract(gx, self._gx_prev, out=self._dG[col])
            self._filled += 1
            row = self._dF[: min(self._filled, depth)] @ self._dF[col]
            self._gram[col, : row.size] = row
            self._gram[: row.size, col] = row
        self._gx_prev, self._f_prev = gx, f
        gamma = None
        k = self.memory
        if k:
            # least squares min ||f - dF gamma|| by the (small) normal equations
            gram = self._gram[:k, :k] + 1e-12 * np.trace(self._gram[:k, :k]) * np.eye(k)
            try:
                gamma = np.linalg.solve(gram, self._dF[:k] @ f)
            except np.linalg.LinAlgError:  # no change between updates (dF = 0): nothing to mix
                self._filled = 0
            if gamma is not None and not np.all(np.isfinite(gamma)):
                gamma, self._filled = None, 0
        if gamma is None:
            return gx
        # x + f - gamma (dX + dF) = g(x) - gamma dG, one matrix-vector product into a copy of g(x)
        mixed = blas.dgemv(-1.0, self._dG[:k].T, gamma, beta=1.0, y=gx.copy(), overwrite_y=1)
        np.clip(mixed, self.lower, self.upper, out=mixed)
        return mixed
