"""The simulated device: the arm's plant and a microcontroller on a pty (no ROS).

Outside ``hardware/`` because it simulates the arm with ``physics/``; ``hardware/`` is
the host side only.
"""

from .process import (
    DEFAULT_MARKER_STATIONS,
    Faults,
    McuProcess,
    MockConfig,
    ModelShapeProvider,
    PhysicsShapeProvider,
    PlantParams,
    PtyMcuServer,
    SensorParams,
    ShapeProvider,
    ShapeSample,
    SimulatedMcu,
    Telemetry,
    TendonPlant,
    build_server,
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
