"""Default parameters of the driver and mock nodes (``config/driver.yaml`` repeats them).

The mock's sensors and the driver's calibration share one factory table, so the mock
reads what the driver expects until a test or a user shifts one side on purpose.
"""

from __future__ import annotations

import math

COUNTS_PER_REV = 16384
SPOOL_RADIUS = 0.01  # m
METRES_PER_COUNT = 2 * math.pi * SPOOL_RADIUS / COUNTS_PER_REV
NEWTONS_PER_COUNT = [1.0e-3] * 9
LOAD_CELL_OFFSET = [1520.0, -830.0, 410.0, 2210.0, -1460.0, 95.0, -300.0, 1780.0, 640.0]
TENDON_STIFFNESS = [2.0e4] * 9

DRIVER_DEFAULTS: dict[str, object] = {
    "port": "",
    "baudrate": 2_000_000,
    "autostart": False,
    "enable_on_activate": True,
    "arm_file": "",
    "state_publish_rate": 200.0,
    "diagnostics_rate": 1.0,
    "command_timeout": 1.0,
    "trajectory_max_start_delay": 5.0,
    "link_timeout": 0.05,
    "handshake_timeout": 0.5,
    "reconnect_backoff_min": 0.05,
    "reconnect_backoff_max": 1.0,
    "tension_min": 2.0,
    "tension_max": 0.0,
    "abort_tension": 330.0,
    "tension_time_constant": 0.08,
    "tension_rate_limit": 400.0,
    "position_rate_limit": 0.5,
    "max_following_error": 0.01,
    "stall_timeout": 0.5,
    "stuck_load_cell_samples": 200,
    "realtime_priority": 20,
    "kp": [5.0e-4] * 9,
    "kd": [1.0e-6] * 9,
    "metres_per_count": [METRES_PER_COUNT] * 9,
    "newtons_per_count": NEWTONS_PER_COUNT,
    "load_cell_offset": LOAD_CELL_OFFSET,
    "tendon_stiffness": TENDON_STIFFNESS,
}

MOCK_DEFAULTS: dict[str, object] = {
    "port_link": "",
    "port_path": "",
    "arm_file": "",
    "physics_file": "",
    "state_rate": 1000,
    "watchdog_ms": 100,
    "shape_rate": 50.0,
    "marker_rate": 100.0,
    "marker_stations": [1.0, 0.5, 1.0, 1.0, 2.0, 0.5, 2.0, 1.0, 3.0, 0.5, 3.0, 1.0],
    "marker_noise": 0.0005,
    "load_cell_noise": 0.03,
    "counts_per_rev": COUNTS_PER_REV,
    "spool_radius": SPOOL_RADIUS,
    "tendon_stiffness": 2.0e4,
    "newtons_per_count": NEWTONS_PER_COUNT,
    "load_cell_offset": LOAD_CELL_OFFSET,
    "seed": 0,
    "realtime_priority": 20,
    "fault_drop_fraction": 0.0,
    "fault_corrupt_fraction": 0.0,
    "fault_truncate_fraction": 0.0,
    "fault_stall_motor": 0,
    "fault_stuck_load_cell": 0,
    "fault_stuck_load_cell_newtons": -1.0,
    "fault_unplugged": False,
    "fault_load_cell_spike": 0,
    "fault_load_cell_spike_newtons": 400.0,
    "fault_load_cell_spike_samples": 5,
}
