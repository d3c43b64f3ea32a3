"""hpf_common: the types every hpf-nav package shares, and the small ROS layer of its nodes.

ROS-free core (numpy; scipy.ndimage for the workspace):

- :mod:`hpf_common.grid`: ``GridSpec``, the regular grid every field lives on.
- :mod:`hpf_common.interpolate`: multilinear interpolation of a grid field.
- :mod:`hpf_common.template`: ``DriftTemplate``, one drift (wind) field and when it becomes valid.
- :mod:`hpf_common.timeline`: ``Forecast``, a sequence of templates through time (a template holds until the
  next one's start), and ``zermelo_ground_speed``.
- :mod:`hpf_common.workspace`: ``Workspace``, the occupancy grid the planner plans on and the vehicle nodes
  check against (obstacle masks, inflation, clearance), and the decoded maps of the wire: ``OccupancyMap``
  (``map``, 2-D) and ``VoxelMap`` (``map_3d``).
- :mod:`hpf_common.guidance`: ``GuidanceField``, the planner's unit -grad V over its grid (what the controller
  follows).
- :mod:`hpf_common.wind_profile`: wind that changes with height, 3-D templates from a 2-D field and a log or
  power-law profile (``WindProfile``, ``profile_drift``), or from stacked layers (``layered_drift``).
- :mod:`hpf_common.slope_envelope`: the lowest surface above a height field that a climb-limited vehicle can
  follow (the terrain files and the planner's climb limit).
- :mod:`hpf_common.liveness`: ``Liveness`` and ``Beat``, heartbeats on a steady clock.

ROS layer (:mod:`hpf_common.ros`, imported only by nodes and codecs): running a node and the managed-node
base class, one QoS profile per topic, parameter declaration, the status builder, stamps.
"""

__all__ = ["grid", "guidance", "interpolate", "liveness", "slope_envelope", "template", "timeline", "wind_profile",
           "workspace"]
