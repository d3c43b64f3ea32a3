"""Write the ridge_shear scenario's wind: ``src/drift_forecast/config/maps/terrain/ridge_shear_wind.npz``.

A westerly (toward +x, east) of 3 m/s at 10 m above the local ground of ``ridge.yaml``, grown with the height
above the terrain by the power law ``u(z) = u_ref (z / 10 m)^0.3`` (a strong neutral-to-stable shear: 5.7 m/s at
80 m, 7.1 m/s at 160 m above the ground; zero at and below it), as ``drift_forecast.wind_profile.profile_drift``
makes it. A 3-D template on 24 x 24 columns of 40 m (the column's ground the highest terrain in it) and the
terrain's 12 layers of 20 m, so that the planner, the controller's forecast and the simulator's truth all fly the
same sheared wind (a 2-D template would be grown by the planner only). Run from the repository root::

    .venv/bin/python scripts/make_ridge_shear_wind.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from drift_forecast.sources import save_npz
from drift_forecast.terrain import load_terrain
from drift_forecast.wind_profile import WindProfile, profile_drift
from hpf_common.grid import GridSpec
from hpf_common.template import DriftTemplate

TERRAIN = Path("src/drift_forecast/config/maps/terrain")
U_REF_MPS, REFERENCE_M, EXPONENT = 3.0, 10.0, 0.3


def main() -> None:
    vm = load_terrain(TERRAIN / "ridge.yaml")
    ny, nx = vm.grid.shape[1:]
    columns = GridSpec.square((0.0, 0.0), 40.0, (ny // 2, nx // 2))
    flat = DriftTemplate(columns, np.stack([np.full(columns.shape, U_REF_MPS), np.zeros(columns.shape)]),
                         name="ridge_shear")
    grid = GridSpec(vm.grid.origin, (40.0, 40.0, vm.grid.spacing_m[2]), (vm.grid.shape[0], *columns.shape))
    ground = vm.ground_m.reshape(ny // 2, 2, nx // 2, 2).max(axis=(1, 3))
    tpl = profile_drift(flat, grid, WindProfile("power", REFERENCE_M, exponent=EXPONENT), ground_m=ground)
    print(save_npz(TERRAIN / "ridge_shear_wind.npz", tpl))


if __name__ == "__main__":
    main()
