"""hpf_bringup: ``hpf-mission``, which flies a scenario with every node, and the scenario and launch files.

ROS-free: :mod:`~hpf_bringup.scenario` (the scenario files), :mod:`~hpf_bringup.parameter_names` (the names
each node declares), :mod:`~hpf_bringup.supervision` (when the goal goes out, when the flight is over),
:mod:`~hpf_bringup.report` and :mod:`~hpf_bringup.figures` (the record, summary and the paper's figures),
:mod:`~hpf_bringup.sweep` (forecast-error sweeps), :mod:`~hpf_bringup.executables`.

ROS: :mod:`~hpf_bringup.ros_mission` (running the nodes), :mod:`~hpf_bringup.mission_node` (the supervisor),
:mod:`~hpf_bringup.recording` (what it records, with which QoS), :mod:`~hpf_bringup.ros_lifecycle` (the lifecycle
manager), :mod:`~hpf_bringup.ros_report`; the command :mod:`~hpf_bringup.mission`.
"""

__all__ = ["executables", "figures", "mission", "parameter_names", "recording", "report", "ros_lifecycle",
           "ros_mission", "ros_report", "scenario", "supervision", "sweep"]
