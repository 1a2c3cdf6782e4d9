"""The model interface every node and tool uses, and the loader for model files.

An *arm model* maps nine positive tensions to the arm's shape.  The paper's
constant-curvature model is :class:`ConstantCurvatureModel`; the mismatch
doctor exports augmented models (an ``effects:`` block in the arm file) that
``model/augmented.py`` turns into objects with the same methods.
"""

from __future__ import annotations

import os
from typing import Protocol, runtime_checkable

import numpy as np

from . import kinematics as kin
from .measurement import measured_markers, parse_measurement
from .params import ArmParams, load_arm


@runtime_checkable
class ArmModel(Protocol):
    arm: ArmParams

    def tip_pose(self, tensions: np.ndarray) -> kin.Pose: ...

    def backbone(self, tensions: np.ndarray, stations_per_section: int = 20,
                 stations: np.ndarray | None = None) -> kin.Backbone: ...

    def markers(self, tensions: np.ndarray, marker_stations: np.ndarray) -> np.ndarray: ...


def marker_positions_from_backbone(bb_fn, tensions: np.ndarray,
                                   marker_stations: np.ndarray,
                                   arm: ArmParams | None = None) -> np.ndarray:
    """Positions (M, K, 3) of markers at ``(section, fraction)`` stations (section 1-based),
    as the arm file's ``measurement:`` block says they are measured (``model/measurement.py``)."""
    ms = np.asarray(marker_stations, dtype=float).reshape(-1, 2)
    fractions = np.unique(ms[:, 1])
    bb = bb_fn(tensions, stations=fractions)
    n_frac = fractions.size
    idx = [1 + (int(sec) - 1) * n_frac + int(np.searchsorted(fractions, fr))
           for sec, fr in ms]
    if arm is None or not arm.measurement:
        return bb.position[:, idx]
    return measured_markers(parse_measurement(arm.measurement, arm.source),
                            bb.position[:, idx], bb.rotation[:, idx], ms, arm.n_sections)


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


_SECTION_ENDS = np.array([1.0])


def section_frames(model: ArmModel, tensions: np.ndarray) -> kin.Pose:
    """The frames at the end of every section, position (M, n, 3) and rotation
    (M, n, 3, 3); the last is the tip pose.  The model's own ``section_frames`` where it
    has one (the constant-curvature kernel's plain-float path), else its backbone at the
    section ends (what an augmented model's ``tip_pose`` computes anyway)."""
    own = getattr(model, "section_frames", None)
    if own is not None:
        return own(tensions)
    bb = model.backbone(tensions, stations=_SECTION_ENDS)
    return kin.Pose(position=bb.position[:, 1:], rotation=bb.rotation[:, 1:])


def model_from_params(arm: ArmParams, variant: str | None = None) -> ArmModel:
    """The constant-curvature model, or the augmented one when the file has ``effects``;
    both take displacements when the file's ``actuation`` says ``mode: displacement``."""
    if arm.displacement_driven and not arm.effects:
        from .displacement import DisplacementModel

        return DisplacementModel(arm if variant is None else arm.with_variant(variant))
    if arm.effects:
        from .augmented import AugmentedModel  # written by the mismatch doctor

        return AugmentedModel(arm if variant is None else arm.with_variant(variant))
    return ConstantCurvatureModel(arm, variant)


def load_model(path: str | os.PathLike[str] | None = None,
               variant: str | None = None) -> ArmModel:
    return model_from_params(load_arm(path), variant)
