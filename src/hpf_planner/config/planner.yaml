# Parameters of hpf_planner/planner_node (docs/planner_node.md). Wind/drift vectors are the
# velocity of the air mass, the direction it moves TOWARD, m/s, ENU.
planner_node:
  ros__parameters:
    utility: paper              # Fu: paper (eq. 8) | ground-speed | harmonic
    # drift_weight, max_iterations, tolerance: unset = the solver's defaults (SolverOptions)
    # drift_weight: 0.85        # w in Fu = (1 - w cos)/2
    # max_iterations: 100       # outer conductance iterations per policy solve
    # tolerance: 1.0e-6         # relative nonlinear residual
    breakaway_mode: time-aware  # time-aware | paper (section IV exactly, time-agnostic)
    cruise_airspeed_mps: 15.0   # m/s: pass times, ground-speed utility
    target_radius_m: 0.0        # m, 0 = one planner cell
    goal_tolerance_m: 1.0  # a goal this close to the current one is the same goal: no new solve, m
    heartbeat_period_s: 0.1  # hpf/heartbeat period, s of steady time
    planning_resolution_m: 0.0  # m, 0 = the map's cell size
    unknown_is_obstacle: true   # map cells of -1 are obstacles
    dimensions: 2               # 3-D is rejected: no 3-D map on the wire yet
    # start_m: [10.0, 10.0]     # [x, y] start until uav/odom reports the vehicle; unset = wait for it
    hysteresis_m: 0.5           # breakaway margin, cost units (m)
    hysteresis_fraction: 0.02   # breakaway margin, fraction of the current cost
    workers: 0                  # solver processes, 0 = one per template up to the cores
    max_arrows: 40              # guidance arrows per axis in hpf/markers
    inflation_radius_m: 0.0     # m: clearance margin grown round obstacles and the map edge (0 = off)
    frame_id: map
