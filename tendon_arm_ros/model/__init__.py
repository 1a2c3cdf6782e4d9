"""The paper's force-based mechanics model: pure numpy/scipy, no rclpy."""

from .arm_file import default_arm, load_arm
from .constant_curvature import ConstantCurvatureModel
from .factory import load_model, model_from_params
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
from .params import ArmParams, ArmParamsError, Limits, joint_names
from .protocol import ArmModel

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
