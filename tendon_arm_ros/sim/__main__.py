"""The simulated device's own process, started by :class:`~tendon_arm_ros.sim.McuProcess`
as ``python -m tendon_arm_ros.sim <fd>`` with ``fd`` its end of a socket pair."""

import signal
import sys
from multiprocessing.connection import Connection

from .process import _device_process

# Ctrl-C reaches the whole process group; the device stops when its parent says so or
# goes away (the socket closes), as hardware outlives a keystroke in the host's terminal
signal.signal(signal.SIGINT, signal.SIG_IGN)
_conn = Connection(int(sys.argv[1]))
_device_process(_conn.recv(), _conn)
