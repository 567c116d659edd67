"""Clearance along the integration: between two RK4 steps, where the relative motion is known.

The simulators check the true clearance after every RK4 step of a zero-order hold.  Between two
steps ``t_j`` and ``t_j + h`` the relative position ``q(t) = c(t) - p_v(t)`` of a circle/sphere
centre (or of another robot) is known at both ends together with its rate ``q' = c_dot - dp_v/dt``,
so its cubic Hermite interpolant

.. math::

    q(t_j + \\tau h) \\approx H_{00}(\\tau)\\, q_j + H_{10}(\\tau)\\, h q'_j
        + H_{01}(\\tau)\\, q_{j+1} + H_{11}(\\tau)\\, h q'_{j+1}, \\qquad 0 \\le \\tau \\le 1,

(``H_00 = 2 tau^3 - 3 tau^2 + 1``, ``H_10 = tau^3 - 2 tau^2 + tau``, ``H_01 = -2 tau^3 + 3 tau^2``,
``H_11 = tau^3 - tau^2``) has an error ``O(h^4)`` and is exact for the point masses, whose relative
motion over a hold is quadratic in time.  :func:`segment_min_distance` evaluates it at
:data:`BETWEEN_SAMPLES` points per step (ends included) and returns the smallest ``|q|``.

``dp_v/dt`` is the *true* velocity of the reference point along the plant's flow
(:func:`point_rate`), not the velocity the barrier is built on (they differ for the paper's bicycle).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from c3bf.models.base import Model

__all__ = ["BETWEEN_SAMPLES", "HERMITE_BASIS", "segment_min_distance", "point_rate"]

#: points per RK4 step at which the interpolated relative motion is checked (ends included)
BETWEEN_SAMPLES = 9
_TAU = np.linspace(0.0, 1.0, BETWEEN_SAMPLES)
#: the cubic Hermite basis ``H_00, H_10, H_01, H_11`` at the sample points, shape (4, BETWEEN_SAMPLES), read-only
#: (the compiled loop of :mod:`c3bf._numba.sim` evaluates the interpolant with these same numbers)
HERMITE_BASIS = np.stack([2 * _TAU**3 - 3 * _TAU**2 + 1, _TAU**3 - 2 * _TAU**2 + _TAU,
                          -2 * _TAU**3 + 3 * _TAU**2, _TAU**3 - _TAU**2])
HERMITE_BASIS.flags.writeable = False
#: time step of the central difference of ``p_v`` along the flow in :func:`point_rate`, s
_FLOW_EPS = 1e-6


def segment_min_distance(q0: np.ndarray, dq0: np.ndarray, q1: np.ndarray, dq1: np.ndarray,
                         h: float) -> np.ndarray:
    """Smallest ``|q|`` over one step of length ``h`` from the cubic Hermite interpolant (module docstring).

    Parameters
    ----------
    q0, dq0, q1, dq1 : ndarray, shape (..., d)
        Relative position and its rate at the start and the end of the step (m, m/s).
    h : float
        Step, s.

    Returns
    -------
    ndarray, shape (...)
        ``min_tau |q(t_j + tau h)|`` over the :data:`BETWEEN_SAMPLES` points, m.
    """
    H = HERMITE_BASIS.reshape((4, BETWEEN_SAMPLES) + (1,) * np.ndim(q0))
    pts = H[0] * q0 + H[1] * (h * dq0) + H[2] * q1 + H[3] * (h * dq1)
    return np.sqrt(np.sum(pts * pts, axis=-1)).min(axis=0)


def point_rate(model: Model, dynamics: Callable, x: np.ndarray, u: np.ndarray,
               per_row: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Reference point ``p_v`` and its true rate ``dp_v/dt = (dp_v/dx) F(x, u)`` along the plant's flow.

    ``model`` gives ``p_v(x)`` (:meth:`~c3bf.models.base.Model.position`), ``dynamics`` is the plant's
    ``F(x, u)``; the rate is the central difference of ``p_v`` along ``F`` with a time step of
    ``1e-6`` s (error ``O(1e-12)`` relative), over batch axes ``x`` (..., n), ``u`` (..., m);
    ``per_row``: call ``dynamics`` once per row of a 2-D ``x`` (N, n) with the same ``u`` (m,).
    """
    x = np.asarray(x, dtype=float)
    if per_row and x.ndim == 2:  # a plant written for one state at a time
        xd = np.array([dynamics(xi, u) for xi in x], dtype=float).reshape(x.shape)
    else:
        xd = np.asarray(dynamics(x, u), dtype=float)
    p = np.asarray(model.position(x), dtype=float)
    rate = (np.asarray(model.position(x + _FLOW_EPS * xd)) - np.asarray(model.position(x - _FLOW_EPS * xd)))
    return p, rate / (2.0 * _FLOW_EPS)
