"""Kinematic bicycle with the steering angle as a state: the car whose cone is built on its true velocity.

State ``x = [x_p, y_p, theta, v, delta]`` (CoM position, heading, speed,
steering angle of the front wheel; m, m, rad, m/s, rad), input
``u = [a, omega_delta]`` (acceleration and steering rate; m/s^2, rad/s).
With the slip angle at the centre of mass (paper eq. 3)

.. math:: \\beta(\\delta) = \\operatorname{atan}\\Big(\\frac{l_r \\tan\\delta}{l_f + l_r}\\Big),
          \\qquad \\psi = \\theta + \\beta(\\delta),

the exact kinematic bicycle (paper eq. 2, no small-angle approximation) with
``delta_dot = omega_delta`` is control-affine:

.. math::

    \\dot x = \\underbrace{[v\\cos\\psi,\\ v\\sin\\psi,\\ \\tfrac{v}{l_r}\\sin\\beta,\\ 0,\\ 0]^T}_{f(x)}
              + \\underbrace{[0, 0, 0, e_1, e_2]^T}_{g} u .

Reference point: the CoM, ``p_v = (x_p, y_p)``, with its *true* velocity
``v_v = dp_v/dt = v (cos psi, sin psi)``, a function of the state (so
``B_p = 0``: the barrier's ``h >= 0`` speaks about the car's real motion).
Differentiating ``v_v`` along the dynamics, with
``psi_dot = v sin(beta) / l_r + beta'(delta) omega_delta`` and

.. math:: \\beta'(\\delta) = \\frac{l_r (l_f + l_r)}{(l_f + l_r)^2\\cos^2\\delta + l_r^2\\sin^2\\delta},

gives, exactly,

.. math::

    \\dot v_v = \\underbrace{\\frac{v^2 \\sin\\beta}{l_r}\\begin{bmatrix}-\\sin\\psi\\\\ \\cos\\psi\\end{bmatrix}}_{a_0}
      + \\underbrace{\\begin{bmatrix}\\cos\\psi & -v\\beta'\\sin\\psi\\\\
                                  \\sin\\psi & v\\beta'\\cos\\psi\\end{bmatrix}}_{B_v} u .

``beta`` is computed as ``atan2(l_r sin delta, (l_f + l_r) cos delta)``, equal
to eq. (3) for ``|delta| < pi/2`` and smooth (never NaN) for every ``delta``.
The model does not clip ``delta``: ``delta_max`` is the hardware's steering
bound, which the reference controller respects and which the safety filter
keeps as a limit barrier (:meth:`BicycleSteer.limit_rows`).

Compare :class:`c3bf.models.bicycle.Bicycle` (registered ``bicycle``, the
paper's small-slip model with the slip angle as input): there the cone is
built on the heading velocity and ``dp_v/dt = v_v + B_p u``, so ``h >= 0`` does
not imply that the car keeps clear (docs/validity.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from c3bf._math import FloatOrArray, atan2, cos, sin, stack_matrix, stack_vector
from c3bf.errors import C3BFInputError
from c3bf.models.base import LIMIT_GAIN, LimitRows, Model, PointKinematics, interval_rows, register_model, unpack_state
from c3bf.models.bicycle import BicycleParams

__all__ = ["BicycleSteer", "BicycleSteerParams"]


@dataclass(frozen=True)
class BicycleSteerParams(BicycleParams):
    """The 1/10 car of :class:`~c3bf.models.bicycle.BicycleParams` with a steering actuator.

    Attributes
    ----------
    l_f, l_r, radius, a_max, v_max : float
        As :class:`~c3bf.models.bicycle.BicycleParams` (m, m, m, m/s^2, m/s).
    delta_max : float
        Steering-angle bound, rad: 0.4 rad, the steering clip of the paper
        authors' car scripts (notes, section 7).  Used by the reference
        controller; the model does not clip the state.
    delta_rate_max : float
        Symmetric steering-rate bound (the default bound of ``omega_delta``),
        rad/s: 3.2 rad/s, the default steering-velocity limit (``sv_max``) of
        the F1TENTH gym's 1/10 car.
    """

    delta_max: float = 0.4
    delta_rate_max: float = 3.2


@register_model("bicycle-steer")
class BicycleSteer(Model):
    """Exact kinematic bicycle, steering angle as state and steering rate as input (module docstring)."""

    n = 5
    m = 2
    dim = 2
    state_names = ("x", "y", "theta", "v", "delta")
    input_names = ("a", "delta_rate")
    Params = BicycleSteerParams
    speed_state = 3  # the speed limits bound |v|

    def _validate_params(self) -> None:
        super()._validate_params()
        p = self.params
        if (p.l_f <= 0 or p.l_r <= 0 or p.radius < 0 or p.a_max <= 0 or not 0 < p.delta_max < math.pi / 2
                or p.delta_rate_max <= 0):
            raise C3BFInputError(
                f"{self.name}: expected l_f > 0, l_r > 0, radius >= 0, a_max > 0, 0 < delta_max < pi/2, "
                f"delta_rate_max > 0; got {p}"
            )

    def _default_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        p = self.params
        return np.array([-p.a_max, -p.delta_rate_max]), np.array([p.a_max, p.delta_rate_max])

    def limit_defaults(self) -> dict[str, float]:
        """``v_max``, ``v_min`` (= ``-v_max``), ``delta_max`` from the parameters, and ``gain`` (1/s)."""
        p = self.params
        return {"v_max": p.v_max, "v_min": -p.v_max, "delta_max": p.delta_max, "gain": LIMIT_GAIN}

    def limit_rows(self, x: np.ndarray, values: dict[str, float] | None = None) -> LimitRows:
        """Speed ``v_min <= v <= v_max`` and steering ``|delta| <= delta_max`` as CBF rows.

        ``v_dot = a``, ``delta_dot = omega_delta`` (relative degree one):
        ``a <= k (v_max - v)``, ``a >= -k (v - v_min)``,
        ``|omega_delta + k delta| <= k delta_max``
        (:func:`~c3bf.models.base.interval_rows`), over batch axes (..., 5).
        """
        q = self.limit_defaults() if values is None else values
        _, shape, (_, _, _, v, delta) = unpack_state(x, 5, f"{self.name} state x")
        A, b = interval_rows([(v, 0, q["v_min"], q["v_max"]), (delta, 1, -q["delta_max"], q["delta_max"])],
                             2, shape, q["gain"])
        return LimitRows(A, b, ("v_max", "v_min", "delta_max", "delta_min"))

    def hold_bounds(self, u_min=None, u_max=None, values=None) -> tuple[float, float]:
        """``(0, sqrt(a_max^2 + (v_m (v_m sin(beta_m) / l_r + beta'_m omega_m))^2))``.

        ``v_v`` is the true CoM velocity (``B_p = 0``) and ``dv_v/dt = a e_psi + v psi_dot e_psi^perp`` with
        ``psi_dot = v sin(beta) / l_r + beta'(delta) omega_delta``; ``v_m = max(v_max, -v_min)`` and
        ``|delta| <= delta_max`` from the limit ``values``, ``beta_m = beta(delta_max)``,
        ``beta'_m = beta'(delta_max)`` (``beta'`` grows with ``|delta|``), ``a_max``, ``omega_m`` from the box.
        """
        q = self.limit_defaults() if values is None else values
        a_m, w_m = self._box_abs(u_min, u_max)
        v = max(q["v_max"], -q.get("v_min", -q["v_max"]))
        beta_m, dbeta_m = self.slip(float(min(q.get("delta_max", self.params.delta_max), math.pi / 2 - 1e-9)))
        return 0.0, math.hypot(a_m, v * (v * math.sin(beta_m) / self.params.l_r + dbeta_m * w_m))

    def slip(self, delta: FloatOrArray) -> tuple[FloatOrArray, FloatOrArray]:
        """Slip angle ``beta(delta)`` (eq. 3, via atan2) and its derivative ``beta'(delta)``; rad, 1.

        ``delta`` is a float or an ndarray (then both results are arrays of its shape).
        """
        p = self.params
        L = p.l_f + p.l_r
        sd, cd = sin(delta), cos(delta)
        beta = atan2(p.l_r * sd, L * cd)
        dbeta = p.l_r * L / (L * L * cd * cd + p.l_r * p.l_r * sd * sd)
        return beta, dbeta

    def f(self, x: np.ndarray) -> np.ndarray:
        """``f(x) = [v cos psi, v sin psi, v sin(beta) / l_r, 0, 0]`` for ``x`` (..., 5); shape (..., 5)."""
        _, shape, (_, _, th, v, delta) = unpack_state(x, 5, f"{self.name} state x")
        beta, _ = self.slip(delta)
        psi = th + beta
        return stack_vector([v * cos(psi), v * sin(psi), v * sin(beta) / self.params.l_r, 0.0, 0.0], shape)

    def g(self, x: np.ndarray) -> np.ndarray:
        """``g = [0, 0, 0, e_1, e_2]^T`` (constant) for ``x`` (..., 5); shape (..., 5, 2)."""
        return self._integrator_input(x)

    def point(self, x: np.ndarray) -> PointKinematics:
        """CoM kinematics with the true CoM velocity (module docstring), over batch axes; ``B_p = 0``."""
        _, shape, (x0, y0, th, v, delta) = unpack_state(x, 5, f"{self.name} state x")
        beta, dbeta = self.slip(delta)
        psi = th + beta
        c, s = cos(psi), sin(psi)
        k = v * v * sin(beta) / self.params.l_r
        w = v * dbeta
        return PointKinematics(
            position=stack_vector([x0, y0], shape),
            velocity=stack_vector([v * c, v * s], shape),
            accel_drift=stack_vector([-k * s, k * c], shape),
            accel_input=stack_matrix([[c, -w * s], [s, w * c]], shape),
        )

    def _point_lists(self, x: list) -> tuple:
        # float twin of point(): same expressions, B_v given by columns
        th, v, delta = x[2], x[3], x[4]
        beta, dbeta = self.slip(delta)
        psi = th + beta
        c, s = math.cos(psi), math.sin(psi)
        k = v * v * math.sin(beta) / self.params.l_r
        w = v * dbeta
        return [x[0], x[1]], [v * c, v * s], [-k * s, k * c], [[c, s], [-w * s, w * c]], None
