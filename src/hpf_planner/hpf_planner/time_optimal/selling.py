"""Selling's decomposition of 2x2 and 3x3 symmetric positive definite tensors into integer offsets (vectorised).

``D = sum_k rho_k e_k e_k^T`` with ``rho_k >= 0`` and ``e_k`` the three perpendiculars of an obtuse superbase,
found by Selling's reduction (flip the superbase while a pair of its vectors has a positive D-scalar product).
The varadhan scheme takes second differences of ``u`` along the ``e_k`` (a monotone stencil for ``Tr(D Hess u)``).
"""

from __future__ import annotations

import itertools

import numpy as np

__all__ = ["selling_decomposition", "selling_decomposition_3d"]


def selling_decomposition(tensors: np.ndarray, *, max_iter: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """Selling's decomposition of 2x2 symmetric positive definite tensors.

    ``D = sum_k rho_k e_k e_k^T`` with rho_k >= 0 and e_k integer vectors (the three
    perpendiculars of an obtuse superbase). Vectorised over cells.

    Parameters
    ----------
    tensors : ndarray
        (n, 2, 2) symmetric positive definite.
    max_iter : int
        Superbase updates allowed (the count grows like the log of the anisotropy).

    Returns
    -------
    weights : ndarray
        (n, 3) rho_k >= 0.
    offsets : ndarray
        (n, 3, 2) int64 e_k in (x, y) order.
    """
    d = np.asarray(tensors, dtype=np.float64)
    if d.ndim != 3 or d.shape[1:] != (2, 2):
        raise ValueError(f"tensors must have shape (n, 2, 2), got {d.shape}")
    n = d.shape[0]
    base = np.broadcast_to(np.array([[1, 0], [0, 1], [-1, -1]], dtype=np.int64), (n, 3, 2)).copy()
    pairs = ((0, 1), (0, 2), (1, 2))
    tol = 1e-12 * np.maximum(np.abs(d).reshape(n, 4).max(axis=1), 1e-300)
    rows = np.arange(n)
    for _ in range(max_iter):
        dots = np.stack([np.einsum("ni,nij,nj->n", base[:, i], d, base[:, j]) for i, j in pairs], axis=1)
        bad = dots > tol[:, None]
        todo = np.flatnonzero(bad.any(axis=1))
        if todo.size == 0:
            break
        which = np.argmax(bad[todo], axis=1)
        ii = np.array([p[0] for p in pairs])[which]
        jj = np.array([p[1] for p in pairs])[which]
        kk = 3 - ii - jj
        ei = base[todo, ii].copy()
        ej = base[todo, jj].copy()
        base[todo, ii] = -ei
        base[todo, kk] = ei - ej
    else:
        raise ValueError("Selling decomposition did not terminate: tensors not positive definite?")
    weights = np.empty((n, 3))
    offsets = np.empty((n, 3, 2), dtype=np.int64)
    for k, (i, j) in enumerate(((1, 2), (0, 2), (0, 1))):
        weights[:, k] = -np.einsum("ni,nij,nj->n", base[:, i], d, base[:, j])
        ek = base[:, k]
        offsets[:, k, 0] = -ek[:, 1]
        offsets[:, k, 1] = ek[:, 0]
    del rows
    return np.maximum(weights, 0.0), offsets


def selling_decomposition_3d(tensors: np.ndarray, *, max_iter: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """Selling's decomposition of 3x3 symmetric positive definite tensors: six weights and integer offsets.

    The superbase ``b0..b3`` of Z^3 (sum 0) is reduced while some ``b_i^T D b_j > 0``: ``b_i -> -b_i``,
    ``b_k -> b_k + b_i``, ``b_l -> b_l + b_i`` (k, l the other two). Then ``rho_ij = -b_i^T D b_j >= 0`` and
    ``e_ij = b_k x b_l``, and ``D = sum rho_ij e_ij e_ij^T`` exactly. Vectorised over cells.

    Parameters
    ----------
    tensors : ndarray
        (n, 3, 3) symmetric positive definite.
    max_iter : int
        Superbase updates allowed.

    Returns
    -------
    weights : ndarray
        (n, 6) rho >= 0.
    offsets : ndarray
        (n, 6, 3) int64 in (x, y, z) order.
    """
    d = np.asarray(tensors, dtype=np.float64)
    if d.ndim != 3 or d.shape[1:] != (3, 3):
        raise ValueError(f"tensors must have shape (n, 3, 3), got {d.shape}")
    n = d.shape[0]
    base = np.broadcast_to(np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [-1, -1, -1]], dtype=np.int64),
                           (n, 4, 3)).copy()
    pairs = list(itertools.combinations(range(4), 2))
    others = [tuple(k for k in range(4) if k not in p) for p in pairs]
    first, third, fourth = (np.array(v) for v in ([p[0] for p in pairs], [o[0] for o in others],
                                                  [o[1] for o in others]))
    tol = 1e-12 * np.maximum(np.abs(d).reshape(n, 9).max(axis=1), 1e-300)

    def dots() -> np.ndarray:
        return np.stack([np.einsum("ni,nij,nj->n", base[:, i], d, base[:, j]) for i, j in pairs], axis=1)

    for _ in range(max_iter):
        bad = dots() > tol[:, None]
        todo = np.flatnonzero(bad.any(axis=1))
        if todo.size == 0:
            break
        which = np.argmax(bad[todo], axis=1)
        bi = base[todo, first[which]].copy()
        base[todo, first[which]] = -bi
        base[todo, third[which]] += bi
        base[todo, fourth[which]] += bi
    else:
        raise ValueError("Selling decomposition did not terminate: tensors not positive definite?")
    offsets = np.stack([np.cross(base[:, k], base[:, m]) for k, m in others], axis=1)
    return np.maximum(-dots(), 0.0), offsets
