"""Quadrotor with four rotor thrusts as inputs (Crazyflie 2.1 numbers), paper eq. (5).

State ``x = [p (3), p_dot (3), phi, theta, psi, omega (3, body rates)]``,
input ``u = [f_1, f_2, f_3, f_4]`` (N).  With ``R = Rz(psi) Ry(theta) Rx(phi)``
(body to world), ``T = sum f_i`` and the mixer ``tau = M u``:

.. math::

    \\ddot p = -g e_3 + R e_3 T / m, \\quad
    [\\dot\\phi, \\dot\\theta, \\dot\\psi]^T = W^{-1}\\omega, \\quad
    \\dot\\omega = I^{-1}(M u - \\omega \\times I\\omega).

Mixer layouts (arm length ``L``, yaw coefficient ``c_tau = k_m / k_f`` in m):

* ``"+"`` (the paper's): rows ``L[1 0 -1 0]``, ``L[0 1 0 -1]``, ``c_tau[1 -1 1 -1]``
  (rotor 1 on +y, 2 on -x, 3 on -y, 4 on +x);
* ``"x"`` (how the Crazyflie flies; M1 front-right, M2 back-right, M3 back-left,
  M4 front-left): ``L/sqrt2 [-1 -1 1 1]``, ``L/sqrt2 [-1 1 1 -1]``, ``c_tau[-1 1 -1 1]``.

The paper writes the yaw row as ``L c_tau [...]`` with a dimensionless
``c_tau``; here ``c_tau`` carries the length.

Reference point: ``p_v = p + R [0, 0, l]`` (eq. 19), so with ``R_dot = R [omega]_x``

.. math::

    v_v = \\dot p + l R(\\omega\\times e_3), \\qquad
    \\dot v_v = \\ddot p + l R\\,(\\omega\\times(\\omega\\times e_3) + \\dot\\omega\\times e_3),

which puts the body-rate dynamics, hence all four thrusts, into ``dv/dt``
(relative degree one, eq. 21).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from c3bf._math import FloatOrArray, broadcast_shape, cos, cross, matvec, norm_last, sin, stack_matrix, stack_vector, tan
from c3bf.errors import C3BFInputError
from c3bf.models.base import LIMIT_GAIN, LimitRows, Model, PointKinematics, register_model, unpack_state

#: smoothing of the norms in the speed-limit barrier, ``|z|_eps = sqrt(|z|^2 + eps^2) >= |z|``: of the
#: reference-point velocity (m/s) and of the body rates (rad/s; large, so that the barrier's curvature
#: ``l / eps`` stays small under a zero-order hold, at a cost of at most ``l eps`` = 5 cm/s of speed)
LIMIT_EPS_V = 1e-2
LIMIT_EPS_W = 1.0

#: gain ``k_t`` of the tilt HOCBF ``h_ddot + 2 k_t h_dot + k_t^2 h >= 0`` (1/s), twice
#: :data:`~c3bf.models.base.LIMIT_GAIN`: a tilt barrier slower than the attitude loop of the reference fights
#: it (quadrotor_oncoming at 2.1x the speed limit: 246 infeasible steps and a tumble at k_t = 2, 6 at 10,
#: none at 20); ``2 k_t T <= 1`` for the 100 Hz loops of the quadrotor scenarios is kept under a zero-order hold
TILT_GAIN = 2.0 * LIMIT_GAIN

GRAVITY = 9.81
#: ``S @ w == cross(w, e3)``
_CROSS_E3 = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])


@dataclass(frozen=True)
class QuadrotorParams:
    """Crazyflie 2.1 parameters.

    Sources: the cf2x description of gym-pybullet-drones (mass 0.027 kg, arm
    0.0397 m, Ixx = Iyy = 1.4e-5, Izz = 2.17e-5 kg m^2, kf = 3.16e-10,
    km = 7.94e-12 per RPM^2, thrust-to-weight 2.25), notes section 7.

    Attributes
    ----------
    mass : float, kg
    arm : float
        Arm length ``L`` (centre to rotor), m.
    inertia : tuple of 3 floats
        Principal moments ``(Ixx, Iyy, Izz)``, kg m^2.
    c_tau : float
        Yaw torque per unit thrust ``k_m / k_f``, m.
    thrust_to_weight : float
        Sets the per-rotor thrust bound ``[0, ttw m g / 4]``.
    layout : {"x", "+"}
        Mixer layout.
    l : float
        Offset of the reference point along the body z axis, m (a design choice:
        the paper does not give a number; > 0 gives relative degree one).
    radius : float
        Enclosing radius ``w/2`` (props included), m.
    g : float
        Gravity, m/s^2.
    v_max : float
        Speed used by reference controllers and the speed limit ``|p_dot| <= v_max``
        of the safety filter (:meth:`Quadrotor.limit_rows`), m/s.
    tilt_max : float
        Roll and pitch limit ``|phi|, |theta| <= tilt_max`` of the safety filter, rad
        (0.6 rad, about 34 deg: a permissive attitude envelope for a Crazyflie-class drone).
    yaw_rate_max : float
        Yaw-rate limit ``|omega_z| <= yaw_rate_max`` of the safety filter, rad/s (2 pi).
    """

    mass: float = 0.027
    arm: float = 0.0397
    inertia: tuple[float, float, float] = field(default=(1.4e-5, 1.4e-5, 2.17e-5))
    c_tau: float = 7.94e-12 / 3.16e-10
    thrust_to_weight: float = 2.25
    layout: str = "x"
    l: float = 0.05
    radius: float = 0.07
    g: float = GRAVITY
    v_max: float = 1.0
    tilt_max: float = 0.6
    yaw_rate_max: float = 2.0 * math.pi


def rotation_zyx(phi: FloatOrArray, theta: FloatOrArray, psi: FloatOrArray) -> np.ndarray:
    """Body-to-world rotation ``R = Rz(psi) Ry(theta) Rx(phi)``.

    Parameters
    ----------
    phi, theta, psi : float or ndarray
        Roll, pitch, yaw, rad; arrays broadcast against each other.

    Returns
    -------
    ndarray, shape (..., 3, 3)
        ``...`` is the broadcast shape of the angles (none for floats).
    """
    if isinstance(phi, float) and isinstance(theta, float) and isinstance(psi, float):
        shape: tuple[int, ...] = ()
    else:
        phi, theta, psi = (np.asarray(a, dtype=float) for a in (phi, theta, psi))
        shape = broadcast_shape(phi.shape, theta.shape, psi.shape)
    cf, sf = cos(phi), sin(phi)
    ct, st = cos(theta), sin(theta)
    cp, sp = cos(psi), sin(psi)
    return stack_matrix(
        [
            [cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
            [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
            [-st, ct * sf, ct * cf],
        ],
        shape,
    )


def mixer_matrix(layout: str, arm: float, c_tau: float) -> np.ndarray:
    """Torque map ``tau = M f`` (3 x 4) for the ``"+"`` or ``"x"`` layout (see module docstring)."""
    if layout == "+":
        L = arm
        return np.array([[L, 0.0, -L, 0.0], [0.0, L, 0.0, -L], [c_tau, -c_tau, c_tau, -c_tau]])
    if layout == "x":
        a = arm / math.sqrt(2.0)
        return np.array([[-a, -a, a, a], [-a, a, a, -a], [-c_tau, c_tau, -c_tau, c_tau]])
    raise C3BFInputError(f"quadrotor: layout must be 'x' or '+', got {layout!r}")


@register_model("quadrotor")
class Quadrotor(Model):
    """Quadrotor, see module docstring."""

    n = 12
    m = 4
    dim = 3
    state_names = ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "p", "q", "r")
    input_names = ("f1", "f2", "f3", "f4")
    Params = QuadrotorParams

    def _validate_params(self) -> None:
        super()._validate_params()
        p = self.params
        if len(p.inertia) != 3 or min(p.inertia) <= 0:
            raise C3BFInputError(f"quadrotor: inertia must be 3 positive moments, got {p.inertia}")
        if (p.mass <= 0 or p.arm <= 0 or p.thrust_to_weight <= 1 or p.l < 0 or p.radius < 0
                or not 0 < p.tilt_max < math.pi / 2 or p.yaw_rate_max <= 0):
            raise C3BFInputError(
                f"quadrotor: expected mass > 0, arm > 0, thrust_to_weight > 1, l >= 0, radius >= 0, "
                f"0 < tilt_max < pi/2, yaw_rate_max > 0; got {p}"
            )
        self.mixer = mixer_matrix(p.layout, p.arm, p.c_tau)
        self.I = np.asarray(p.inertia, dtype=float)
        self.I_inv = 1.0 / self.I
        self._Iinv_M = self.I_inv[:, None] * self.mixer
        self._rate_input = _CROSS_E3 @ self._Iinv_M  # d(omega_dot x e3)/du
        # body-frame input matrix of dv_v/dt: B_v = R K, K = e3 1^T / m + l d(omega_dot x e3)/du
        self._accel_input_body = np.outer(np.array([0.0, 0.0, 1.0 / p.mass]), np.ones(4)) + p.l * self._rate_input

    def _default_bounds(self):
        p = self.params
        fmax = p.thrust_to_weight * p.mass * p.g / 4.0
        return np.zeros(4), fmax * np.ones(4)

    @property
    def angular_accel_input(self) -> np.ndarray:
        """``J = I^-1 M`` (3 x 4, rad/s^2 per N): the input matrix of the body-rate dynamics of eq. (5),
        ``omega_dot = -I^-1 (omega x I omega) + J u`` (``M`` the mixer).  A read-only view."""
        view = self._Iinv_M.view()
        view.flags.writeable = False
        return view

    @property
    def hover_thrust(self) -> float:
        """Per-rotor thrust that balances gravity, N."""
        return self.params.mass * self.params.g / 4.0

    def limit_defaults(self) -> dict[str, float]:
        """``v_max``, ``tilt_max``, ``yaw_rate_max`` from the parameters, ``gain`` and ``tilt_gain`` (1/s)."""
        p = self.params
        return {"v_max": p.v_max, "tilt_max": p.tilt_max, "yaw_rate_max": p.yaw_rate_max,
                "gain": LIMIT_GAIN, "tilt_gain": TILT_GAIN}

    def limit_rows(self, x: np.ndarray, values: dict[str, float] | None = None) -> LimitRows:
        """Speed, tilt and yaw-rate limits as CBF rows ``A u >= b`` (7 rows), over batch axes (..., 12).

        **Speed** (row ``"v_max"``, relative degree one). ``p_dot`` itself has relative degree one only
        along the thrust axis ``R e3``; the reference point's velocity ``v_v = p_dot + l R (omega x e3)``
        has relative degree one in all four thrusts (module docstring), and
        ``|p_dot| <= |v_v| + l |(omega_x, omega_y)|`` (``R`` is a rotation).  So the barrier

        .. math:: h = v_{max} - |v_v|_{\\epsilon_v} - l\\,|(\\omega_x, \\omega_y)|_{\\epsilon_\\omega},
                  \\qquad |z|_\\epsilon = \\sqrt{|z|^2 + \\epsilon^2}

        (``LIMIT_EPS_V``, ``LIMIT_EPS_W``),

        implies ``|p_dot| <= v_max`` where ``h >= 0``; with ``n_v = v_v / |v_v|_eps``,
        ``n_w = (omega_x, omega_y) / |.|_eps`` and ``omega_dot = d_0 + J u`` (``J = I^-1 M``),

        .. math:: \\dot h = -n_v^T (a_0 + B_v u) - l\\, n_w^T (d_{0,xy} + J_{xy} u),

        and the row ``h_dot + k h >= 0`` is ``A u >= b`` with
        ``A = -n_v^T B_v - l n_w^T J_xy``, ``b = n_v^T a_0 + l n_w^T d_0,xy - k h``.

        **Tilt** (rows ``"roll_max"``, ``"roll_min"``, ``"pitch_max"``, ``"pitch_min"``, relative degree
        two). For an Euler angle ``s`` (roll ``phi`` or pitch ``theta``) the angle rate is
        ``s_dot = e_s(phi, theta) . omega`` with ``e_phi = (1, s_phi t_theta, c_phi t_theta)``,
        ``e_theta = (0, c_phi, -s_phi)``, so

        .. math:: \\ddot s = c_s + e_s^T J u, \\qquad
                  c_s = e_s^T d_0 + \\omega^T (\\partial_\\phi e_s\\, \\dot\\phi + \\partial_\\theta e_s\\, \\dot\\theta),

        with ``d_phi e_phi = (0, c_phi t_theta, -s_phi t_theta)``,
        ``d_theta e_phi = (0, s_phi, c_phi) / c_theta^2``, ``d_phi e_theta = (0, -s_phi, -c_phi)``,
        ``d_theta e_theta = 0``.  For ``h = s_max -+ s`` the HOCBF (Xiao & Belta)
        ``psi_1 = h_dot + k_t h``, ``psi_1_dot + k_t psi_1 >= 0``, i.e.
        ``h_ddot + 2 k_t h_dot + k_t^2 h >= 0`` (``k_t`` = ``tilt_gain``), is the row

        .. math:: \\mp e_s^T J\\, u \\ \\ge\\ \\pm (c_s + 2 k_t \\dot s) - k_t^2 (s_{max} \\mp s).

        Its safe set ``{h >= 0, psi_1 >= 0}`` is forward invariant where the rows hold, and implies
        ``|phi|, |theta| <= tilt_max`` (hover, ``omega = 0``, starts inside it).

        **Yaw rate** (rows ``"yaw_rate_max"``, ``"yaw_rate_min"``, relative degree one):
        ``h = w_z,max -+ omega_z``, ``omega_z_dot = d_0,z + J_z u``, rows
        ``-+ J_z u >= +- d_0,z - k (w_z,max -+ omega_z)``.  It bounds the body rates the sampled-data
        margin assumes (:meth:`hold_bounds`).
        """
        q = self.limit_defaults() if values is None else values
        X, shape, c = unpack_state(x, 12, "quadrotor state x")
        pk = self.point(X)
        l = self.params.l
        vv = pk.velocity
        nv_norm = np.sqrt(np.sum(vv * vv, axis=-1) + LIMIT_EPS_V * LIMIT_EPS_V)
        wxy = X[..., 9:11]
        nw_norm = np.sqrt(np.sum(wxy * wxy, axis=-1) + LIMIT_EPS_W * LIMIT_EPS_W)
        nv = vv / nv_norm[..., None]
        nw = wxy / nw_norm[..., None]
        h = q["v_max"] - nv_norm - l * nw_norm
        d0 = self._omega_dot_drift(X[..., 9:12])
        J = self._Iinv_M
        A = np.empty(shape + (7, 4))
        b = np.empty(shape + (7,))
        A[..., 0, :] = -np.einsum("...i,...ij->...j", nv, pk.accel_input) - l * (nw @ J[:2])
        b[..., 0] = np.sum(nv * pk.accel_drift, axis=-1) + l * np.sum(nw * d0[..., :2], axis=-1) - q["gain"] * h
        # tilt: Euler-angle rates and their second derivatives
        phi, th = np.asarray(c[6], dtype=float), np.asarray(c[7], dtype=float)
        w = X[..., 9:12]
        sf, cf, tt, ct = np.sin(phi), np.cos(phi), np.tan(th), np.cos(th)
        zero, one = np.zeros(shape), np.ones(shape)
        e_phi = np.stack([one, sf * tt, cf * tt], axis=-1)
        e_th = np.stack([zero, cf, -sf], axis=-1)
        phi_dot = np.sum(e_phi * w, axis=-1)
        th_dot = np.sum(e_th * w, axis=-1)
        de_phi = (np.stack([zero, cf * tt, -sf * tt], axis=-1) * phi_dot[..., None]
                  + np.stack([zero, sf, cf], axis=-1) * (th_dot / (ct * ct))[..., None])
        de_th = np.stack([zero, -sf, -cf], axis=-1) * phi_dot[..., None]
        kt, smax = q["tilt_gain"], q["tilt_max"]
        for j, (s_, e, de, s_dot) in enumerate(((phi, e_phi, de_phi, phi_dot), (th, e_th, de_th, th_dot))):
            cs = np.sum(e * d0, axis=-1) + np.sum(w * de, axis=-1)
            eJ = e @ J
            A[..., 1 + 2 * j, :] = -eJ
            b[..., 1 + 2 * j] = cs + 2.0 * kt * s_dot - kt * kt * (smax - s_)
            A[..., 2 + 2 * j, :] = eJ
            b[..., 2 + 2 * j] = -cs - 2.0 * kt * s_dot - kt * kt * (smax + s_)
        wz = X[..., 11]
        A[..., 5, :] = -J[2]
        b[..., 5] = d0[..., 2] - q["gain"] * (q["yaw_rate_max"] - wz)
        A[..., 6, :] = J[2]
        b[..., 6] = -d0[..., 2] - q["gain"] * (q["yaw_rate_max"] + wz)
        return LimitRows(A, b, ("v_max", "roll_max", "roll_min", "pitch_max", "pitch_min",
                                "yaw_rate_max", "yaw_rate_min"))

    def hold_bounds(self, u_min=None, u_max=None, values=None) -> tuple[float, float]:
        """``(0, a)``, ``a = g + max_box |K u| + l (w_xy (w_xy^2 + w_z^2)^(1/2) + c_I w_xy w_z)``.

        ``dv_v/dt = -g e3 + R K u + l R (omega x (omega x e3) + d_0 x e3)`` (module docstring,
        ``K = e3 1^T / m + l d(omega_dot x e3)/du``, constant): ``|omega x (omega x e3)| = |omega_xy| |omega|``
        and ``|d_0,xy| <= c_I |omega_xy| |omega_z|`` with ``c_I = max(|I_z - I_y| / I_x, |I_x - I_z| / I_y)``.
        The speed-limit barrier keeps ``l |omega_xy| <= v_max`` (``w_xy = v_max / l``) and the
        yaw-rate rows ``|omega_z| <= yaw_rate_max`` (``w_z``); ``max_box |K u|`` is taken over the 16
        corners of the thrust box (a convex function's maximum over a box).
        """
        q = self.limit_defaults() if values is None else values
        p = self.params
        lo = self.u_min if u_min is None else np.broadcast_to(np.asarray(u_min, dtype=float), (4,))
        hi = self.u_max if u_max is None else np.broadcast_to(np.asarray(u_max, dtype=float), (4,))
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))) or p.l == 0.0:
            return 0.0, math.inf
        corners = np.array(np.meshgrid(*[(a, b) for a, b in zip(lo, hi)], indexing="ij")).reshape(4, -1).T
        k_max = float(np.max(np.linalg.norm(corners @ self._accel_input_body.T, axis=1)))
        I = self.I
        c_i = max(abs(I[2] - I[1]) / I[0], abs(I[0] - I[2]) / I[1])
        w_xy, w_z = q["v_max"] / p.l, q["yaw_rate_max"]
        return 0.0, p.g + k_max + p.l * (w_xy * math.hypot(w_xy, w_z) + c_i * w_xy * w_z)

    def speed(self, x: np.ndarray):
        """``|p_dot|``, the speed of the centre of mass, m/s."""
        X, _, _ = unpack_state(x, 12, "quadrotor state x")
        return norm_last(X[..., 3:6])

    def rotation(self, x: np.ndarray) -> np.ndarray:
        """Body-to-world rotation at state ``x`` (..., 12); shape (..., 3, 3)."""
        _, _, c = unpack_state(x, 12, "quadrotor state x")
        return rotation_zyx(c[6], c[7], c[8])

    def _omega_dot_drift(self, w: np.ndarray) -> np.ndarray:
        """``-I^-1 (omega x I omega)`` for body rates ``w`` (..., 3)."""
        return -self.I_inv * cross(w, self.I * w)

    def f(self, x: np.ndarray) -> np.ndarray:
        """Drift of eq. (5) (gravity, Euler-angle rates ``W^-1 omega``, gyroscopic term), shape (..., 12)."""
        X, shape, c = unpack_state(x, 12, "quadrotor state x")
        phi, th, w0, w1, w2 = c[6], c[7], c[9], c[10], c[11]
        sf, cf, tt, ct = sin(phi), cos(phi), tan(th), cos(th)
        out = np.empty(shape + (12,))
        out[..., 0:3] = X[..., 3:6]
        out[..., 3:6] = (0.0, 0.0, -self.params.g)
        out[..., 6] = w0 + sf * tt * w1 + cf * tt * w2
        out[..., 7] = cf * w1 - sf * w2
        out[..., 8] = (sf * w1 + cf * w2) / ct
        out[..., 9:12] = self._omega_dot_drift(X[..., 9:12])
        return out

    def g(self, x: np.ndarray) -> np.ndarray:
        """Input matrix of eq. (5): ``R e3 1^T / m`` on ``p_ddot``, ``I^-1 M`` on ``omega_dot``; (..., 12, 4)."""
        R = self.rotation(x)
        G = np.zeros(R.shape[:-2] + (12, 4))
        G[..., 3:6, :] = (R[..., :, 2] / self.params.mass)[..., None]
        G[..., 9:12, :] = self._Iinv_M
        return G

    def point(self, x: np.ndarray) -> PointKinematics:
        """Kinematics of ``p_v = p + l R e3`` (eq. 19 and the module docstring), over batch axes."""
        p = self.params
        X, shape, c = unpack_state(x, 12, "quadrotor state x")
        R = rotation_zyx(c[6], c[7], c[8])
        w = X[..., 9:12]
        l = p.l
        w_x_e3 = stack_vector([c[10], -c[9], 0.0], shape)
        wd0 = self._omega_dot_drift(w)
        inner = cross(w, w_x_e3) + stack_vector([wd0[..., 1], -wd0[..., 0], 0.0], shape)
        a0 = l * matvec(R, inner)
        a0[..., 2] -= p.g
        return PointKinematics(
            position=X[..., 0:3] + l * R[..., :, 2],
            velocity=X[..., 3:6] + l * matvec(R, w_x_e3),
            accel_drift=a0,
            accel_input=R @ self._accel_input_body,
        )

    def _point_lists(self, x: list) -> tuple:
        # float twin of point(): same maths written out, B_v given by columns
        p = self.params
        cached = self.__dict__.get("_point_body_input")
        if cached is None:  # K = e3 1^T / m + l d(omega_dot x e3)/du, constant
            K = np.outer(np.array([0.0, 0.0, 1.0 / p.mass]), np.ones(4)) + p.l * self._rate_input
            cached = self._point_body_input = (K.T.tolist(), self.I.tolist(), self.I_inv.tolist())
        Kcols, (I0, I1, I2), (J0, J1, J2) = cached
        cf, sf = math.cos(x[6]), math.sin(x[6])
        ct, st = math.cos(x[7]), math.sin(x[7])
        cp, sp = math.cos(x[8]), math.sin(x[8])
        r00, r01, r02 = cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf
        r10, r11, r12 = sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf
        r20, r21, r22 = -st, ct * sf, ct * cf
        w0, w1, w2 = x[9], x[10], x[11]
        l = p.l
        # omega_dot drift = -I^-1 (w x I w)
        b0, b1, b2 = I0 * w0, I1 * w1, I2 * w2
        d0 = -J0 * (w1 * b2 - w2 * b1)
        d1 = -J1 * (w2 * b0 - w0 * b2)
        # inner = w x (w x e3) + (omega_dot drift) x e3, with w x e3 = (w1, -w0, 0)
        i0 = w1 * 0.0 - w2 * -w0 + d1
        i1 = w2 * w1 - w0 * 0.0 - d0
        i2 = w0 * -w0 - w1 * w1
        a0 = [
            l * (r00 * i0 + r01 * i1 + r02 * i2),
            l * (r10 * i0 + r11 * i1 + r12 * i2),
            l * (r20 * i0 + r21 * i1 + r22 * i2) - p.g,
        ]
        bv = [
            [r00 * k0 + r01 * k1 + r02 * k2, r10 * k0 + r11 * k1 + r12 * k2, r20 * k0 + r21 * k1 + r22 * k2]
            for k0, k1, k2 in Kcols
        ]
        return (
            [x[0] + l * r02, x[1] + l * r12, x[2] + l * r22],
            [x[3] + l * (r00 * w1 - r01 * w0), x[4] + l * (r10 * w1 - r11 * w0), x[5] + l * (r20 * w1 - r21 * w0)],
            a0,
            bv,
            None,
        )
