# Parameters of the driver and mock hardware nodes (ros__parameters).
# Start a node with:  --ros-args -r __ns:=/tendon_arm --params-file config/driver.yaml
# The per-channel arrays are in joint order tendon_1_1 ... tendon_3_3 (base section first).
# The driver's calibration (metres_per_count, newtons_per_count, load_cell_offset) matches
# the mock's factory sensors; on a real arm measure them per channel (docs/hardware.md).
# port / port_link: the mock makes a symlink at port_link to its pty; the driver opens it.
/**/driver_node:
  ros__parameters:
    port: /tmp/tendon_arm_mock_tty
    baudrate: 2000000
    autostart: false
    arm_file: ''
    state_publish_rate: 200.0
    diagnostics_rate: 1.0
    command_timeout: 1.0
    trajectory_max_start_delay: 5.0
    link_timeout: 0.05
    handshake_timeout: 0.5
    reconnect_backoff_min: 0.05
    reconnect_backoff_max: 1.0
    tension_min: 2.0
    tension_max: 0.0
    abort_tension: 330.0
    tension_time_constant: 0.08
    tension_rate_limit: 400.0
    position_rate_limit: 0.5
    max_following_error: 0.01
    stall_timeout: 0.5
    stuck_load_cell_samples: 200
    realtime_priority: 20
    kp: [0.0005, 0.0005, 0.0005, 0.0005, 0.0005, 0.0005, 0.0005, 0.0005, 0.0005]
    kd: [1.0e-06, 1.0e-06, 1.0e-06, 1.0e-06, 1.0e-06, 1.0e-06, 1.0e-06, 1.0e-06, 1.0e-06]
    metres_per_count: [3.834951969714103e-06, 3.834951969714103e-06, 3.834951969714103e-06, 3.834951969714103e-06,
      3.834951969714103e-06, 3.834951969714103e-06, 3.834951969714103e-06, 3.834951969714103e-06,
      3.834951969714103e-06]
    newtons_per_count: [0.001, 0.001, 0.001, 0.001, 0.001, 0.001, 0.001, 0.001, 0.001]
    load_cell_offset: [1520.0, -830.0, 410.0, 2210.0, -1460.0, 95.0, -300.0, 1780.0, 640.0]
    tendon_stiffness: [20000.0, 20000.0, 20000.0, 20000.0, 20000.0, 20000.0, 20000.0, 20000.0, 20000.0]
/**/mock_hardware_node:
  ros__parameters:
    port_link: /tmp/tendon_arm_mock_tty
    arm_file: ''
    physics_file: ''
    state_rate: 1000
    watchdog_ms: 100
    shape_rate: 50.0
    marker_rate: 100.0
    marker_stations: [1.0, 0.5, 1.0, 1.0, 2.0, 0.5, 2.0, 1.0, 3.0, 0.5, 3.0, 1.0]
    marker_noise: 0.0005
    load_cell_noise: 0.03
    counts_per_rev: 16384
    spool_radius: 0.01
    tendon_stiffness: 20000.0
    newtons_per_count: [0.001, 0.001, 0.001, 0.001, 0.001, 0.001, 0.001, 0.001, 0.001]
    load_cell_offset: [1520.0, -830.0, 410.0, 2210.0, -1460.0, 95.0, -300.0, 1780.0, 640.0]
    seed: 0
    realtime_priority: 20
    fault_drop_fraction: 0.0
    fault_corrupt_fraction: 0.0
    fault_truncate_fraction: 0.0
    fault_stall_motor: 0
    fault_stuck_load_cell: 0
    fault_stuck_load_cell_newtons: -1.0
    fault_unplugged: false
    fault_load_cell_spike: 0
    fault_load_cell_spike_newtons: 400.0
    fault_load_cell_spike_samples: 5
