from __future__ import annotations

import numpy as np
import pytest
from hpf_planner.solver.anderson import Anderson


def _contraction(n: int, rate: float, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """g(x) = M x + c with ||M||_2 = rate (symmetric, spread spectrum) and its fixed point, inside (0, 1)^n."""
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    m = q @ np.diag(np.linspace(-rate, rate, n)) @ q.T
    fixed = rng.uniform(0.2, 0.8, n)
    return m, fixed - m @ fixed, fixed


def _iterate(depth: int, m: np.ndarray, c: np.ndarray, fixed: np.ndarray, steps: int) -> float:
    acc = Anderson(depth, c.size)
    x = np.full(c.size, 0.5)
    for _ in range(steps):
        x = acc.step(x, m @ x + c)
    return float(np.linalg.norm(x - fixed))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_anderson_beats_picard_on_a_linear_contraction(seed: int) -> None:
    # g contracts by 0.95 at most: 30 Picard steps leave 3-8 % of the error; depth-5 mixing 0.1-0.2 % (measured)
    m, c, fixed = _contraction(40, 0.95, seed)
    picard = _iterate(0, m, c, fixed, 30)
    mixed = _iterate(5, m, c, fixed, 30)
    assert picard > 1e-2
    assert mixed < 0.1 * picard


def test_depth_zero_is_plain_picard() -> None:
    acc = Anderson(0, 3)
    x = np.array([0.1, 0.2, 0.3])
    for _ in range(3):
        gx = 0.5 * x + 0.1
        out = acc.step(x, gx)
        assert out is gx
        x = out
    assert acc.memory == 0


def test_updates_that_change_nothing_fall_back_to_the_plain_step() -> None:
    # g(x) = x everywhere: every difference is zero, the Gram matrix is zero; no error, no NaN, the history drops
    acc = Anderson(3, 4)
    x = np.full(4, 0.25)
    for _ in range(4):
        out = acc.step(x, x.copy())
        assert np.all(np.isfinite(out))
        np.testing.assert_array_equal(out, x)
    assert acc.memory <= 1


def test_mixed_iterates_stay_in_the_bounds_and_inputs_are_left_alone() -> None:
    acc = Anderson(2, 5, lower=0.0, upper=1.0)
    rng = np.random.default_rng(3)
    x = rng.uniform(0.0, 1.0, 5)
    for _ in range(6):
        gx = np.clip(1.8 * x - 0.4, -0.5, 1.5)  # an expansive map that leaves the box
        x_before, gx_before = x.copy(), gx.copy()
        out = acc.step(x, gx)
        np.testing.assert_array_equal(x, x_before)
        np.testing.assert_array_equal(gx, gx_before)
        if out is not gx:
            assert np.all((out >= 0.0) & (out <= 1.0))
        x = out


@pytest.mark.parametrize("depth", [-1, 1.5, True])
def test_bad_depth_is_rejected(depth: object) -> None:
    with pytest.raises(ValueError, match="depth"):
        Anderson(depth, 3)  # type: ignore[arg-type]
