"""Pieces both plan figures draw.

The 2-D ``plan.png`` (:mod:`hpf_planner.plotting`) and the 3-D one (:mod:`hpf_planner.plotting_3d`); the callers
import matplotlib.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from .plan_result import PlanOutcome

__all__ = ["finish_top_view", "top_view_title"]


def top_view_title(result: PlanOutcome, title: str | None, prefix: str = "") -> str:
    """``title``, or the utility, w, the length, cost U and flight time (``prefix="3-D, "`` for the 3-D figure)."""
    m = result.metrics
    time_txt = f"{m.flight_time_s:.0f} s" if np.isfinite(m.flight_time_s) else "impassable"
    return title or (f"{prefix}{result.utility} utility, w={result.options.drift_weight:g}: "
                     f"L={m.length_m:.0f} m, U={m.cost_U:.0f} m, T={time_txt}")


def finish_top_view(ax: Any, start: np.ndarray, goal: np.ndarray, title: str,
                    extent: tuple[float, float, float, float]) -> None:
    """The finish of a plan's top view: start, goal, the title, axes in metres and the legend.

    The 2-D ``plan.png`` and the xy panel of the 3-D one.
    """
    ax.plot(*start[:2], marker="o", color="black", markersize=8, label="start")
    ax.plot(*goal[:2], marker="*", color="gold", markeredgecolor="black", markersize=14, label="goal")
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("x (m, east)")
    ax.set_ylabel("y (m, north)")
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_aspect("equal")
    ax.legend(loc="upper left", fontsize=8, framealpha=0.8)
