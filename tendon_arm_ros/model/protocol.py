"""What an arm model is: the methods every node, tool and fit calls on one.

An *arm model* maps the arm's nine inputs (tensions, or displacements for an arm whose
file says ``actuation: mode: displacement``) to its shape.  The models are
``model/constant_curvature.py`` (the paper's), ``model/displacement.py`` (behind series
springs) and ``model/augmented.py`` (the doctor's effects on top); ``model/factory.py``
picks one for an arm file.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from .kinematics import Backbone, Pose
from .params import ArmParams


@runtime_checkable
class ArmModel(Protocol):
    arm: ArmParams

    def tip_pose(self, tensions: np.ndarray) -> Pose: ...

    def backbone(self, tensions: np.ndarray, stations_per_section: int = 20,
                 stations: np.ndarray | None = None) -> Backbone: ...

    def markers(self, tensions: np.ndarray, marker_stations: np.ndarray) -> np.ndarray: ...
