"""Wind that changes with height: :mod:`hpf_common.wind_profile`, offered here under its earlier name as well.

The profiles (log and power law over the terrain or a datum), the stacked layers and the unit helpers of
pressure-level forecasts live in the shared core, so that the planner's 3-D drift (``hpf_planner.plan_3d``)
builds on them without depending on drift_forecast.
"""

from hpf_common.wind_profile import *  # noqa: F403  (every public name of the shared module)

from hpf_common import wind_profile as _shared

__all__: list[str] = []
__all__ += _shared.__all__
