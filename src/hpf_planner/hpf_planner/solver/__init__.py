"""The drift-aware harmonic potential solver (Masoud, eq. 8, 10 and 11).

Solves

    div( Fu(grad V, Psi) grad V ) = 0   in Omega,     V(X_s) = 1,  V(X_T) = 0,

with ``Fu = (1 - w cos)/2``, ``cos = grad V . Psi / (|grad V| |Psi|)`` (eq. 8, ``w`` the
drift weight: 0 = plain harmonic, 1 = the paper), and either zero flux through
obstacle faces and the outer boundary (eq. 10, ``boundary="neumann"``) or
``Fu = 0`` inside obstacles (eq. 11, ``boundary="zero-utility"``).

One subject a module:

- :mod:`.options`: :class:`SolverOptions`, validated where they enter;
- :mod:`.system`: the finite-volume system on cell centres and the utility Fu with its monotone envelope;
- :mod:`.multigrid`: the smoothed-aggregation hierarchy (built once, refreshed per conductance) and its PCG;
- :mod:`.anderson`: Anderson acceleration of the Picard iteration;
- :mod:`.loop`: :func:`solve_potential`, the Picard (frozen-conductance) iteration with continuation in ``w``;
- :mod:`.result`: :class:`PotentialSolution`.

Every returned potential is an exact (rtol ``linear_tolerance``) linear solve with a frozen conductance >= the
floor, so it has no local minima whether or not the nonlinear iteration converged. The time-optimal (Zermelo)
mode is not a harmonic solve; :func:`hpf_planner.plan_mode.solve_potential` picks between the two.
"""

from .loop import solve_potential
from .multigrid import STRENGTH_THETA as STRENGTH_THETA
from .multigrid import Multigrid, red_black_split, standard_aggregates
from .options import BOUNDARIES, FACE_RULES, UTILITIES, SolverOptions
from .result import PotentialSolution, TimeOptimalPotential
from .system import MONOTONE_LOG_SLOPE as MONOTONE_LOG_SLOPE
from .system import FiniteVolumeSystem, monotone_envelope

__all__ = ["SolverOptions", "PotentialSolution", "TimeOptimalPotential", "solve_potential", "UTILITIES", "BOUNDARIES",
           "FACE_RULES", "monotone_envelope"]

# The internals as the tests and benchmarks reach them (the names of the one-module solver, ``solver._System``...).
_System = FiniteVolumeSystem
_Multigrid = Multigrid
_red_black_split = red_black_split
_standard_aggregates = standard_aggregates
