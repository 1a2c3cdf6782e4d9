"""The simulated device's own process, started by :class:`~tendon_arm_ros.sim.McuProcess`
as ``python -m tendon_arm_ros.sim <fd>`` with ``fd`` its end of a socket pair."""

import sys
from multiprocessing.connection import Connection

from .process import _device_process

_conn = Connection(int(sys.argv[1]))
_device_process(_conn.recv(), _conn)
