"""The paper's force-based constant-curvature model (eqs. (5)-(16)) as an arm model."""

from __future__ import annotations

import numpy as np

from . import kinematics as kin
from .measurement import marker_positions_from_backbone
from .params import ArmParams


class ConstantCurvatureModel:
    """The paper's force-based constant-curvature model (eqs. (5)-(16))."""

    def __init__(self, arm: ArmParams, variant: str | None = None) -> None:
        self.arm = arm if variant is None else arm.with_variant(variant)

    def curve_parameters(self, tensions: np.ndarray) -> kin.CurveParameters:
        return kin.curve_parameters(self.arm, tensions)

    def tip_pose(self, tensions: np.ndarray) -> kin.Pose:
        return kin.forward_kinematics(self.arm, tensions)

    def backbone(self, tensions: np.ndarray, stations_per_section: int = 20,
                 stations: np.ndarray | None = None) -> kin.Backbone:
        return kin.backbone(self.arm, tensions, stations_per_section=stations_per_section,
                            stations=stations)

    def markers(self, tensions: np.ndarray, marker_stations: np.ndarray) -> np.ndarray:
        return marker_positions_from_backbone(self.backbone, tensions, marker_stations,
                                              self.arm)

    def section_frames(self, tensions: np.ndarray) -> kin.Pose:
        return kin.section_end_frames(self.arm, tensions)

    def jacobian(self, tensions: np.ndarray, orientation: bool = False) -> np.ndarray:
        return kin.jacobian(self.arm, tensions, orientation=orientation)
