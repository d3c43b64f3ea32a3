"""hpf_planner: the drift-aware harmonic potential field planner (Masoud, eq. 8-11; section IV), ROS-free core.

Front doors:

- :mod:`hpf_planner.planning`: ``plan()``, one start and goal: solve, guidance, path, metrics (``hpf-plan``'s library).
- :mod:`hpf_planner.pipeline`: ``plan_mission``, map, forecast, start and goal to the plan the vehicle is given.
- :mod:`hpf_planner.plan_result`: ``PlanOutcome``, what a 2-D and a 3-D plan both hold and write to plan.json.
- :mod:`hpf_planner.plan_3d`: the same over terrain in 3-D, with :mod:`hpf_planner.climb_limit` (a fixed-wing's
  flight-path angle: a vertical conductance on the terrain's slope envelope).

The solve and what is built from it:

- :mod:`hpf_planner.solver`: the finite-volume system, algebraic multigrid and the solve loop (eq. 8, 10, 11).
- :mod:`hpf_planner.time_optimal`: time-optimal (Zermelo) guidance from one linear PDE (Varadhan), 2-D and 3-D.
- :mod:`hpf_planner.plan_mode`: the one place that picks between the two.
- :mod:`hpf_planner.navigation`, :mod:`hpf_planner.streamline`, :mod:`hpf_planner.walls`: guidance -grad V and
  its field lines (eq. 1 / 7), no flux into walls.
- :mod:`hpf_planner.cost_to_go`, :mod:`hpf_planner.metrics`: the paper's cost U (eq. 2, 3), length, flight time.
- :mod:`hpf_planner.policies`, :mod:`hpf_planner.breakaway`, :mod:`hpf_planner.arrival`: one policy per template,
  breakaway switching, the earliest arrival through the forecast.
- :mod:`hpf_planner.margin`, :mod:`hpf_planner.pursuit`: the clearance margin; the launch along the plan.

The planner node's state machines (ROS-free): :mod:`~hpf_planner.replanner`, :mod:`~hpf_planner.replanner_3d`,
:mod:`~hpf_planner.replan_inputs`, :mod:`~hpf_planner.plan_worker`, :mod:`~hpf_planner.plan_request`,
:mod:`~hpf_planner.plan_tracking`, :mod:`~hpf_planner.lockstep`, :mod:`~hpf_planner.planner_params`.

ROS: :mod:`hpf_planner.planner_node` and its codec :mod:`hpf_planner.codec`. Applications: ``hpf-plan``
(:mod:`~hpf_planner.cli`, :mod:`~hpf_planner.cli_3d`) and its figures (:mod:`~hpf_planner.plotting`,
:mod:`~hpf_planner.plotting_3d`, :mod:`~hpf_planner.plot_parts`, :mod:`~hpf_planner.figure_worker`). Importing the
package imports none of them.
"""

__all__ = ["arrival", "breakaway", "climb_limit", "cost_to_go", "lockstep", "margin", "metrics", "navigation",
           "pipeline", "plan_3d", "plan_mode", "plan_request", "plan_result", "plan_tracking", "plan_worker",
           "planner_params", "planning", "policies", "pursuit", "replan_inputs", "replanner", "replanner_3d",
           "solver", "streamline", "time_optimal", "walls"]
