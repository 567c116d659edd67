"""Barrier functions: collision cone (C3BF), projection C3BF, time-horizon C3BF, HOCBF, HO-sqrt, ellipse."""

from c3bf.barriers.base import (
    FLAG_BOUNDARY_BAND,
    FLAG_INSIDE,
    FLAG_LOW_SPEED,
    FLAG_NO_INPUT,
    FLAG_ENCLOSED,
    Barrier,
    LieBatch,
    LieDerivative,
    ObstacleArrays,
    available_barriers,
    flag_names,
    make_barrier,
    register_barrier,
    stack_obstacles,
)
from c3bf.barriers.cone import CollisionConeCBF, ProjectionC3BF
from c3bf.barriers.ellipse import EllipseCBF
from c3bf.barriers.hocbf import HOCBF, HOSqrtCBF
from c3bf.barriers.horizon import HorizonC3BF

__all__ = [
    "Barrier",
    "LieBatch",
    "LieDerivative",
    "ObstacleArrays",
    "available_barriers",
    "flag_names",
    "make_barrier",
    "register_barrier",
    "stack_obstacles",
    "CollisionConeCBF",
    "ProjectionC3BF",
    "HorizonC3BF",
    "HOCBF",
    "HOSqrtCBF",
    "EllipseCBF",
    "FLAG_LOW_SPEED",
    "FLAG_INSIDE",
    "FLAG_BOUNDARY_BAND",
    "FLAG_NO_INPUT",
    "FLAG_ENCLOSED",
]
