"""hpf_controller: the vehicle side. Models, the hyper-state control law, the simulator, and their nodes.

ROS-free core:

- :mod:`hpf_controller.models`: vehicle models in the form of eq. 4 (the fixed-wing of eq. 5, the spherical
  system of eq. 22).
- :mod:`hpf_controller.control_law`: the hyper-state control law of eq. 15-18 with bounded controls.
- :mod:`hpf_controller.simulation`: the closed loop of a model in a drift field.
- :mod:`hpf_controller.state`: ``VehicleOdometry`` and ``ControlCommand``, what the nodes exchange.
- :mod:`hpf_controller.flight_modes`, :mod:`hpf_controller.hold`, :mod:`hpf_controller.failsafe`,
  :mod:`hpf_controller.planner_link`: the controller's modes (tracking, hold orbit, failsafe loiter) and its view
  of the planner.
- :mod:`hpf_controller.vehicle_sim`: the simulated vehicle's launcher, pacing and lockstep.
- :mod:`hpf_controller.parameters`, :mod:`hpf_controller.reporting`, :mod:`hpf_controller.frames`: parameter
  values to objects, how cores speak, ENU/FLU <-> NED/FRD.
- :mod:`hpf_controller.mavlink`: the MAVLink link, messages, ground-station and offboard modes.

ROS: ``controller_node``, ``simulator_node``, ``mavlink_bridge_node``, their codec :mod:`hpf_controller.codec` and
the world topics both vehicle nodes read (:mod:`hpf_controller.world_inputs`).
Importing the package imports none of them.
"""

__all__ = ["control_law", "failsafe", "flight_modes", "frames", "hold", "mavlink", "models", "parameters",
           "planner_link", "reporting", "simulation", "state", "vehicle_sim"]
