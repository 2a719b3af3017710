"""Estimation of an articulated object's configuration from marker centres (paper Sect. III-V)."""

from .bounds import camera_frame_pose_covariance, covariance_from_jacobian, cramer_rao_bound
from .estimator import Estimator, State
from .filter import ConstantVelocityFilter, FilterStep, rts_smooth
from .gain import AdaptiveGain
from .noise import NoiseScale
from .pnp import PnpPose, pnp_poses
from .rigid import RigidBaseline, RigidEstimate, kabsch, kabsch_batch
from .robust import CauchyLoss, HuberLoss, RobustLoss, SquaredLoss, TukeyLoss
from .solve import Solution, SolverStatus, solve_least_squares

__all__ = [
    "AdaptiveGain",
    "CauchyLoss",
    "ConstantVelocityFilter",
    "Estimator",
    "FilterStep",
    "HuberLoss",
    "NoiseScale",
    "PnpPose",
    "RigidBaseline",
    "RigidEstimate",
    "RobustLoss",
    "Solution",
    "SolverStatus",
    "SquaredLoss",
    "State",
    "TukeyLoss",
    "camera_frame_pose_covariance",
    "covariance_from_jacobian",
    "cramer_rao_bound",
    "kabsch",
    "kabsch_batch",
    "pnp_poses",
    "rts_smooth",
    "solve_least_squares",
]
