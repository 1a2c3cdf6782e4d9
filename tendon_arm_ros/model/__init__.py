"""The paper's force-based mechanics model: pure numpy/scipy, no rclpy."""

from .base import ArmModel, ConstantCurvatureModel, load_model, model_from_params
from .kinematics import (
    Backbone,
    CurveParameters,
    Pose,
    TensionError,
    backbone,
    central_difference_jacobian,
    curve_parameters,
    forward_kinematics,
    jacobian,
    section_end_frames,
)
from .params import ArmParams, ArmParamsError, Limits, default_arm, joint_names, load_arm

__all__ = [
    "ArmModel",
    "ArmParams",
    "ArmParamsError",
    "Backbone",
    "ConstantCurvatureModel",
    "CurveParameters",
    "Limits",
    "Pose",
    "TensionError",
    "backbone",
    "central_difference_jacobian",
    "curve_parameters",
    "default_arm",
    "forward_kinematics",
    "jacobian",
    "joint_names",
    "load_arm",
    "load_model",
    "model_from_params",
    "section_end_frames",
]
