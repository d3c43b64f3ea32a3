"""Anderson acceleration of a fixed-point iteration ``x -> g(x)`` (H. F. Walker, P. Ni, SIAM J. Numer. Anal. 2011).

With the residual ``f = g(x) - x`` and the last ``m`` differences ``dF_j = f_j - f_(j-1)`` and
``dG_j = g(x_j) - g(x_(j-1))``, the next iterate is

    x_new = g(x) - dG gamma,    gamma = argmin || f - dF gamma ||,

with gamma from the small normal equations ``(dF dF^T + 1e-12 tr I) gamma = dF f``. Where they cannot be
solved (``dF = 0``: an update that changed nothing) or give a non-finite gamma, the history is dropped and the
step is the plain one, ``x_new = g(x)``.

The differences are stored in ``history_dtype`` (float32 by default: half the memory of the ``2 m`` stored
vectors, the largest share of the solver's per-cell memory after the matrix). Each difference is formed in float64
and rounded once (a relative error of 6e-8 of the difference itself, ``g(x_prev)`` is kept in float64 for that); the
Gram matrix, ``dF f`` and the mixed iterate are accumulated in float64, block by block.
"""

from __future__ import annotations

import numpy as np

__all__ = ["Anderson"]

#: Vector entries per block of the float64 accumulation over float32 histories (bounds the float64 copies).
BLOCK = 1 << 16


class Anderson:
    """Anderson mixing with memory ``depth`` (0 = plain Picard) over vectors of length ``n``.

    The histories are ring buffers of rows; the Gram matrix ``dF dF^T`` gets one new row and column per update.
    A mixed iterate is clipped to ``[lower, upper]`` (the potential's range); a plain step is ``g(x)`` itself.
    """

    def __init__(self, depth: int, n: int, *, lower: float = 0.0, upper: float = 1.0,
                 history_dtype: type = np.float32) -> None:
        if isinstance(depth, bool) or not isinstance(depth, int | np.integer) or depth < 0:
            raise ValueError(f"depth must be an integer >= 0, got {depth!r}")
        self.depth = int(depth)
        self.lower = lower
        self.upper = upper
        self._dG: np.ndarray = np.empty((self.depth, n), dtype=history_dtype)  # g(x) - g(x_prev)
        self._dF: np.ndarray = np.empty((self.depth, n), dtype=history_dtype)  # f - f_prev
        self._gram = np.zeros((self.depth, self.depth))  # dF dF^T
        self._filled = 0  # updates recorded since the last reset (row filled % depth is written next)
        self._gx_prev: np.ndarray | None = None
        self._f_prev: np.ndarray | None = None  # in the history's precision (dF is rounded to it anyway)

    @property
    def memory(self) -> int:
        """Differences the next step mixes (0 right after a reset)."""
        return min(self._filled, self.depth)

    def step(self, x: np.ndarray, gx: np.ndarray) -> np.ndarray:
        """The next iterate from the current one ``x`` and its image ``gx = g(x)`` (neither is modified)."""
        depth = self.depth
        if depth == 0:
            return gx
        f = gx - x
        if self._gx_prev is not None and self._f_prev is not None:
            col = self._filled % depth
            np.subtract(f, self._f_prev, out=self._dF[col])
            np.subtract(gx, self._gx_prev, out=self._dG[col])
            self._filled += 1
            rows = min(self._filled, depth)
            row = _products(self._dF[:rows], self._dF[col])
            self._gram[col, :rows] = row
            self._gram[:rows, col] = row
        self._gx_prev, self._f_prev = gx, f.astype(self._dF.dtype, copy=False)
        gamma = None
        k = self.memory
        if k:
            # least squares min ||f - dF gamma|| by the (small) normal equations
            gram = self._gram[:k, :k] + 1e-12 * np.trace(self._gram[:k, :k]) * np.eye(k)
            try:
                gamma = np.linalg.solve(gram, _products(self._dF[:k], f))
            except np.linalg.LinAlgError:  # no change between updates (dF = 0): nothing to mix
                self._filled = 0
            if gamma is not None and not np.all(np.isfinite(gamma)):
                gamma, self._filled = None, 0
        if gamma is None:
            return gx
        # x + f - gamma (dX + dF) = g(x) - gamma dG, into a copy of g(x)
        mixed = gx.copy()
        for lo in range(0, mixed.size, BLOCK):
            block = slice(lo, lo + BLOCK)
            mixed[block] -= gamma @ self._dG[:k, block].astype(np.float64)
        np.clip(mixed, self.lower, self.upper, out=mixed)
        return mixed


def _products(rows: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``rows @ v`` accumulated in float64 block by block (rows and v in any float precision)."""
    out = np.zeros(rows.shape[0])
    for lo in range(0, rows.shape[1], BLOCK):
        block = slice(lo, lo + BLOCK)
        out += rows[:, block].astype(np.float64) @ v[block].astype(np.float64, copy=False)
    return out
