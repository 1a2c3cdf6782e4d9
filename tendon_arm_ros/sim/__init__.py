"""The simulated device: the arm and a microcontroller on a pty (pure numpy, no ROS).

By job: :mod:`.shape` (the arm's quasi-static shape, from the paper's model or the
Cosserat simulator), :mod:`.plant` (motors, spools and tendon springs), :mod:`.mcu` (the
device side of the serial protocol, with faults), :mod:`.pty_server` (the MCU on a pty)
and :mod:`.process` (the device in a process of its own; ``python -m tendon_arm_ros.sim``
is that process).  Outside ``hardware/`` because it simulates the arm with ``physics/``;
``hardware/`` is the host side and imports nothing of ``physics/``.
"""

from .mcu import Faults, SensorParams, SimulatedMcu
from .plant import PlantParams, TendonPlant
from .process import McuProcess, MockConfig, Telemetry, build_server
from .pty_server import PtyMcuServer
from .shape import (
    DEFAULT_MARKER_STATIONS,
    ModelShapeProvider,
    PhysicsShapeProvider,
    ShapeProvider,
    ShapeSample,
    shape_provider,
)

__all__ = [
    "DEFAULT_MARKER_STATIONS",
    "Faults",
    "McuProcess",
    "MockConfig",
    "ModelShapeProvider",
    "PhysicsShapeProvider",
    "PlantParams",
    "PtyMcuServer",
    "SensorParams",
    "ShapeProvider",
    "ShapeSample",
    "SimulatedMcu",
    "Telemetry",
    "TendonPlant",
    "build_server",
    "shape_provider",
]
