"""The urban_canyon scenario's wind (``terrain/urban_canyon_wind.npz``): reproducible from its script, and physical.

``scripts/make_urban_canyon_wind.py`` makes it (a Roeckle-type first guess around the blocks of ``urban.yaml``, then
the nearest divergence-free flow). Checked: the script gives the shipped file; no wind inside a building; the padded
solve is divergence-free; the wind is channelled: along the east-west street canyons it blows along the street and
is stronger than in the north-south streets across the wind (sheltered) and than over the lower roofs at the same
height, and it turns to the approach flow's direction and strengthens above the roofs.
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import numpy as np
import pytest
from drift_forecast.sources import load_npz
from drift_forecast.terrain import load_terrain

REPO = Path(__file__).resolve().parents[3]
TERRAIN = REPO / "src" / "drift_forecast" / "config" / "maps" / "terrain"


@pytest.fixture(scope="module")
def made():
    spec = importlib.util.spec_from_file_location("make_urban_canyon_wind", REPO / "scripts" /
                                                  "make_urban_canyon_wind.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    cwd = os.getcwd()
    os.chdir(REPO)  # the script's paths are from the repository root
    try:
        return module, *module.urban_canyon_wind()
    finally:
        os.chdir(cwd)


def _streets(c: np.ndarray) -> np.ndarray:
    """Cell centres (m) in a street band of urban.yaml (blocks at 40-100, 140-200, 240-300, 340-400 m)."""
    return ~(((c > 40) & (c < 100)) | ((c > 140) & (c < 200)) | ((c > 240) & (c < 300)) | ((c > 340) & (c < 400)))


def test_the_script_makes_the_shipped_file(made) -> None:
    _, tpl, check = made
    (shipped,) = load_npz(TERRAIN / "urban_canyon_wind.npz")
    assert shipped.grid == tpl.grid == load_terrain(TERRAIN / "urban.yaml").grid
    np.testing.assert_allclose(shipped.components, tpl.components, atol=2e-3)  # rounded to mm/s
    assert check["max_abs_divergence_per_s"] < 1e-9
    assert 6.0 < check["max_speed_mps"] < 9.0


def test_no_wind_in_the_buildings_and_channelled_in_the_streets(made) -> None:
    module, tpl, _ = made
    vm = load_terrain(TERRAIN / "urban.yaml")
    u, v, w = tpl.components
    assert np.all(tpl.components[:, vm.occupied] == 0.0)
    x, y, z = tpl.grid.cell_centres()
    interior = (x > 40) & (x < 400) & (y > 40) & (y < 400)  # inside the block grid
    canopy = (z > 10) & (z < 30) & ~vm.occupied  # below every roof (the lowest is 30 m)
    east_west = canopy & interior & _streets(y) & ~_streets(x)  # the canyons along the wind
    north_south = canopy & interior & _streets(x) & ~_streets(y)  # the streets across it
    speed = np.hypot(u, v)
    assert speed[east_west].mean() > 2.0 * speed[north_south].mean()
    assert abs(np.degrees(np.arctan2(v[east_west].mean(), u[east_west].mean()))) < 10.0  # along the street
    assert abs(u[north_south].mean()) < 0.5 < v[north_south].mean()  # sheltered across, along the street north
    # at 35 m: over a 30 m roof (the roof layer, in the lee of its upwind neighbour) slower than in the canyons
    k = 3
    roof = (vm.ground_m == 30.0) & interior[k] & ~vm.occupied[k]
    canyon = interior[k] & _streets(y[k]) & ~_streets(x[k])
    assert speed[k][roof].mean() < 0.6 * speed[k][canyon].mean()
    # above the roofs (110-120 m) the approach flow's direction, stronger, and little vertical wind left
    top = speed[-1]
    heading = np.degrees(np.arctan2(v[-1].mean(), u[-1].mean()))
    assert abs(heading - module.DIRECTION_DEG) < 3.0
    assert top.mean() > speed[east_west].mean() + 1.5
    assert np.abs(w[-1]).max() < 1.5 and np.abs(w[canopy]).mean() < 0.3
