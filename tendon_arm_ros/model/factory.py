"""The model an arm file asks for, and loading one from a file."""

from __future__ import annotations

import os

from .arm_file import load_arm
from .augmented import AugmentedModel
from .constant_curvature import ConstantCurvatureModel
from .displacement import DisplacementModel
from .params import ArmParams
from .protocol import ArmModel


def model_from_params(arm: ArmParams, variant: str | None = None) -> ArmModel:
    """The constant-curvature model, or the augmented one when the file has ``effects``
    (written by the mismatch doctor); both take displacements when the file's
    ``actuation`` says ``mode: displacement``."""
    if variant is not None:
        arm = arm.with_variant(variant)
    if arm.effects:
        return AugmentedModel(arm)
    if arm.displacement_driven:
        return DisplacementModel(arm)
    return ConstantCurvatureModel(arm)


def load_model(path: str | os.PathLike[str] | None = None,
               variant: str | None = None) -> ArmModel:
    return model_from_params(load_arm(path), variant)
