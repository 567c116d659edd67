"""Which models the compiled reference-point kinematics know, and their packed constants (numba; extra ``fast``).

:func:`c3bf._numba.single._kinematics` evaluates, for one state ``x``, the model's reference point

.. math::

    \\dot p_v = v_v + B_p u, \\qquad \\dot v_v = a_0 + B_v u

(``p_v, v_v, a_0`` (d), ``B_v, B_p`` (d, m); notes section 2), as the models' ``point``, from a packed
float vector: the model kind at ``_MK``, its scalar parameter at ``_MP`` and its extra constants from an
offset ``base`` on.  :func:`kinematics_vector` builds that vector for a model whose exact class the kernel
knows (a subclass may change ``point``: it is not covered), so that the general batched kernel
(:func:`c3bf.batch._kernels.filter_rows_general`) evaluates the kinematics per row instead of taking
NumPy's ``model.point`` over the batch.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from c3bf._numba import single
from c3bf.models.bicycle import Bicycle, BicycleExact
from c3bf.models.bicycle_steer import BicycleSteer
from c3bf.models.point_mass import PointMass2D, PointMass3D
from c3bf.models.quadrotor import Quadrotor
from c3bf.models.unicycle import Unicycle

__all__ = ["kinematics_vector"]


def _none(model: Any) -> np.ndarray:  # noqa: ARG001 - a model without extra constants
    return np.zeros(0)


#: exact model class -> (kind of single._kinematics, its scalar parameter, its extra constants)
_KINDS: dict[type, tuple[int, Callable[[Any], float], Callable[[Any], np.ndarray]]] = {
    Unicycle: (single.UNICYCLE, lambda m: float(m.params.l), _none),
    Bicycle: (single.BICYCLE, lambda m: float(m.params.l_r), _none),
    BicycleExact: (single.BICYCLE, lambda m: float(m.params.l_r), _none),
    PointMass2D: (single.POINT2D, lambda m: 0.0, _none),
    PointMass3D: (single.POINT3D, lambda m: 0.0, _none),
    Quadrotor: (single.QUADROTOR, lambda m: 0.0, single.quadrotor_extras),
    BicycleSteer: (single.BICYCLE_STEER, lambda m: 0.0,
                   lambda m: np.array([m.params.l_f, m.params.l_r], dtype=float)),
}

#: where the extra constants start in the vector of :func:`kinematics_vector`
BASE = max(single._MK, single._MP) + 1


def kinematics_vector(model: Any) -> np.ndarray | None:
    """The constants of :func:`c3bf._numba.single._kinematics` for ``model``, or None for a model it does not know.

    Parameters
    ----------
    model : Model
        Covered when its exact class is one of the built-in models with compiled kinematics.

    Returns
    -------
    ndarray or None
        ``P`` with the kind at ``single._MK``, the parameter at ``single._MP`` and the extras from
        :data:`BASE` on; pass ``P, BASE`` to the kernel.
    """
    entry = _KINDS.get(type(model))
    if entry is None:
        return None
    kind, param, extras = entry
    ext = np.asarray(extras(model), dtype=float).reshape(-1)
    P = np.zeros(BASE + ext.shape[0])
    P[single._MK] = kind
    P[single._MP] = param(model)
    P[BASE:] = ext
    return P
