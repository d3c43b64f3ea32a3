"""The ROS layer every hpf-nav node shares (needs rclpy; the cores never import it).

- :mod:`hpf_common.ros.node`: ``ManagedNode`` (lifecycle), ``run_node``, ``close_executor``.
- :mod:`hpf_common.ros.qos`: ``qos(topic)``, one profile per topic (the contract's table and its additions).
- :mod:`hpf_common.ros.params`: ``Param`` and ``declare_parameters``, one way to declare parameters.
- :mod:`hpf_common.ros.status`: ``status_to_msg`` / ``status_from_msg``, one status builder.
- :mod:`hpf_common.ros.paths`: ``path_to_msg`` / ``path_from_msg``, the one nav_msgs/Path codec.
- :mod:`hpf_common.ros.cdr`: the serialized ``uav/odom`` and ``uav/cmd`` (read and written with ``struct``).
- :mod:`hpf_common.ros.stamps`: ``seconds_to_stamp``, ``stamp_to_seconds``, ``CodecError``.
"""

__all__ = ["cdr", "node", "params", "paths", "qos", "stamps", "status"]
