"""Acceleration-controlled unicycle (differential-drive robot, TurtleBot3 Burger-like).

State ``x = [x_p, y_p, theta, v, omega]`` (m, m, rad, m/s, rad/s), input
``u = [a, alpha]`` (m/s^2, rad/s^2); the paper's equation (1):

.. math::

    \\dot x = [v\\cos\\theta,\\ v\\sin\\theta,\\ \\omega,\\ 0,\\ 0]^T
              + [0, 0, 0, e_1, e_2]^T u .

Reference point: the body centre, a distance ``l`` ahead of the wheel axle,
``p_v = (x_p + l cos th, y_p + l sin th)`` (paper eq. 12), with velocity
``v_v = (v cos th - l w sin th, v sin th + l w cos th)`` (eq. 13) and

.. math::

    \\dot v_v = \\underbrace{\\begin{bmatrix} -v\\omega\\sin\\theta - l\\omega^2\\cos\\theta \\\\
                                   v\\omega\\cos\\theta - l\\omega^2\\sin\\theta\\end{bmatrix}}_{a_0}
              + \\underbrace{\\begin{bmatrix}\\cos\\theta & -l\\sin\\theta \\\\
                                  \\sin\\theta & l\\cos\\theta\\end{bmatrix}}_{B_v} u .
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from c3bf._math import broadcast_shape, cos, sin, stack_matrix, stack_vector
from c3bf.errors import C3BFInputError
from c3bf.models.base import LIMIT_GAIN, LimitRows, Model, PointKinematics, interval_rows, register_model, unpack_state


@dataclass(frozen=True)
class UnicycleParams:
    """TurtleBot3 Burger-like parameters.

    Sources: ROBOTIS TurtleBot3 Burger specification (max 0.22 m/s, 2.84 rad/s,
    footprint 138 x 178 mm, so a 0.105 m enclosing radius about the body centre).
    ``l`` is the body-centre offset ahead of the axle (the Burger's axle sits
    about 3-5 cm behind its geometric centre). Acceleration limits are
    conservative figures for the Dynamixel XL430 drive.

    Attributes
    ----------
    l : float
        Offset of the reference point ahead of the axle, m (> 0 gives relative
        degree one in ``alpha``).
    radius : float
        Vehicle enclosing radius ``w/2``, m.
    a_max, alpha_max : float
        Symmetric input bounds, m/s^2 and rad/s^2.
    v_max, omega_max : float
        Forward speed and turn-rate limits, m/s, rad/s: used by the reference
        controllers and, as limit barriers, by the safety filter
        (:meth:`Unicycle.limit_rows`); the reverse-speed limit ``v_rev``
        defaults to ``v_max``.
    """

    l: float = 0.05
    radius: float = 0.105
    a_max: float = 1.0
    alpha_max: float = 6.0
    v_max: float = 0.22
    omega_max: float = 2.84


@register_model("unicycle")
class Unicycle(Model):
    """Acceleration-controlled unicycle, see module docstring."""

    n = 5
    m = 2
    dim = 2
    state_names = ("x", "y", "theta", "v", "omega")
    input_names = ("a", "alpha")
    Params = UnicycleParams
    speed_state = 3  # the speed limits bound the wheel-axle speed |v|

    def _validate_params(self) -> None:
        super()._validate_params()
        p = self.params
        if p.l < 0 or p.radius < 0 or p.a_max <= 0 or p.alpha_max <= 0:
            raise C3BFInputError(f"unicycle: expected l >= 0, radius >= 0, a_max > 0, alpha_max > 0; got {p}")

    def _default_bounds(self):
        p = self.params
        return np.array([-p.a_max, -p.alpha_max]), np.array([p.a_max, p.alpha_max])

    def limit_defaults(self) -> dict[str, float]:
        """``v_max``, ``v_rev`` (= ``v_max``), ``omega_max`` from the parameters, and ``gain`` (1/s)."""
        p = self.params
        return {"v_max": p.v_max, "v_rev": p.v_max, "omega_max": p.omega_max, "gain": LIMIT_GAIN}

    def limit_rows(self, x: np.ndarray, values: dict[str, float] | None = None) -> LimitRows:
        """Speed and turn-rate limits ``-v_rev <= v <= v_max``, ``|omega| <= omega_max`` as CBF rows.

        ``v_dot = a`` and ``omega_dot = alpha``, so the barriers ``v_max - v``,
        ``v + v_rev``, ``omega_max - omega``, ``omega_max + omega`` have relative
        degree one and ``h_dot + k h >= 0`` reads

        .. math:: a \\le k (v_{max} - v),\\quad a \\ge -k (v + v_{rev}),\\quad
                  |\\alpha + k\\omega| \\le k\\,\\omega_{max}

        (:func:`~c3bf.models.base.interval_rows`), over batch axes (..., 5).
        """
        q = self.limit_defaults() if values is None else values
        _, shape, (_, _, _, v, w) = unpack_state(x, 5, "unicycle state x")
        A, b = interval_rows([(v, 0, -q["v_rev"], q["v_max"]), (w, 1, -q["omega_max"], q["omega_max"])],
                             2, shape, q["gain"])
        return LimitRows(A, b, ("v_max", "v_rev", "omega_max", "omega_min"))

    def hold_bounds(self, u_min=None, u_max=None, values=None) -> tuple[float, float]:
        """``(0, a)`` with ``a = sqrt((a_max + l w_max^2)^2 + (v_max w_max + l alpha_max)^2)``.

        In the body frame ``dv_v/dt = (a - l omega^2, v omega + l alpha)`` (module docstring), whose
        norm is largest at ``|a| = a_max``, ``|alpha| = alpha_max`` (the box), ``|v| = max(v_max, v_rev)``,
        ``|omega| = omega_max`` (the limit ``values``); ``B_p = 0``.
        """
        q = self.limit_defaults() if values is None else values
        a_m, al_m = self._box_abs(u_min, u_max)
        l, v, w = self.params.l, max(q["v_max"], q.get("v_rev", q["v_max"])), q["omega_max"]
        return 0.0, math.hypot(a_m + l * w * w, v * w + l * al_m)

    def f(self, x: np.ndarray) -> np.ndarray:
        """``f(x) = [v cos th, v sin th, omega, 0, 0]`` for ``x`` (..., 5); shape (..., 5)."""
        _, shape, (_, _, th, v, w) = unpack_state(x, 5, "unicycle state x")
        return stack_vector([v * cos(th), v * sin(th), w, 0.0, 0.0], shape)

    def g(self, x: np.ndarray) -> np.ndarray:
        """``g = [0, 0, 0, e_1, e_2]^T`` (constant) for ``x`` (..., 5); shape (..., 5, 2)."""
        return self._integrator_input(x)

    def dynamics(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Eq. (1) written out, ``x_dot = [v cos th, v sin th, omega, a, alpha]`` (exactly ``f + g u``).

        ``x`` (..., 5) and ``u`` (..., 2) with broadcasting batch axes; returns (..., 5).
        """
        _, xshape, (_, _, th, v, w) = unpack_state(x, 5, "unicycle state x")
        _, ushape, (a, alpha) = unpack_state(u, 2, "unicycle input u")
        shape = broadcast_shape(xshape, ushape)
        return stack_vector([v * cos(th), v * sin(th), w, a, alpha], shape)

    def point(self, x: np.ndarray) -> PointKinematics:
        """Body-centre kinematics, paper eqs. (12)-(13) and the module docstring, over batch axes."""
        l = self.params.l
        _, shape, (x0, y0, th, v, w) = unpack_state(x, 5, "unicycle state x")
        c, s = cos(th), sin(th)
        return PointKinematics(
            position=stack_vector([x0 + l * c, y0 + l * s], shape),
            velocity=stack_vector([v * c - l * w * s, v * s + l * w * c], shape),
            accel_drift=stack_vector([-v * w * s - l * w * w * c, v * w * c - l * w * w * s], shape),
            accel_input=stack_matrix([[c, -l * s], [s, l * c]], shape),
        )

    def _point_lists(self, x: list) -> tuple:
        # float twin of point(): same expressions, B_v given by columns
        l = self.params.l
        th, v, w = x[2], x[3], x[4]
        c, s = math.cos(th), math.sin(th)
        return (
            [x[0] + l * c, x[1] + l * s],
            [v * c - l * w * s, v * s + l * w * c],
            [-v * w * s - l * w * w * c, v * w * c - l * w * w * s],
            [[c, s], [-l * s, l * c]],
            None,
        )
