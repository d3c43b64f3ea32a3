"""Workspace construction and every bad input: one ValueError naming the value, where it enters."""

from __future__ import annotations

import builtins
import importlib
import sys

import numpy as np
import pytest
from drift_forecast.maps import load_workspace
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate
from hpf_common.workspace import Workspace
from hpf_planner.solver import SolverOptions, solve_potential

GRID = GridSpec.square((0.0, 0.0), 2.0, (10, 12))


def _ws() -> Workspace:
    occ = np.zeros(GRID.shape, dtype=bool)
    occ[4:7, 5:7] = True  # box x in [10, 14], y in [8, 14]
    return Workspace(GRID, occ)


@pytest.mark.parametrize(
    "start, goal, match",
    [
        ((11.0, 10.0), (22.0, 18.0), r"start \[11.0, 10.0\] is inside an obstacle"),
        ((1.0, 1.0), (12.5, 9.0), r"goal \[12.5, 9.0\] is inside an obstacle"),
        ((-1.0, 1.0), (22.0, 18.0), r"start \[-1.0, 1.0\] is outside the map"),
        ((1.0, 1.0), (22.0, 25.0), r"goal \[22.0, 25.0\] is outside the map"),
        ((np.nan, 1.0), (22.0, 18.0), "start .* not finite"),
        ((1.0, 1.0, 1.0), (22.0, 18.0), "start .* must have 2 coordinates"),
        ((1.0, 1.0), (1.5, 1.5), "same cell"),
    ],
)
def test_solver_bad_start_goal(start, goal, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        solve_potential(_ws(), None, start, goal)


def test_solver_bad_drift_and_shapes() -> None:
    u = np.ones(GRID.shape)
    bad = u.copy()
    bad[2, 3] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        DriftTemplate.from_uv(GRID, bad, u, name="gusts")
    with pytest.raises(ValueError, match="shape"):
        DriftTemplate.from_uv(GRID, np.ones((3, 3)), np.ones((3, 3)))
    with pytest.raises(ValueError, match="occupied mask shape"):
        Workspace(GRID, np.zeros((3, 4), dtype=bool))
    with pytest.raises(ValueError, match="boolean"):
        Workspace(GRID, np.zeros(GRID.shape, dtype=int))
    with pytest.raises(ValueError, match="initial potential shape"):
        solve_potential(_ws(), None, (1.0, 1.0), (22.0, 18.0), initial=np.zeros((2, 2)))
    with pytest.raises(ValueError, match="drift must be a DriftTemplate"):
        solve_potential(_ws(), np.zeros((2, *GRID.shape)), (1.0, 1.0), (22.0, 18.0))  # type: ignore[arg-type]
    three_d = DriftTemplate.zeros(GridSpec.square((0.0, 0.0, 0.0), 2.0, (2, 10, 12)))
    with pytest.raises(ValueError, match="3-D drift onto a 2-D grid"):
        solve_potential(_ws(), three_d, (1.0, 1.0), (22.0, 18.0))


def _linear_uv(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """An analytic linear drift (m/s): bilinear interpolation reproduces it exactly."""
    return 1.5 + 0.25 * x - 0.1 * y, -2.0 + 0.05 * x + 0.2 * y


def test_solver_drift_on_another_grid_is_resampled() -> None:
    # a coarser drift grid whose cell centres enclose every planning cell centre: the bilinear resampling of a
    # linear field is that field, and the solver, given the coarse drift, solves with it
    coarse = GridSpec.square((-4.0, -4.0), 4.0, (8, 9))  # centres x -2..30, y -2..26; GRID's are 1..23, 1..19
    cx, cy = coarse.cell_centres()
    drift = DriftTemplate.from_uv(coarse, *_linear_uv(cx, cy))
    x, y = GRID.cell_centres()
    u, v = _linear_uv(x, y)
    resampled = drift.on_grid(GRID).components
    np.testing.assert_allclose(resampled[0], u, atol=1e-12)
    np.testing.assert_allclose(resampled[1], v, atol=1e-12)
    sol = solve_potential(_ws(), drift, (1.0, 1.0), (22.0, 18.0))
    exact = solve_potential(_ws(), DriftTemplate.from_uv(GRID, u, v), (1.0, 1.0), (22.0, 18.0))
    np.testing.assert_allclose(sol.potential, exact.potential, atol=1e-9)
    # the drift matters here: the same solve in the field's mean (uniform) drift differs
    mean = solve_potential(_ws(), DriftTemplate.from_uv(GRID, np.full(GRID.shape, u.mean()),
                                                        np.full(GRID.shape, v.mean())), (1.0, 1.0), (22.0, 18.0))
    assert np.max(np.abs(mean.potential - exact.potential)) > 1e-3
    # a drift grid that covers only part of the map: the cells outside its extent get zero drift
    part = GridSpec.square((0.0, 0.0), 2.0, (10, 6))  # x in [0, 12]
    px, py = part.cell_centres()
    inner = DriftTemplate.from_uv(part, *_linear_uv(px, py)).on_grid(GRID).components
    assert np.all(inner[:, :, 6:] == 0.0)
    np.testing.assert_allclose(inner[0][:, :6], u[:, :6], atol=1e-12)


def test_solver_grid_must_be_regular_and_isotropic() -> None:
    with pytest.raises(ValueError, match="axis x is not a regular grid"):
        GridSpec.from_centres(np.array([0.5, 1.5, 2.7, 3.5]), np.array([0.5, 1.5]))
    with pytest.raises(ValueError, match="isotropic"):
        Workspace.empty(GridSpec((0.0, 0.0), (1.0, 2.0), (4, 4)))


@pytest.mark.parametrize(
    "field, value",
    [
        ("utility", "fastest"),
        ("boundary", "dirichlet"),
        ("drift_weight", 1.5),
        ("drift_weight", float("nan")),
        ("airspeed_mps", 0.0),
        ("tolerance", 0.0),
        ("max_iterations", 0),
        ("max_iterations", 2.5),
        ("min_conductance", 1.0),
        ("damping", 0.0),
        ("anderson_depth", -1),
        ("continuation_steps", True),
        ("face_rule", "vertex"),
    ],
)
def test_solver_options_validation_names_the_field(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field):
        SolverOptions(**{field: value})


def test_workspace_from_occupancy_and_unknown() -> None:
    data = np.zeros(GRID.shape, dtype=np.int8)
    data[0, 0] = -1
    data[1, 1] = 100
    data[2, 2] = 64
    data[3, 3] = 65
    ws = Workspace.from_occupancy(GRID, data)
    assert ws.occupied[0, 0] and ws.occupied[1, 1] and not ws.occupied[2, 2] and ws.occupied[3, 3]
    assert not Workspace.from_occupancy(GRID, data, unknown_is_obstacle=False).occupied[0, 0]
    data[5, 5] = 101
    with pytest.raises(ValueError, match="101"):
        Workspace.from_occupancy(GRID, data)


def test_workspace_require_free_and_clearance() -> None:
    ws = _ws()
    assert ws.require_free("start", (1.0, 1.0)) == (0, 0)
    assert ws.require_free("start", (24.0, 20.0)) == (9, 11)  # the upper corner belongs to the last cell
    clear = ws.clearance_m()
    assert clear[5, 5] == 0.0
    assert clear[5, 4] == pytest.approx(1.0)  # half a cell from the box face
    assert clear[0, 0] == pytest.approx(1.0)  # half a cell from the map edge
    assert np.all(np.isfinite(clear))
    assert clear[0, 9] == pytest.approx(1.0)


def test_workspace_resampled_is_conservative() -> None:
    ws = _ws()
    coarse = ws.resampled(3.0)  # not a divisor: 24 x 20 m -> 8 x 7 cells of 3 m (last row part outside)
    assert coarse.grid.shape == (7, 8) and coarse.resolution_m == 3.0
    # every fine obstacle point is inside a coarse obstacle cell
    fine_pts = ws.grid.points()[ws.occupied.ravel()]
    idx = coarse.grid.cell_index(fine_pts)
    assert coarse.occupied[tuple(idx.T)].all()
    assert coarse.occupied[-1].all()  # y in [18, 21] pokes out of the 20 m map
    assert ws.resampled(2.0) is ws
    fine = ws.resampled(1.0)
    assert fine.grid.shape == (20, 24) and fine.occupied.sum() == 4 * ws.occupied.sum()


def test_workspace_unreadable_map_file(tmp_path) -> None:
    with pytest.raises(ValueError, match="missing.yaml"):
        load_workspace(tmp_path / "missing.yaml")
    garbage = tmp_path / "garbage.yaml"
    garbage.write_text("image: [unclosed\n")
    with pytest.raises(ValueError, match="garbage.yaml"):
        load_workspace(garbage)
    noimg = tmp_path / "noimg.yaml"
    noimg.write_text("image: nothere.pgm\nresolution: 1.0\norigin: [0, 0, 0]\nnegate: 0\n"
                     "occupied_thresh: 0.65\nfree_thresh: 0.2\n")
    with pytest.raises(ValueError, match="nothere.pgm"):
        load_workspace(noimg)


def test_workspace_from_map_yaml_round_trip(tmp_path) -> None:
    from drift_forecast.maps import occupancy_from_boxes, save_map_yaml

    grid = GridSpec.square((-10.0, 5.0), 2.0, (15, 20))
    occ_map = occupancy_from_boxes(grid, [(0.0, 10.0, 8.0, 20.0)])
    path = save_map_yaml(tmp_path / "m.yaml", occ_map)
    ws = load_workspace(path)
    assert ws.grid.shape == grid.shape and ws.grid.origin == grid.origin
    np.testing.assert_array_equal(ws.occupied, occ_map.data >= 65)


def test_core_imports_without_rclpy(monkeypatch: pytest.MonkeyPatch) -> None:
    real_import = builtins.__import__

    def guarded(name, *args, **kwargs):
        if name.split(".")[0] in ("rclpy", "sensor_msgs", "nav_msgs", "geometry_msgs"):
            raise ImportError(f"blocked {name}")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", guarded)
    for mod in ("solver", "navigation", "metrics"):
        monkeypatch.delitem(sys.modules, f"hpf_planner.{mod}", raising=False)
        importlib.import_module(f"hpf_planner.{mod}")
