"""The launch pursuit in 3-D (``plan_3d.launch_guidance_3d``) and the 3-D planner core publishing it.

At the potential's source (the start) every direction is a field line: in a street canyon between two rows of
blocks, field lines from 8 m around the start leave upward over the roofs and come down 60-95 m from the planned
path. Within the launch radius the guidance pursues the planned path instead, so those same starts rejoin it: a
vehicle that leaves with another heading or climb than the path's flies the planned field line.
"""

from __future__ import annotations

import numpy as np
import pytest
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate
from hpf_common.workspace import VoxelMap, Workspace
from hpf_planner.navigation import integrate_paths
from hpf_planner.plan_3d import launch_guidance_3d, plan_3d
from hpf_planner.planner_params import PlannerConfig, default_values
from hpf_planner.replanner_3d import Replanner3D
from hpf_planner.walls import drop_into_blocked
from scipy.spatial import cKDTree

GRID = GridSpec((0.0, 0.0, 0.0), (10.0, 10.0, 10.0), (8, 20, 40))
START, GOAL = np.array([15.0, 100.0, 25.0]), np.array([385.0, 100.0, 25.0])
RADIUS_M, LOOKAHEAD_M = 80.0, 40.0


def _canyon() -> np.ndarray:
    """A street canyon y = 80-120 m between a row of 50 m blocks to the south and one of 60 m to the north."""
    occ = np.zeros(GRID.shape, dtype=bool)
    for x0 in (4, 14, 24):
        occ[:5, 2:8, x0:x0 + 6] = True
        occ[:6, 12:18, x0:x0 + 6] = True
    return occ


def _tailwind(occ: np.ndarray) -> DriftTemplate:
    return DriftTemplate(GRID, np.stack([np.where(occ, 0.0, 4.0), np.zeros(GRID.shape), np.zeros(GRID.shape)]))


@pytest.fixture(scope="module")
def planned():
    occ = _canyon()
    ws = Workspace(GRID, occ)
    plan = plan_3d(ws, _tailwind(occ), START, GOAL, target_radius_m=15.0)
    assert plan.path.reached
    return ws, plan, launch_guidance_3d(plan.guidance, ws, plan.path.points, radius_m=RADIUS_M,
                                        lookahead_m=LOOKAHEAD_M)


def test_the_launch_changes_the_field_near_the_start_only(planned) -> None:
    ws, plan, launched = planned
    old, new = plan.guidance.direction, launched.direction
    x, y, z = GRID.cell_centres()
    r = np.sqrt((x - plan.path.points[0, 0]) ** 2 + (y - plan.path.points[0, 1]) ** 2
                + (z - plan.path.points[0, 2]) ** 2)
    assert np.array_equal(new[:, r >= RADIUS_M], old[:, r >= RADIUS_M])
    assert not np.allclose(new[:, r < 0.7 * RADIUS_M], old[:, r < 0.7 * RADIUS_M])
    norm = np.linalg.norm(new, axis=0)
    assert np.all(norm[~ws.free] == 0.0)
    live = np.linalg.norm(old, axis=0) > 0
    assert np.allclose(norm[live], 1.0)
    assert np.allclose(drop_into_blocked(new, ws.free), new), "a component into a blocked neighbour"
    assert launched.potential is plan.guidance.potential and launched.goal_cell == plan.guidance.goal_cell
    # at the start the guidance points along the path, not the source's arbitrary direction
    tangent = plan.path.points[4] - plan.path.points[0]
    assert float(launched.direction_at(START) @ tangent) / np.linalg.norm(tangent) > 0.8


def test_starts_around_the_source_rejoin_the_planned_path(planned) -> None:
    ws, plan, launched = planned
    d = np.array([(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1) if (a, b, c) != (0, 0, 0)],
                 dtype=float)
    starts = START + 8.0 * d / np.linalg.norm(d, axis=1)[:, None]
    tree = cKDTree(plan.path.points)

    def worst_beyond_the_launch(field) -> float:
        out = integrate_paths(field, ws, starts, GOAL, target_radius_m=15.0)
        assert all(p.status == "reached" for p in out)
        far = [p.points[np.linalg.norm(p.points - START, axis=1) > RADIUS_M] for p in out]
        return max(float(tree.query(f)[0].max()) for f in far if len(f))

    assert worst_beyond_the_launch(plan.guidance) > 40.0  # the fan: over the roofs, far from the path (95 m)
    assert worst_beyond_the_launch(launched) < 10.0  # one cell: on the planned field line (4.8 m)


def test_radius_zero_is_the_field_and_bad_arguments_are_refused(planned) -> None:
    ws, plan, _ = planned
    pts = plan.path.points
    assert launch_guidance_3d(plan.guidance, ws, pts, radius_m=0.0, lookahead_m=LOOKAHEAD_M) is plan.guidance
    with pytest.raises(ValueError, match="radius_m"):
        launch_guidance_3d(plan.guidance, ws, pts, radius_m=-1.0, lookahead_m=LOOKAHEAD_M)
    with pytest.raises(ValueError, match="lookahead_m"):
        launch_guidance_3d(plan.guidance, ws, pts, radius_m=RADIUS_M, lookahead_m=0.0)
    with pytest.raises(ValueError, match="path"):
        launch_guidance_3d(plan.guidance, ws, pts[:1], radius_m=RADIUS_M, lookahead_m=LOOKAHEAD_M)
    with pytest.raises(ValueError, match="3-D field"):
        launch_guidance_3d(plan.guidance, Workspace(GridSpec((0.0, 0.0, 0.0), (10.0, 10.0, 20.0), GRID.shape),
                                                    ws.occupied), pts, radius_m=RADIUS_M, lookahead_m=LOOKAHEAD_M)


class _Outputs:
    """PlannerOutputs keeping the guidance and the path."""

    def __init__(self) -> None:
        self.fields: list = []
        self.paths: list = []

    def guidance(self, field, stamp_s: float) -> str:
        self.fields.append(field)
        return "digest"

    def path(self, points, pass_times_s) -> None:
        self.paths.append(np.array(points))

    def breakaway_points(self, points, stamp_s: float) -> None:
        pass

    def markers(self, field, path, start, goal, breakaway_points, stamp_s: float) -> None:
        pass

    def status(self, level: str, message: str, values: dict, stamp_s: float) -> None:
        pass


@pytest.mark.parametrize("radius", [RADIUS_M, 0.0])
def test_the_3d_planner_publishes_the_launch_guidance(radius: float) -> None:
    values = {**default_values(), "dimensions": 3, "target_radius_m": 15.0, "start_m": list(START),
              "launch_radius_m": radius, "launch_lookahead_m": LOOKAHEAD_M}
    out = _Outputs()
    core = Replanner3D(PlannerConfig.from_values(values), out, clock=lambda: 0.0)
    try:
        occ = _canyon()
        core.on_map_3d(VoxelMap.from_occupied(GRID, occ))
        core.on_template(_tailwind(occ), decode_start=0.0)
        core.on_goal(GOAL, "map")
        assert core.solve_pending()
        plan = core.plan
        assert plan is not None and len(out.fields) == 1
        sent = out.fields[0]
        if radius == 0.0:
            assert sent is plan.guidance
        else:
            expected = launch_guidance_3d(plan.guidance, plan.workspace, plan.path.points, radius_m=radius,
                                          lookahead_m=LOOKAHEAD_M)
            assert np.array_equal(sent.direction, expected.direction)
            assert not np.array_equal(sent.direction, plan.guidance.direction)
        assert np.array_equal(out.paths[0], plan.path.points)  # the path is the field's own
    finally:
        core.close()
