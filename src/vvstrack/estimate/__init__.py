"""Estimation of an articulated object's configuration from marker centres (paper Sect. III-V)."""

from .bounds import camera_frame_pose_covariance, covariance_from_jacobian, cramer_rao_bound
from .estimator import STATUSES, Estimator, State
from .gain import AdaptiveGain
from .rigid import RigidBaseline, RigidEstimate, kabsch, kabsch_batch

__all__ = [
    "STATUSES",
    "AdaptiveGain",
    "Estimator",
    "RigidBaseline",
    "RigidEstimate",
    "State",
    "camera_frame_pose_covariance",
    "covariance_from_jacobian",
    "cramer_rao_bound",
    "kabsch",
    "kabsch_batch",
]
