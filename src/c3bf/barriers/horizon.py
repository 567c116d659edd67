"""Time-horizon collision-cone CBF (``c3bf-horizon``): the cone truncated at ``t = tau``.

The paper's C3BF (:mod:`c3bf.barriers.cone`) forbids every relative velocity
that would *ever* lead to a collision along the straight relative path
``p(t) = p + v t``.  Among many slowly drifting obstacles far away, the cones
of several obstacles can cover every reachable relative velocity, and the QP
becomes infeasible (issue 9).  ``c3bf-horizon`` only counts collisions that the
straight relative motion would reach within the horizon ``tau`` (in the spirit
of velocity obstacles with a time horizon).

Construction
------------
With ``p = c - p_v``, ``v = c_dot - v_v``, ``s = sqrt(|p|^2 - r^2)``, the unclipped
time of closest approach ``t_c = -<p, v>/|v|^2`` and
``|p + v t|^2 = d_inf^2 + |v|^2 (t - t_c)^2`` (``d_inf`` the miss distance),
the C3BF factors as

.. math::

    h_{c3bf} = \\langle p, v\\rangle + \\|v\\| s
             = \\frac{\\|v\\|^2 (d_\\infty^2 - r^2)}{\\|v\\| s - \\langle p, v\\rangle}
    \\quad (\\langle p, v\\rangle < 0).

Replacing the miss distance over ``[0, inf)`` by the one over ``[0, tau]``,
``d_tau^2 = |p + v min(t_c, tau)|^2 = d_inf^2 + |v|^2 (t_c - tau)_+^2``, gives

.. math::

    h_\\tau(p, v) = \\langle p, v\\rangle + \\|v\\| s
        + \\frac{w^2}{\\|v\\| s - \\langle p, v\\rangle},
    \\qquad w = \\left(-\\langle p, v\\rangle - \\tau \\|v\\|^2\\right)_+ ,

i.e. ``h_tau = h_c3bf`` when the closest approach is within the horizon
(``t_c <= tau``, or moving apart) and
``h_tau = |v|^2 (|p + tau v|^2 - r^2) / (|v| s - <p, v>)`` when it is later.
Properties (for ``|p| > r``, ``v != 0``):

* ``h_tau >= 0`` iff ``|p + v t| >= r`` for every ``t`` in ``[0, tau]``
  (``t_c <= tau``: the C3BF cone test; ``t_c > tau``: the distance decreases on
  ``[0, tau]``, its minimum is at ``tau``);
* ``h_tau = h_c3bf`` wherever the closest approach lies within the horizon, and
  ``h_c3bf <= h_tau < 0`` where a collision within ``tau`` is possible but the
  closest approach is later: ``h_tau >= h_c3bf`` everywhere (a relaxation of the
  paper's constraint that still excludes every collision within ``tau``);
* C1: ``(.)_+^2`` is C1, and its denominator is ``>= -<p, v> > tau |v|^2 > 0``
  where ``w > 0``.

Forward invariance and relative degree (proof in docs/validity.md)
-------------------------------------------------------------------
``h`` is C1 outside the inflated obstacle and Lipschitz near its boundary, so
along a solution on which the filter enforces ``dh/dt >= -gamma h`` the
comparison lemma gives ``h(t) >= h(0) exp(-gamma t) >= 0``.  No solution with
``h >= 0`` can enter the obstacle: entering needs times with ``|p| < r`` and
``<p, v> < 0`` (``d|p|^2/dt = 2 <p, v>``), and there ``s < 0`` and
``w^2 / D < -<p, v>``, so ``h < 0`` (this uses ``dp/dt = v``: not for the paper's small-slip
bicycle, whose ``v`` is built on the heading velocity, a gap it shares with the C3BF).  The relative degree is one wherever
``dh/dv`` meets the range of the model's ``B_v`` (and ``B_p``), as for the C3BF:
``dh/dv = p + s v/|v| != 0`` where ``h_tau = h_c3bf``; on the boundary
``{h_tau = 0}`` beyond the horizon ``dh/dv = 2 tau |v|^2 (p + tau v) / D != 0``;
off the boundary ``dh/dv`` vanishes only on the head-on ray ``v = -a p/|p|`` at
one speed ``a`` (where ``h > 0``), and there ``L_f h + gamma h >= 0`` holds
whenever ``gamma tau >= 1``; the default ``tau`` is at least :data:`TAU_MIN` = 1 s
(the paper's ``gamma = 1``).

Regularisation (conservative, never NaN, flags as the C3BF)
-----------------------------------------------------------
``|v|`` -> ``psi`` of :func:`~c3bf.barriers.base.speed_term` (``|v| - eps <= psi <= |v|``, tilted at
rest so that a robot at rest may start outside the cone: docs/validity.md "Starting from rest") and
``s`` -> the regularised tangent length of :func:`~c3bf.barriers.base.tangent_length`, as in the C3BF; in the
last term ``|v| s`` is the same regularised product ``y`` (clipped at 0 inside
the obstacle) and the denominator gets ``+ mu``, ``mu = eps r``.  Since
``y + w^2/(y - <p, v> + mu)`` increases with ``y`` (``w <= -<p, v>``) and decreases
with ``mu``, the regularised ``h`` never exceeds the exact one; ``mu`` also makes
``h`` C1 at ``v = 0`` (without it ``h ~ max(<p, v>, 0)`` there).

Horizon
-------
``tau`` (s) is fixed by the option ``tau``; by default it is per obstacle
``tau_j = max(TAU_MIN, TAU_FACTOR r_j / v_max)``: the time the vehicle needs at
its speed limit ``v_max`` (option ``v_max``; :meth:`HorizonC3BF.for_model`
takes it from the model; :data:`DEFAULT_V_MAX` otherwise) to cover
``TAU_FACTOR = 4`` enclosing radii of that obstacle.

For a known scene :meth:`HorizonC3BF.for_scene` fixes one horizon from the input
bound and the obstacle speeds as well (issue 9):

.. math:: \\tau = \\max\\Big(\\tau_{min},\\ \\frac{v_{max} + v_{obs}}{a_{max}}
          + \\frac{\\mathrm{TAU\\_FACTOR}\\ r_{max}}{v_{max}}\\Big).

A predicted collision first constrains the filter when it is ``tau`` ahead.  To
avoid it with ``|a| <= a_max`` and ``|v| <= v_max`` the vehicle may have to cancel the
largest closing speed ``v_max + v_obs`` (``v_obs`` the fastest obstacle), which takes
``(v_max + v_obs) / a_max``, and then get out of the obstacle's way, at most
``TAU_FACTOR`` enclosing radii at its speed limit: the horizon covers both in
sequence.  Cone barriers that see a threat later than this can be left with no
input that avoids it (measured: a 1.4 s horizon collided in 48 of 200 random
TurtleBot encounters against 28 for the untruncated C3BF).  A fixed ``tau`` is also
what the compiled kernels take.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from c3bf._checks import positive
from c3bf.barriers import base
from c3bf.barriers.base import Barrier, register_barrier
from c3bf.barriers.cone import cone_terms, cone_terms_scalar
from c3bf.models.base import Model

__all__ = ["HorizonC3BF", "TAU_MIN", "TAU_FACTOR", "DEFAULT_V_MAX"]

#: smallest default horizon, s (``gamma tau >= 1`` for the paper's ``gamma = 1``)
TAU_MIN = 1.0
#: default horizon in enclosing radii travelled at the vehicle's speed limit
TAU_FACTOR = 4.0
#: speed limit used for the default horizon when none is given, m/s
DEFAULT_V_MAX = 1.0


@register_barrier("c3bf-horizon")
class HorizonC3BF(Barrier):
    """C3BF truncated at the time horizon ``tau`` (see module docstring for the maths).

    Parameters
    ----------
    tau : float, optional
        Horizon ``tau > 0``, s.  Default: per obstacle
        ``max(TAU_MIN, TAU_FACTOR r / v_max)``.
    v_max : float, optional
        Vehicle speed limit used by the default horizon, m/s (default
        :data:`DEFAULT_V_MAX`; :meth:`for_model` uses the model's).

    Raises
    ------
    C3BFInputError
        ``tau`` or ``v_max`` not a finite number > 0.
    """

    project_kinds = ()

    def __init__(self, tau: float | None = None, v_max: float | None = None) -> None:
        self.tau = None if tau is None else positive(tau, "c3bf-horizon tau", unit="s")
        self.v_max = None if v_max is None else positive(v_max, "c3bf-horizon v_max", unit="m/s")

    @classmethod
    def for_model(cls, model: Model, tau: float | None = None) -> "HorizonC3BF":
        """The barrier with the default horizon taken from ``model.params.v_max`` (m/s)."""
        return cls(tau=tau, v_max=float(model.params.v_max))

    @classmethod
    def for_scene(cls, model: Model, obstacle_speed: float, radius: float,
                  v_max: float | None = None, a_max: float | None = None) -> "HorizonC3BF":
        """The barrier with the scene's horizon (module docstring, "Horizon"), fixed.

        Parameters
        ----------
        model : Model
            Gives ``v_max`` (``model.speed_limit()``, else ``params.v_max``) and ``a_max``
            (``params.a_max``) unless given.
        obstacle_speed : float
            ``v_obs``, the largest obstacle speed of the scene, m/s (>= 0).
        radius : float
            ``r_max``, the largest enclosing radius (obstacle + robot radius + margins), m (> 0).
        v_max, a_max : float, optional
            Override the model's speed limit (m/s) and braking deceleration (m/s^2); without an
            ``a_max`` (no such parameter) the braking term is left out.
        """
        from c3bf._checks import non_negative

        vm = v_max if v_max is not None else model.speed_limit()
        if not math.isfinite(vm):
            vm = float(model.params.v_max)
        vm = positive(vm, "c3bf-horizon v_max", unit="m/s")
        am = a_max if a_max is not None else getattr(model.params, "a_max", None)
        vo = non_negative(obstacle_speed, "c3bf-horizon obstacle_speed", unit="m/s")
        r = positive(radius, "c3bf-horizon radius", unit="m")
        stop = 0.0 if am is None else (vm + vo) / positive(am, "c3bf-horizon a_max", unit="m/s^2")
        return cls(tau=max(TAU_MIN, stop + TAU_FACTOR * r / vm), v_max=vm)

    def horizon(self, r: Any) -> Any:
        """The horizon ``tau`` (s) used for enclosing radius ``r`` (float or ndarray, m)."""
        if self.tau is not None:
            return self.tau if np.ndim(r) == 0 else np.full(np.shape(r), self.tau)
        vmax = DEFAULT_V_MAX if self.v_max is None else self.v_max
        if np.ndim(r) == 0:
            return max(TAU_MIN, TAU_FACTOR * float(r) / vmax)
        return np.maximum(TAU_MIN, TAU_FACTOR * np.asarray(r, dtype=float) / vmax)

    def value_and_grad(self, p, v, r, axes):
        """``h_tau``, ``dh/dp``, ``dh/dv``, flags for stacked ``p, v`` (N, d) (module docstring)."""
        eps = base.SPEED_EPS
        pv, s, ds, vv, flags = cone_terms(p, v, r)
        speed, speed_p, speed_v = base.speed_term(p, v, r, s, ds, eps)
        y = speed * s
        y_p = (2.0 * speed * ds)[:, None] * p + s[:, None] * speed_p  # dy/dp, dy/dv
        y_v = s[:, None] * speed_v
        h = pv + y
        hp = v + y_p
        hv = p + y_v
        w = -pv - self.horizon(r) * vv
        act = w > 0.0
        if act.any():  # closest approach beyond the horizon: add w^2 / D
            tau = self.horizon(r)[act]
            pa, va, wa = p[act], v[act], w[act]
            outside = y[act] > 0.0
            ya = np.where(outside, y[act], 0.0)
            D = ya - pv[act] + eps * r[act]
            k = wa / D
            # dy+/dp, dy+/dv (zero inside the obstacle, where y <= 0)
            yp = np.where(outside[:, None], y_p[act], 0.0)
            yv = np.where(outside[:, None], y_v[act], 0.0)
            h[act] += wa * k
            hp[act] += k[:, None] * (-2.0 * va - k[:, None] * (yp - va))
            hv[act] += k[:, None] * (-2.0 * pa - (4.0 * tau)[:, None] * va - k[:, None] * (yv - pa))
        return h, hp, hv, flags

    def scalar_value_and_grad(self, p, v, r, axes):
        """:meth:`value_and_grad` for one obstacle in Python floats (same branches and formulas)."""
        eps = base.SPEED_EPS
        pv, s, ds, vv, _pp, flags = cone_terms_scalar(p, v, r)
        speed, speed_p, speed_v = base.speed_term_scalar(p, v, r, s, ds, eps)
        y = speed * s
        kp = 2.0 * speed * ds
        y_p = [kp * a + s * c for a, c in zip(p, speed_p)]  # dy/dp, dy/dv
        y_v = [s * c for c in speed_v]
        h = pv + y
        hp = [b + c for b, c in zip(v, y_p)]
        hv = [a + c for a, c in zip(p, y_v)]
        tau = self.horizon(r)
        w = -pv - tau * vv
        if w > 0.0:
            if not y > 0.0:
                y = 0.0
                y_p = y_v = [0.0] * len(p)
            k = w / (y - pv + eps * r)
            h += w * k
            hp = [g - k * (2.0 * b + k * (c - b)) for g, b, c in zip(hp, v, y_p)]
            hv = [g - k * (2.0 * a + 4.0 * tau * b + k * (c - a)) for g, a, b, c in zip(hv, p, v, y_v)]
        return h, hp, hv, flags
