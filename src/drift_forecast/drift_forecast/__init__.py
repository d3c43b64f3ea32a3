"""drift_forecast: drift (wind) fields, forecast and map files, rosbag2 bags, and the forecast and map nodes.

ROS-free core:

- :mod:`drift_forecast.scenarios`: the built-in drift fields (the paper's Psi, eq. 3 and section VI).
- :mod:`drift_forecast.sources`: one front door for drift sources: scenarios, ``.npz`` and NetCDF files.
- :mod:`drift_forecast.netcdf`, :mod:`drift_forecast.axes`: CF NetCDF forecasts (ERA5, GFS, ...), one level or
  several (3-D), and their coordinate axes.
- :mod:`drift_forecast.maps`, :mod:`drift_forecast.terrain`: nav2 map YAML occupancy maps; 3-D obstacles from a
  height map or voxels.
- :mod:`drift_forecast.forecast`: the forecast node's logic: parameters, loading, the publish schedule.
- :mod:`drift_forecast.bags`: rosbag2 bags with ``rosbags``: record and read raw CDR messages.
- :mod:`drift_forecast.wind_profile`: :mod:`hpf_common.wind_profile` under its earlier name.

ROS: ``forecast_node``, ``map_node`` and the codec :mod:`drift_forecast.codec`; ``drift-bag``
(:mod:`~drift_forecast.bag_cli`). Importing the package imports none of them.
"""

__all__ = ["axes", "bags", "forecast", "maps", "netcdf", "scenarios", "sources", "terrain", "wind_profile"]
