"""Pieces both plan figures draw.

The 2-D ``plan.png`` (:mod:`hpf_planner.plotting`) and the 3-D one (:mod:`hpf_planner.plotting_3d`); the callers
import matplotlib.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from .plan_result import PlanOutcome

__all__ = ["finish_top_view"]


def finish_top_view(ax: Any, result: PlanOutcome, extent: tuple[float, float, float, float], title: str | None,
                    prefix: str = "") -> None:
    """The finish of a plan's top view: start, goal, the title, axes in metres and the legend.

    The title says the utility, w, the length, cost U and flight time (2-D ``plan.png``; the xy panel of the 3-D one
    with ``prefix="3-D, "``).
    """
    ax.plot(*result.start[:2], marker="o", color="black", markersize=8, label="start")
    ax.plot(*result.goal[:2], marker="*", color="gold", markeredgecolor="black", markersize=14, label="goal")
    m = result.metrics
    time_txt = f"{m.flight_time_s:.0f} s" if np.isfinite(m.flight_time_s) else "impassable"
    ax.set_title(title or (f"{prefix}{result.utility} utility, w={result.options.drift_weight:g}: "
                           f"L={m.length_m:.0f} m, U={m.cost_U:.0f} m, T={time_txt}"), fontsize=10)
    ax.set_xlabel("x (m, east)")
    ax.set_ylabel("y (m, north)")
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_aspect("equal")
    ax.legend(loc="upper left", fontsize=8, framealpha=0.8)
