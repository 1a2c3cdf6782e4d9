# Parameters of the IK trajectory service (ik_node), any namespace.
# ros2 run tendon_arm_ros ik_node --ros-args -r __ns:=/tendon_arm --params-file ik.yaml
/**/ik_node:
  ros__parameters:
    arm_file: ""                  # arm YAML; empty = the package's config/arm.yaml (Table I)
    variant: ""                   # paper | consistent | empty = the file's
    waypoints: 150                # points of a `plan` line, start and goal included
    speed: 0.05                   # m/s along the achieved tip path
    lead_time: 1.0                # s before the first waypoint (longer if the tip is far)
    tension_rate: 60.0            # N/s, fastest tension change of any tendon (0 = off)
    goal_tolerance: 0.001         # m, accepted residual when a plan request's tolerance is 0
    tension_min: 2.0              # N: the driver's pretension floor; negative = arm file's limit
    tension_max: -1.0             # N; <= 0 = the arm file's limits.tension_max (300 N)
    arc_length_min_fraction: -1.0 # <= 0 = the arm file's limit (0.5)
    ik_tolerance: 1.0e-06         # m, IK convergence tolerance
    max_iterations: 100           # IK iterations per start
    unreachable_policy: clip      # path_request: clip | drop | reject
