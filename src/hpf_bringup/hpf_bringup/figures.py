"""The paper's figures (Masoud, sec. VI) drawn from a mission's recorded data.

ROS-free: every function takes numpy arrays and core types and writes one PNG.
Wind/drift arrows show the velocity of the air mass (the direction it moves TOWARD).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from hpf_common.grid import GridSpec  # noqa: E402
from hpf_common.template import DriftTemplate  # noqa: E402

__all__ = [
    "plot_trajectory_over_drift",
    "plot_policy",
    "plot_potential",
    "plot_utility",
    "plot_drift_along_trajectory",
    "plot_stitched_path",
    "plot_dynamic_vs_kinematic",
    "plot_controls",
    "plot_trajectory_3d",
    "plot_altitude_profile",
]

#: A 2-D point given as a sequence or an array.
Point = Sequence[float] | np.ndarray

_TEMPLATE_COLOURS = ("tab:red", "tab:blue", "tab:green", "tab:purple", "tab:orange", "tab:brown")


def _extent(grid: GridSpec) -> tuple[float, float, float, float]:
    return (grid.origin[0], grid.upper[0], grid.origin[1], grid.upper[1])


def _axes(grid: GridSpec, title: str) -> tuple[plt.Figure, plt.Axes]:
    fig, ax = plt.subplots(figsize=(7, 6.5), dpi=110)
    ax.set_xlim(grid.origin[0], grid.upper[0])
    ax.set_ylim(grid.origin[1], grid.upper[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, east)")
    ax.set_ylabel("y (m, north)")
    ax.set_title(title)
    return fig, ax


def _obstacles(ax: plt.Axes, grid: GridSpec, occupied: np.ndarray | None) -> None:
    if occupied is None or not np.any(occupied):
        return
    ax.imshow(
        np.ma.masked_where(~occupied, occupied.astype(float)),
        origin="lower", extent=_extent(grid), cmap="Greys", vmin=0, vmax=1.2, interpolation="nearest", zorder=2,
    )


def _subsample(grid: GridSpec, target: int = 28) -> tuple[slice, slice]:
    ny, nx = grid.shape[-2:]
    return slice(max(ny // target // 2, 0), None, max(ny // target, 1)), slice(max(nx // target // 2, 0), None,
                                                                               max(nx // target, 1))


def _drift_arrows(ax: plt.Axes, drift: DriftTemplate) -> None:
    sy, sx = _subsample(drift.grid)
    x, y = drift.grid.cell_centres()[:2]
    u, v = drift.u, drift.v
    if drift.grid.ndim == 3:
        x, y, u, v = x[0], y[0], u[0], v[0]
    speed = np.hypot(u, v)
    ax.imshow(speed, origin="lower", extent=_extent(drift.grid), cmap="Blues", alpha=0.55, zorder=0)
    ax.quiver(x[sy, sx], y[sy, sx], u[sy, sx], v[sy, sx], color="tab:blue", alpha=0.8, zorder=1, width=0.0025)


def _endpoints(ax: plt.Axes, start: Point | None, goal: Point | None) -> None:
    if start is not None:
        ax.plot(start[0], start[1], "o", color="tab:green", ms=9, label="start", zorder=6)
    if goal is not None:
        ax.plot(goal[0], goal[1], "*", color="gold", mec="k", ms=15, label="goal", zorder=6)


def _save(fig: plt.Figure, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_trajectory_over_drift(
    path: Path, drift: DriftTemplate, occupied: np.ndarray | None, trajectory: np.ndarray,
    planned: np.ndarray | None = None, start: Point | None = None, goal: Point | None = None,
    title: str = "Trajectory over the drift field (fig. 7/11/12)",
) -> Path:
    """Flown trajectory (and the planned path) over drift arrows and obstacles."""
    fig, ax = _axes(drift.grid, title)
    _drift_arrows(ax, drift)
    _obstacles(ax, drift.grid, occupied)
    if planned is not None and len(planned):
        ax.plot(planned[:, 0], planned[:, 1], "--", color="tab:orange", lw=1.6, label="planned (kinematic)", zorder=4)
    if len(trajectory):
        ax.plot(trajectory[:, 0], trajectory[:, 1], "-", color="tab:red", lw=2.0, label="flown", zorder=5)
    _endpoints(ax, start, goal)
    ax.legend(loc="upper left", fontsize=8)
    return _save(fig, path)


def plot_policy(path: Path, grid: GridSpec, direction: np.ndarray, occupied: np.ndarray | None,
                goal: Point | None = None, title: str = "Navigation policy -grad V (fig. 8/14)") -> Path:
    """Unit guidance arrows of the active policy."""
    fig, ax = _axes(grid, title)
    _obstacles(ax, grid, occupied)
    sy, sx = _subsample(grid, 32)
    x, y = grid.cell_centres()[:2]
    ax.quiver(x[sy, sx], y[sy, sx], direction[0][sy, sx], direction[1][sy, sx], color="k", width=0.002, zorder=3)
    _endpoints(ax, None, goal)
    return _save(fig, path)


def plot_potential(path: Path, grid: GridSpec, potential: np.ndarray, occupied: np.ndarray | None,
                   title: str = "Potential V (fig. 9)") -> Path:
    """Filled contours of V, obstacles masked."""
    fig, ax = _axes(grid, title)
    x, y = grid.cell_centres()[:2]
    pot = np.ma.masked_where(occupied, potential) if occupied is not None else potential
    cs = ax.contourf(x, y, pot, levels=30, cmap="viridis")
    ax.contour(x, y, pot, levels=15, colors="k", linewidths=0.4)
    fig.colorbar(cs, ax=ax, shrink=0.8, label="V")
    _obstacles(ax, grid, occupied)
    return _save(fig, path)


def plot_utility(path: Path, grid: GridSpec, conductance: np.ndarray, occupied: np.ndarray | None,
                 title: str = "Point utility Fu(x, y) (fig. 10)") -> Path:
    """The conductance Fu of the final iterate."""
    fig, ax = _axes(grid, title)
    fu = np.ma.masked_where(occupied, conductance) if occupied is not None else conductance
    im = ax.imshow(fu, origin="lower", extent=_extent(grid), cmap="magma")
    fig.colorbar(im, ax=ax, shrink=0.8, label="Fu")
    _obstacles(ax, grid, occupied)
    return _save(fig, path)


def plot_drift_along_trajectory(path: Path, times_s: np.ndarray, trajectory: np.ndarray, wind: np.ndarray,
                                title: str = "Drift along the trajectory (fig. 13)") -> Path:
    """Drift components along the flown path and their projection on the direction of motion."""
    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(8, 6), dpi=110, sharex=True)
    ax0.plot(times_s, wind[:, 0], label="u (east)")
    ax0.plot(times_s, wind[:, 1], label="v (north)")
    ax0.set_ylabel("drift (m/s, toward)")
    ax0.legend(fontsize=8)
    ax0.set_title(title)
    motion = np.gradient(trajectory[:, :2], axis=0)
    norm = np.linalg.norm(motion, axis=1)
    along = np.where(norm > 1e-9, np.sum(wind[:, :2] * motion, axis=1) / np.maximum(norm, 1e-9), 0.0)
    ax1.fill_between(times_s, 0, along, where=along >= 0, color="tab:green", alpha=0.5, label="aiding")
    ax1.fill_between(times_s, 0, along, where=along < 0, color="tab:red", alpha=0.5, label="opposing")
    ax1.set_ylabel("along-track drift (m/s)")
    ax1.set_xlabel("time (s)")
    ax1.legend(fontsize=8)
    return _save(fig, path)


def plot_stitched_path(path: Path, grid: GridSpec, occupied: np.ndarray | None, points: np.ndarray,
                       segments: Sequence[dict], breakaway_points: np.ndarray,
                       candidate_paths: Sequence[np.ndarray] = (), start: Point | None = None,
                       goal: Point | None = None,
                       title: str = "Multi-template path (fig. 15/16)") -> Path:
    """Each template's own path (thin) and the stitched plan coloured by template, with breakaway points."""
    fig, ax = _axes(grid, title)
    _obstacles(ax, grid, occupied)
    for k, cand in enumerate(candidate_paths):
        if len(cand):
            ax.plot(cand[:, 0], cand[:, 1], ":", color=_TEMPLATE_COLOURS[k % 6], lw=1.2,
                    label=f"policy of template {k}")
    for seg in segments:
        sl = points[int(seg["start_index"]): int(seg["end_index"]) + 1]
        k = int(seg["template"])
        ax.plot(sl[:, 0], sl[:, 1], "-", color=_TEMPLATE_COLOURS[k % 6], lw=2.4, label=f"plan on template {k}")
    if len(breakaway_points):
        bp = np.asarray(breakaway_points)
        ax.plot(bp[:, 0], bp[:, 1], "D", color="k", ms=8, label="breakaway point", zorder=7)
    _endpoints(ax, start, goal)
    ax.legend(loc="upper left", fontsize=8)
    return _save(fig, path)


def plot_dynamic_vs_kinematic(path: Path, grid: GridSpec, occupied: np.ndarray | None, flown: np.ndarray,
                              kinematic: np.ndarray, title: str = "Dynamic vs kinematic trajectory (fig. 19)") -> Path:
    """x-y projection of the flown (dynamic) and the kinematic (gradient) trajectory."""
    fig, ax = _axes(grid, title)
    _obstacles(ax, grid, occupied)
    ax.plot(kinematic[:, 0], kinematic[:, 1], ":", color="tab:blue", lw=2.0, label="kinematic (-grad V)")
    ax.plot(flown[:, 0], flown[:, 1], "-", color="tab:red", lw=1.5, label="dynamic (flown)")
    ax.legend(loc="upper left", fontsize=8)
    return _save(fig, path)


def plot_controls(path: Path, times_s: np.ndarray, names: Sequence[str], values: np.ndarray,
                  lower: np.ndarray, upper: np.ndarray, title: str = "Control signals and bounds (fig. 20)") -> Path:
    """Each control against time with its bounds as dashed lines."""
    n = len(names)
    fig, axes = plt.subplots(n, 1, figsize=(8, 2.0 * n + 1), dpi=110, sharex=True, squeeze=False)
    for k, name in enumerate(names):
        ax = axes[k, 0]
        ax.plot(times_s, values[:, k], color="tab:blue")
        ax.axhline(lower[k], color="tab:red", ls="--", lw=1)
        ax.axhline(upper[k], color="tab:red", ls="--", lw=1)
        ax.set_ylabel(name, fontsize=8)
    axes[0, 0].set_title(title)
    axes[-1, 0].set_xlabel("time (s)")
    return _save(fig, path)


def _terrain_under(grid: GridSpec, ground_m: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The ground height of the column under every point (n, >= 2), m."""
    cell = np.clip(((np.asarray(points)[:, :2] - np.asarray(grid.origin[:2])) // np.asarray(grid.spacing_m[:2]))
                   .astype(int), 0, np.asarray(grid.shape[:0:-1]) - 1)
    return np.asarray(ground_m)[cell[:, 1], cell[:, 0]]


def plot_trajectory_3d(path: Path, grid: GridSpec, ground_m: np.ndarray, trajectory: np.ndarray,
                       planned: np.ndarray | None = None, goal: Point | None = None,
                       title: str = "3-D trajectory over the terrain (fig. 18)") -> Path:
    """The flown 3-D trajectory (and the planned path) over the terrain surface of a voxel grid (columns)."""
    fig = plt.figure(figsize=(8, 6.5), dpi=110)
    ax = fig.add_subplot(projection="3d")
    x, y = np.meshgrid(*grid.axis_centres()[:2])  # (ny, nx), the columns' centres
    ax.plot_surface(x, y, np.asarray(ground_m), cmap="terrain", alpha=0.45, linewidth=0, rstride=1, cstride=1)
    if planned is not None and len(planned):
        ax.plot(planned[:, 0], planned[:, 1], planned[:, 2], "--", color="tab:orange", lw=1.5, label="planned")
    ax.plot(trajectory[:, 0], trajectory[:, 1], trajectory[:, 2], "-", color="tab:red", lw=2.0, label="flown")
    if goal is not None and len(goal) >= 3:
        ax.scatter([goal[0]], [goal[1]], [goal[2]], color="k", marker="*", s=80, label="goal")
    ax.set_xlabel("x (m, east)")
    ax.set_ylabel("y (m, north)")
    ax.set_zlabel("z (m)")
    ax.set_zlim(grid.origin[2], grid.upper[2])
    ax.set_title(title)
    ax.legend(loc="upper left", fontsize=8)
    return _save(fig, path)


def plot_altitude_profile(path: Path, grid: GridSpec, ground_m: np.ndarray, trajectory: np.ndarray,
                          planned: np.ndarray | None = None,
                          title: str = "Altitude over the terrain along the track") -> Path:
    """Altitude of the flown track (and the plan) against the ground distance flown, with the terrain beneath it."""
    def along(points: np.ndarray) -> np.ndarray:
        return np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(points[:, :2], axis=0), axis=1))]

    fig, ax = plt.subplots(figsize=(9, 4.5), dpi=110)
    s = along(trajectory)
    terrain = _terrain_under(grid, ground_m, trajectory)
    ax.fill_between(s, grid.origin[2], terrain, color="tab:brown", alpha=0.5, step="mid",
                    label="terrain under the track")
    if planned is not None and len(planned):
        ax.plot(along(planned), planned[:, 2], "--", color="tab:orange", lw=1.5, label="planned")
    ax.plot(s, trajectory[:, 2], "-", color="tab:red", lw=2.0, label="flown")
    ax.set_xlabel("ground distance flown (m)")
    ax.set_ylabel("z (m above datum)")
    ax.set_ylim(grid.origin[2], grid.upper[2])
    ax.set_title(title)
    ax.legend(fontsize=8)
    return _save(fig, path)
