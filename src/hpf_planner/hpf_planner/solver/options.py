"""Options of the drift-aware harmonic potential solve (Masoud, eq. 8, 10 and 11), validated where they enter."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["SolverOptions", "UTILITIES", "BOUNDARIES", "FACE_RULES"]

#: ``SolverOptions.utility``: the harmonic family (eq. 8, ground speed, plain harmonic) and the time-optimal mode
#: (:mod:`hpf_planner.plan_mode` picks the solve).
UTILITIES = ("paper", "ground-speed", "harmonic", "time-optimal")
BOUNDARIES = ("neumann", "zero-utility")
FACE_RULES = ("auto", "cell-harmonic", "face")


@dataclass(frozen=True)
class SolverOptions:
    """Options of :func:`hpf_planner.solver.solve_potential` (and of the time-optimal mode: ``airspeed_mps``).

    Parameters
    ----------
    utility : str
        ``"paper"`` (eq. 8: Fu = (1 - w cos)/2), ``"ground-speed"`` (Fu = 1 - w + w g/va, with g
        the ground speed an aircraft of ``airspeed_mps`` reaches along -grad V through the wind),
        or ``"harmonic"`` (Fu = 1, drift ignored); ``"time-optimal"`` is the Zermelo mode, solved by
        :func:`hpf_planner.plan_mode.solve_potential` (the harmonic solve refuses it).
    drift_weight : float
        w in [0, 1]: 0 = plain harmonic, 1 = the paper's Fu. The flux ``Fu(grad V) grad V`` of eq. 8
        is strongly monotone only for w < 2/sqrt(5) = 0.894; above w = 0.862 the paper utility is raised to
        its monotone envelope near the headwind direction (``MONOTONE_LOG_SLOPE``; eq. 8 itself for angles
        from the drift of 61 degrees and more at w = 1), so every w converges. The default 0.85 is eq. 8
        itself (and solves in 13 updates on the benchmark map where w = 1 needs 16-35).
    airspeed_mps : float
        Airspeed for ``"ground-speed"``, > 0.
    boundary : str
        ``"neumann"`` (eq. 10) or ``"zero-utility"`` (eq. 11).
    tolerance : float
        Stopping rule: relative nonlinear residual ``||A(c(V)) V - b(c(V))|| / ||b(c(V))||`` of the
        returned potential <= tolerance.
    max_iterations : int
        Budget of outer (conductance update) iterations, >= 1.
    min_conductance : float
        Floor on Fu (Fu is O(1): 1 = full utility), in (0, 1). Keeps A an M-matrix.
    anderson_depth : int
        Anderson acceleration memory (0 = plain Picard).
    continuation_steps : int
        Number of drift-weight stages w/n, 2w/n, .., w (1 = none).
    damping : float
        Conductance relaxation c <- (1 - d) c_old + d c(V), in (0, 1].
    linear_tolerance : float
        Relative residual of the final frozen-conductance solve (the returned V).
    face_rule : str
        ``"cell-harmonic"``: Fu at cells from the central-difference cell gradient, harmonic mean
        at faces; ``"face"``: Fu at each face from the face gradient (compact normal difference,
        averaged tangential part) and the mean drift of the two cells; ``"auto"`` (default): the
        cell rule, continued by the face rule once it stalls (``AUTO_STALL_ITERATIONS`` updates without
        progress). Measured: both give nearly the same paths (vortex U within 10-20 %) at the same cost
        per update; the cell rule needs 2-5 fewer updates on most drifts but stalls in some headwinds,
        where the face rule converges in 7-13.
    """

    utility: str = "paper"
    drift_weight: float = 0.85
    airspeed_mps: float = 15.0
    boundary: str = "neumann"
    tolerance: float = 1e-6
    max_iterations: int = 100
    min_conductance: float = 1e-3
    anderson_depth: int = 5
    continuation_steps: int = 2
    damping: float = 1.0
    linear_tolerance: float = 1e-10
    face_rule: str = "auto"

    def __post_init__(self) -> None:
        if self.utility not in UTILITIES:
            raise ValueError(f"utility must be one of {UTILITIES}, got {self.utility!r}")
        if self.face_rule not in FACE_RULES:
            raise ValueError(f"face_rule must be one of {FACE_RULES}, got {self.face_rule!r}")
        if self.boundary not in BOUNDARIES:
            raise ValueError(f"boundary must be one of {BOUNDARIES}, got {self.boundary!r}")
        _check_range("drift_weight", self.drift_weight, 0.0, 1.0)
        _check_range("airspeed_mps", self.airspeed_mps, 0.0, math.inf, open_low=True)
        _check_range("tolerance", self.tolerance, 0.0, 1.0, open_low=True)
        _check_range("min_conductance", self.min_conductance, 0.0, 1.0, open_low=True, open_high=True)
        _check_range("damping", self.damping, 0.0, 1.0, open_low=True)
        _check_range("linear_tolerance", self.linear_tolerance, 0.0, 1.0, open_low=True)
        for name, low in (("max_iterations", 1), ("anderson_depth", 0), ("continuation_steps", 1)):
            val = getattr(self, name)
            if isinstance(val, bool) or not isinstance(val, int | np.integer) or val < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {val!r}")


def _check_range(
    name: str, value: object, low: float, high: float, *, open_low: bool = False, open_high: bool = False
) -> None:
    """Raise ValueError naming ``name`` unless ``value`` is a real number in the range."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise ValueError(f"{name} must be a number, got {value!r}")
    v = float(value)
    ok = math.isfinite(v) or (high == math.inf and v == math.inf and False)
    ok = ok and (v > low if open_low else v >= low) and (v < high if open_high else v <= high)
    if not ok:
        lo_b, hi_b = ("(" if open_low else "["), (")" if open_high else "]")
        raise ValueError(f"{name} must be in {lo_b}{low}, {high}{hi_b}, got {value!r}")
