"""Kinematic bicycle (1/10-scale car) with the small-slip approximation, and the exact plant.

State ``x = [x_p, y_p, theta, v]`` (CoM position, heading, speed), input
``u = [a, beta]`` with ``beta`` the slip angle at the centre of mass,
``beta = atan(l_r tan(delta) / (l_f + l_r))`` (paper eq. 3).

Exact kinematic bicycle (paper eq. 2, used as the *plant*):

.. math:: \\dot x = [v\\cos(\\theta+\\beta),\\ v\\sin(\\theta+\\beta),\\ \\tfrac{v}{l_r}\\sin\\beta,\\ a]^T .

Small-slip control-affine form (paper eq. 4, used by the *filter*),
``cos beta ~ 1``, ``sin beta ~ beta``:

.. math::

    \\dot x = [v\\cos\\theta, v\\sin\\theta, 0, 0]^T
      + \\begin{bmatrix}0 & -v\\sin\\theta\\\\ 0 & v\\cos\\theta\\\\ 0 & v/l_r\\\\ 1 & 0\\end{bmatrix} u .

Reference point: the CoM, ``p_v = (x_p, y_p)``; the paper builds the relative
velocity from the *heading* velocity ``v_v = v (cos th, sin th)``, which is not
``dp_v/dt``:

.. math::

    \\dot p_v = v_v + \\underbrace{\\begin{bmatrix}0 & -v\\sin\\theta\\\\0 & v\\cos\\theta\\end{bmatrix}}_{B_p} u,
    \\qquad
    \\dot v_v = \\underbrace{\\begin{bmatrix}\\cos\\theta & -\\tfrac{v^2}{l_r}\\sin\\theta\\\\
                              \\sin\\theta & \\tfrac{v^2}{l_r}\\cos\\theta\\end{bmatrix}}_{B_v} u .

The ``B_p`` term (the "beta term", notes section 3) is what the paper's proof
skips; barriers here include it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from c3bf._math import broadcast_shape, cos, sin, stack_matrix, stack_vector
from c3bf.errors import C3BFInputError
from c3bf.models.base import LIMIT_GAIN, LimitRows, Model, PointKinematics, interval_rows, register_model, unpack_state


@dataclass(frozen=True)
class BicycleParams:
    """1/10-scale car (Stoch-Jeep / F1TENTH-like).

    Sources: a peer bicycle setup with wheelbase 0.4 m, ``l_r`` = 0.2 m,
    ``|a| <= 5`` m/s^2 and steering ``<= 32`` deg (notes, section 7); a 1/10 car
    is about 0.19 m wide and 0.45 m long.

    Attributes
    ----------
    l_f, l_r : float
        CoM to front / rear axle, m.
    radius : float
        Vehicle half-width ``w/2`` used to inflate obstacles, m.
    a_max : float
        Symmetric acceleration bound, m/s^2.
    delta_max : float
        Steering-angle bound, rad; the slip-angle bound follows from eq. (3).
    v_max : float
        Speed used by reference controllers and the forward-speed limit of
        the safety filter (:meth:`~c3bf.models.base.Model.limit_rows`; the
        reverse limit ``v_min`` defaults to ``-v_max``), m/s.
    """

    l_f: float = 0.2
    l_r: float = 0.2
    radius: float = 0.15
    a_max: float = 5.0
    delta_max: float = math.radians(32.0)
    v_max: float = 2.0


def steering_to_slip(delta, l_f: float, l_r: float):
    """Slip angle at the CoM, ``beta = atan(l_r tan(delta) / (l_f + l_r))`` (rad)."""
    return np.arctan(l_r * np.tan(delta) / (l_f + l_r))


def slip_to_steering(beta, l_f: float, l_r: float):
    """Inverse of :func:`steering_to_slip`: ``delta = atan((l_f + l_r) tan(beta) / l_r)`` (rad)."""
    return np.arctan((l_f + l_r) * np.tan(beta) / l_r)


class _BicycleBase(Model):
    n = 4
    m = 2
    dim = 2
    state_names = ("x", "y", "theta", "v")
    input_names = ("a", "beta")
    Params = BicycleParams
    speed_state = 3  # the speed limits bound |v|

    def _validate_params(self) -> None:
        super()._validate_params()
        p = self.params
        if p.l_f <= 0 or p.l_r <= 0 or p.radius < 0 or p.a_max <= 0 or not 0 < p.delta_max < math.pi / 2:
            raise C3BFInputError(
                f"{self.name}: expected l_f > 0, l_r > 0, radius >= 0, a_max > 0, 0 < delta_max < pi/2; got {p}"
            )

    def _default_bounds(self):
        p = self.params
        b = float(steering_to_slip(p.delta_max, p.l_f, p.l_r))
        return np.array([-p.a_max, -b]), np.array([p.a_max, b])

    def limit_defaults(self) -> dict[str, float]:
        """``v_max``, ``v_min`` (= ``-v_max``) from the parameters, and ``gain`` (1/s)."""
        p = self.params
        return {"v_max": p.v_max, "v_min": -p.v_max, "gain": LIMIT_GAIN}

    def limit_rows(self, x: np.ndarray, values: dict[str, float] | None = None) -> LimitRows:
        """Speed limits ``v_min <= v <= v_max``: ``v_dot = a``, so ``a <= k (v_max - v)``, ``a >= -k (v - v_min)``.

        (Relative degree one; :func:`~c3bf.models.base.interval_rows`.)  The
        slip angle is an input here, so its bound is the input box.
        """
        q = self.limit_defaults() if values is None else values
        _, shape, (_, _, _, v) = unpack_state(x, 4, f"{self.name} state x")
        A, b = interval_rows([(v, 0, q["v_min"], q["v_max"])], 2, shape, q["gain"])
        return LimitRows(A, b, ("v_max", "v_min"))

    def hold_bounds(self, u_min=None, u_max=None, values=None) -> tuple[float, float]:
        """``(v_m beta_m, sqrt(a_max^2 + (v_m^2 beta_m / l_r)^2))`` for the car's true motion.

        The plant is the exact bicycle: ``dp/dt = v (cos(th + beta), sin(th + beta))`` differs from the
        heading velocity ``v_v = v (cos th, sin th)`` the barrier uses by ``2 |v| sin(|beta|/2) <= v_m beta_m``,
        and ``dv_v/dt = a (cos th, sin th) + v th_dot (-sin th, cos th)`` with ``th_dot = v sin(beta) / l_r``
        (``v beta / l_r`` in the small-slip model, the larger of the two);
        ``v_m = max(v_max, -v_min)`` (the limit ``values``), ``beta_m``, ``a_max`` from the input box.
        """
        q = self.limit_defaults() if values is None else values
        a_m, b_m = self._box_abs(u_min, u_max)
        v = max(q["v_max"], -q.get("v_min", -q["v_max"]))
        return v * b_m, math.hypot(a_m, v * v * b_m / self.params.l_r)

    def steering_to_slip(self, delta):
        """Steering angle ``delta`` -> slip angle ``beta`` for this car (rad)."""
        return steering_to_slip(delta, self.params.l_f, self.params.l_r)

    def slip_to_steering(self, beta):
        """Slip angle ``beta`` -> steering angle ``delta`` for this car (rad)."""
        return slip_to_steering(beta, self.params.l_f, self.params.l_r)

    def point(self, x: np.ndarray) -> PointKinematics:
        """CoM kinematics with the heading velocity (module docstring), over batch axes."""
        _, shape, (x0, y0, th, v) = unpack_state(x, 4, f"{self.name} state x")
        c, s = cos(th), sin(th)
        k = v * v / self.params.l_r
        return PointKinematics(
            position=stack_vector([x0, y0], shape),
            velocity=stack_vector([v * c, v * s], shape),
            accel_drift=np.zeros(shape + (2,)),
            accel_input=stack_matrix([[c, -k * s], [s, k * c]], shape),
            vel_input=stack_matrix([[0.0, -v * s], [0.0, v * c]], shape),
        )

    def _point_lists(self, x: list) -> tuple:
        # float twin of point(): same expressions, input matrices given by columns
        th, v = x[2], x[3]
        c, s = math.cos(th), math.sin(th)
        k = v * v / self.params.l_r
        return [x[0], x[1]], [v * c, v * s], [0.0, 0.0], [[c, s], [-k * s, k * c]], [[0.0, 0.0], [-v * s, v * c]]


@register_model("bicycle")
class Bicycle(_BicycleBase):
    """Small-slip kinematic bicycle (control-affine, for the filter); its plant is exact."""

    input_in_velocity = True

    def f(self, x: np.ndarray) -> np.ndarray:
        """``f(x) = [v cos th, v sin th, 0, 0]`` (eq. 4) for ``x`` (..., 4); shape (..., 4)."""
        _, shape, (_, _, th, v) = unpack_state(x, 4, f"{self.name} state x")
        return stack_vector([v * cos(th), v * sin(th), 0.0, 0.0], shape)

    def g(self, x: np.ndarray) -> np.ndarray:
        """Small-slip input matrix (eq. 4) for ``x`` (..., 4); shape (..., 4, 2)."""
        _, shape, (_, _, th, v) = unpack_state(x, 4, f"{self.name} state x")
        return stack_matrix(
            [[0.0, -v * sin(th)], [0.0, v * cos(th)], [0.0, v / self.params.l_r], [1.0, 0.0]], shape
        )

    def plant(self) -> Model:
        return BicycleExact(self.params)


@register_model("bicycle-exact")
class BicycleExact(_BicycleBase):
    """Exact (nonlinear in ``beta``) kinematic bicycle, paper eq. (2): a plant, not control-affine.

    :meth:`f` and :meth:`g` give the linearisation about ``beta = 0`` (identical
    to :class:`Bicycle`) so that the class still fits the model interface;
    :meth:`dynamics` is exact.
    """

    input_in_velocity = True

    f = Bicycle.f
    g = Bicycle.g

    def dynamics(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Exact kinematic bicycle, eq. (2), for ``x`` (..., 4) and ``u`` (..., 2); shape (..., 4)."""
        _, xshape, (_, _, th, v) = unpack_state(x, 4, f"{self.name} state x")
        _, ushape, (a, beta) = unpack_state(u, 2, f"{self.name} input u")
        shape = broadcast_shape(xshape, ushape)
        return stack_vector(
            [v * cos(th + beta), v * sin(th + beta), v / self.params.l_r * sin(beta), a], shape
        )
