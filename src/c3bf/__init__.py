"""c3bf: collision-cone control barrier function (C3BF) safety filters.

A safety filter changes a reference command as little as possible so that the
relative velocity between robot and obstacle stays out of the collision cone
(Tayal et al., "A Collision Cone Approach for Control Barrier Functions").

>>> import c3bf
>>> model = c3bf.make_model("unicycle")
>>> obs = c3bf.Obstacle(center=[2.0, 0.0], velocity=[-0.1, 0.0], radius=0.25)
>>> filt = c3bf.SafetyFilter(model, "c3bf")
>>> u, info = filt([0, 0, 0, 0.2, 0], [0.5, 0.0], [obs])
"""

from c3bf.barriers import (
    Barrier,
    LieDerivative,
    available_barriers,
    make_barrier,
)
from c3bf.errors import C3BFError, C3BFInputError, ScenarioError, UnsupportedObstacleError
from c3bf.filter import FilterInfo, SafetyFilter
from c3bf.geometry import Obstacle
from c3bf.models import Model, PointKinematics, available_models, make_model

__version__ = "0.1.0"

__all__ = [
    "Barrier",
    "LieDerivative",
    "available_barriers",
    "make_barrier",
    "C3BFError",
    "C3BFInputError",
    "ScenarioError",
    "UnsupportedObstacleError",
    "FilterInfo",
    "SafetyFilter",
    "Obstacle",
    "Model",
    "PointKinematics",
    "available_models",
    "make_model",
    "__version__",
]
