"""Vehicle models: dynamics and reference-point kinematics only (no barriers)."""

from c3bf.models.base import Model, PointKinematics, available_models, make_model, register_model
from c3bf.models.bicycle import Bicycle, BicycleExact, BicycleParams, slip_to_steering, steering_to_slip
from c3bf.models.bicycle_steer import BicycleSteer, BicycleSteerParams
from c3bf.models.point_mass import PointMass2D, PointMass3D, PointMassParams
from c3bf.models.quadrotor import Quadrotor, QuadrotorParams, mixer_matrix, rotation_zyx
from c3bf.models.unicycle import Unicycle, UnicycleParams

__all__ = [
    "Model",
    "PointKinematics",
    "available_models",
    "make_model",
    "register_model",
    "Unicycle",
    "UnicycleParams",
    "Bicycle",
    "BicycleExact",
    "BicycleParams",
    "BicycleSteer",
    "BicycleSteerParams",
    "steering_to_slip",
    "slip_to_steering",
    "Quadrotor",
    "QuadrotorParams",
    "mixer_matrix",
    "rotation_zyx",
    "PointMass2D",
    "PointMass3D",
    "PointMassParams",
]
