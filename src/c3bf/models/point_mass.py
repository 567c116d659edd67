"""Point mass (double integrator) in 2D and 3D, paper eq. (24).

State ``x = [p, v]``, input ``u = a`` (m/s^2): ``p_dot = v``, ``v_dot = u``.
Reference point ``p_v = p``, ``v_v = v``, ``a_0 = 0``, ``B_v = I``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from c3bf._math import broadcast_shape
from c3bf.errors import C3BFInputError
from c3bf.models.base import LIMIT_GAIN, LimitRows, Model, PointKinematics, register_model, unpack_state


@dataclass(frozen=True)
class PointMassParams:
    """Point mass parameters.

    Attributes
    ----------
    radius : float
        Enclosing radius, m.
    a_max : float
        Symmetric per-axis acceleration bound, m/s^2.
    v_max : float
        Speed used by reference controllers and the speed limit of the safety
        filter (:meth:`_PointMass.limit_rows`), m/s.
    """

    radius: float = 0.1
    a_max: float = 2.0
    v_max: float = 1.0


class _PointMass(Model):
    Params = PointMassParams

    def _validate_params(self) -> None:
        super()._validate_params()
        if self.params.radius < 0 or self.params.a_max <= 0:
            raise C3BFInputError(f"{self.name}: expected radius >= 0 and a_max > 0; got {self.params}")

    def _default_bounds(self):
        a = self.params.a_max
        return -a * np.ones(self.dim), a * np.ones(self.dim)

    def limit_defaults(self) -> dict[str, float]:
        """``v_max`` from the parameters and ``gain`` (1/s)."""
        return {"v_max": self.params.v_max, "gain": LIMIT_GAIN}

    def hold_bounds(self, u_min=None, u_max=None, values=None) -> tuple[float, float]:
        """``(0, |(max(|u_min_i|, |u_max_i|))_i|)``: ``dv/dt = u``, whatever the speed."""
        return 0.0, float(np.linalg.norm(self._box_abs(u_min, u_max)))

    def limit_rows(self, x: np.ndarray, values: dict[str, float] | None = None) -> LimitRows:
        """Speed limit ``|v| <= v_max`` as one CBF row, over batch axes (..., 2d).

        .. math:: h = \\frac{v_{max}^2 - |v|^2}{2 v_{max}}, \\qquad
                  \\dot h = -\\frac{v^T u}{v_{max}}, \\qquad
                  -\\frac{v^T}{v_{max}} u \\ge -k h .

        Relative degree one wherever ``v != 0`` (at ``v = 0``, ``h = v_max / 2 > 0``).
        Under a zero-order hold of period ``dt`` the speed at the samples stays
        below ``sqrt(v_max^2 + dt |u|^2 / k)`` (docs/validity.md).
        """
        q = self.limit_defaults() if values is None else values
        d, vmax = self.dim, q["v_max"]
        X, shape, _ = unpack_state(x, 2 * d, f"{self.name} state x")
        v = X[..., d:]
        h = (vmax * vmax - np.sum(v * v, axis=-1)) / (2.0 * vmax)
        A = (-v / vmax)[..., None, :]
        b = (-q["gain"] * h)[..., None]
        return LimitRows(A, b, ("v_max",))

    def f(self, x: np.ndarray) -> np.ndarray:
        """``f(x) = [v, 0]`` for ``x`` (..., 2d); shape (..., 2d)."""
        d = self.dim
        X, shape, _ = unpack_state(x, 2 * d, f"{self.name} state x")
        out = np.zeros(shape + (2 * d,))
        out[..., :d] = X[..., d:]
        return out

    def g(self, x: np.ndarray) -> np.ndarray:
        """``g = [0, I]^T`` (constant) for ``x`` (..., 2d); shape (..., 2d, d)."""
        return self._integrator_input(x)

    def dynamics(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``x_dot = [v, u]`` (exactly ``f + g u``) for ``x`` (..., 2d), ``u`` (..., d); shape (..., 2d)."""
        d = self.dim
        X, xshape, _ = unpack_state(x, 2 * d, f"{self.name} state x")
        U, ushape, _ = unpack_state(u, d, f"{self.name} input u")
        out = np.empty((broadcast_shape(xshape, ushape)) + (2 * d,))
        out[..., :d] = X[..., d:]
        out[..., d:] = U
        return out

    def point(self, x: np.ndarray) -> PointKinematics:
        """``p_v = p``, ``v_v = v``, ``a_0 = 0``, ``B_v = I`` over batch axes (fresh, writable arrays)."""
        d = self.dim
        X, shape, _ = unpack_state(x, 2 * d, f"{self.name} state x")
        Bv = np.zeros(shape + (d, d))
        Bv[..., :, :] = np.eye(d)
        return PointKinematics(
            position=X[..., :d].copy(),
            velocity=X[..., d:].copy(),
            accel_drift=np.zeros(shape + (d,)),
            accel_input=Bv,
        )

    def _point_lists(self, x: list) -> tuple:
        d = self.dim
        eye = [[1.0 if i == j else 0.0 for i in range(d)] for j in range(d)]
        return list(x[:d]), list(x[d:]), [0.0] * d, eye, None


@register_model("point2d")
class PointMass2D(_PointMass):
    """Planar double integrator."""

    n, m, dim = 4, 2, 2
    state_names = ("x", "y", "vx", "vy")
    input_names = ("ax", "ay")


@register_model("point3d")
class PointMass3D(_PointMass):
    """Spatial double integrator."""

    n, m, dim = 6, 3, 3
    state_names = ("x", "y", "z", "vx", "vy", "vz")
    input_names = ("ax", "ay", "az")
