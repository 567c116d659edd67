"""Reference (nominal) controllers: the ``u_ref`` a safety filter modifies.

Every controller is a small class with ``__call__(t, x) -> u_ref`` and
validated parameters; :func:`make_reference` builds the right one for a model
from a scenario's ``[reference]`` table.  The class attribute ``defaults`` of
each controller is the one source of its gains.

Batch axes
----------
Every controller is vectorised.  Built from ``x0`` of shape ``(..., n)`` and a
goal or target velocity of shape ``(d,)`` or ``(..., d)`` (batch axes
broadcast; the result is :attr:`~ReferenceController.batch_shape`), it holds
one task per row, and ``ctrl(t, x)`` with ``x`` of shape ``(..., n)`` returns
``(..., m)``: row ``i`` equals the output of the controller built from row
``i`` alone.  A single state is computed with :mod:`math` on floats, exactly as
before; a batch with the same expressions in numpy (``if`` becomes
:func:`numpy.where`).  None of them knows about obstacles:
left alone they drive straight into whatever is in the way, which is what
makes a scenario test the filter.

Two kinds of task (``kind``):

* ``"goal"``: go to a goal point ``p_g`` at cruise speed ``V`` and stop there;
* ``"velocity"``: hold a target velocity ``v_t`` (speed and heading).

Each controller exposes ``direction`` (unit vector of the nominal motion, used
by the behaviour metrics), ``goal`` (or ``None``) and ``speed``; for a batch
they carry the batch axes (``speed`` is one number for a goal task, ``|v_t|``
per row for a velocity task).

Control laws (``wrap`` maps an angle to ``(-pi, pi]``):

* **Unicycle** (:class:`UnicyclePD`), PD on speed and heading, acceleration outputs:
  ``a = k_v (v_d - v)``, ``alpha = k_th wrap(th_d - th) - k_w omega``, with
  ``th_d = atan2(p_g - p)`` (``th_d = th`` within ``stop_radius`` of the goal),
  ``v_d = min(V, k_g |p_g - p|) max(cos(th_d - th), 0)`` for a goal (``k_g = k_v/4``:
  critically damped approach); within ``fold_radius`` of a goal that lies behind
  (an overshoot) the robot backs up to it (``th_d + pi``, ``v_d < 0``) instead of
  turning round; and ``th_d``, ``v_d = |v_t|`` from the target velocity otherwise.
* **Bicycle** (:class:`BicycleStanley`), PD on speed and Stanley steering on the
  line through the start along the task direction ``d`` (notes, section 7):
  ``delta = clip(wrap(th_d - th) + atan(k e / (k_s + v)), +-delta_max)`` with
  ``e`` the signed cross-track error of the front axle (positive to the right
  of the line), ``k = 0.2``, ``k_s = 0.5``, ``delta_max = 0.4`` rad; then
  ``beta = atan(l_r tan(delta) / (l_f + l_r))``; ``a = k_v (v_d - v)``.
* **Quadrotor** (:class:`QuadrotorPD`), cascaded: position -> velocity command
  ``v_c = sat_V(k_p (p_g - p))`` (or ``v_t``), desired acceleration
  ``a_d = k_v (v_c - v)`` (horizontal part saturated), desired force
  ``F = m (a_d + g e_3)``, collective thrust ``T = max(F . R e_3, 0)``, desired attitude
  (yaw ``psi_d = 0``, ZYX): ``phi_d = asin((F_x sin psi - F_y cos psi)/|F|)``,
  ``theta_d = atan2(F_x cos psi + F_y sin psi, F_z)`` (level, ``phi_d = theta_d = 0``,
  in the degenerate free fall ``F = 0``); attitude PD
  ``tau = I (k_a (eta_d - eta) - k_r omega)``; rotor thrusts from the inverse of
  the thrust/torque map ``[T; tau] = [1^T; M] f`` and clipped to the rotor
  bounds (reference only: the filter certifies with the bounds inside its QP).
* **Point mass** (:class:`PointMassPD`): ``a = clip(k_v (v_c - v))`` with ``v_c`` as
  for the quadrotor.

Default goal gains satisfy ``k_p <= k_v / 4`` so that the linear approach
``s^2 + k_v s + k_v k_p`` is critically damped or slower: no overshoot of the goal.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar, Mapping

import numpy as np

from c3bf._math import (
    asin,
    atan2,
    columns,
    cos,
    cross,
    dot_last,
    matvec,
    maximum,
    minimum,
    norm_last,
    select,
    sin,
    stack_vector,
    wrap_angle,
)
from c3bf._checks import non_negative, positive, real_array
from c3bf.errors import C3BFInputError
from c3bf.models.base import Model, unpack_state

__all__ = [
    "ReferenceController",
    "UnicyclePD",
    "BicycleStanley",
    "QuadrotorPD",
    "PointMassPD",
    "make_reference",
    "register_reference",
    "wrap_angle",
]


def _gain(value: Any, what: str, allow_zero: bool = False) -> float:
    """A gain or speed: a finite real number > 0 (>= 0 with ``allow_zero``); bools and strings are refused."""
    return non_negative(value, what) if allow_zero else positive(value, what)


def _task_vector(value: Any, size: int, what: str) -> np.ndarray:
    """A goal / target velocity: shape (size,) or (..., size), finite."""
    arr = real_array(value, what, expected=f"{size} numbers (or an array (..., {size}))")
    if arr.ndim == 0 or arr.shape[-1] != size or not np.all(np.isfinite(arr)):
        raise C3BFInputError(f"{what}: expected {size} finite numbers (or an array (..., {size})), got {value!r}")
    return arr


def _batch_shape(what: str, *shapes: tuple[int, ...]) -> tuple[int, ...]:
    try:
        return np.broadcast_shapes(*shapes)
    except ValueError:
        raise C3BFInputError(f"{what}: batch shapes {list(shapes)} do not broadcast") from None


def _unit_or(vec: np.ndarray, norm, tol: float, fallback: np.ndarray) -> np.ndarray:
    """``vec / norm`` where ``norm > tol``, ``fallback`` elsewhere (per row)."""
    if np.ndim(norm) == 0:
        return vec / norm if norm > tol else fallback.copy()
    ok = norm > tol
    return np.where(ok[..., None], vec / np.where(ok, norm, 1.0)[..., None], fallback)


class ReferenceController:
    """Base class: task bookkeeping shared by all reference controllers.

    Parameters
    ----------
    model : Model
    x0 : array_like, shape (n,) or (..., n)
        Initial state(s) (sets the start point and, without a goal, the line to follow).
    kind : {"goal", "velocity"}
    goal : array_like, shape (d,) or (..., d), optional
        Goal position of the reference point (``kind="goal"``), m.
    velocity : array_like, shape (d,) or (..., d), optional
        Target velocity (``kind="velocity"``), m/s.
    speed : float, optional
        Cruise speed towards a goal, m/s (default: the model's ``v_max``).
    **gains
        Overrides of the entries of :attr:`defaults` (floats).

    Attributes
    ----------
    batch_shape : tuple of int
        Broadcast of the batch axes of ``x0`` and of the goal / velocity (``()`` for one task).
    start, direction : ndarray, shape batch_shape + (d,)
        Reference point at ``x0``, m, and unit vector of the nominal motion.
    goal, target_velocity : ndarray, shape batch_shape + (d,), or None
    speed : float or ndarray of shape batch_shape
    """

    #: model registry names this controller serves
    models: ClassVar[tuple[str, ...]] = ()
    #: gain names and defaults (overridable by keyword): the one source of the gains
    defaults: ClassVar[dict[str, float]] = {}

    def __init__(
        self,
        model: Model,
        x0: Any,
        kind: str = "goal",
        goal: Any = None,
        velocity: Any = None,
        speed: float | None = None,
        **gains: Any,
    ) -> None:
        if not isinstance(model, Model):
            raise C3BFInputError(f"{type(self).__name__}: expected a c3bf Model, got {type(model).__name__}")
        self.model = model
        try:
            batched = np.ndim(x0) > 1
        except ValueError:  # ragged nesting: let check_state say what arrived
            batched = False
        self.x0 = model.check_states(x0, "initial state") if batched else model.check_state(x0, "initial state")
        d = model.dim
        unknown = sorted(set(gains) - set(self.defaults))
        if unknown:
            raise C3BFInputError(
                f"{type(self).__name__}: unknown gain(s) {unknown}; expected some of {sorted(self.defaults)}"
            )
        for name, default in self.defaults.items():
            setattr(self, name, _gain(gains.get(name, default), f"{type(self).__name__} gain {name}"))
        start = np.asarray(model.position(self.x0), dtype=float)
        heading = self._heading_direction()
        if kind == "goal":
            if goal is None or velocity is not None:
                raise C3BFInputError("reference kind 'goal': expected a goal and no velocity")
            goal_arr = _task_vector(goal, d, "reference goal")
            shape = _batch_shape("reference x0 and goal", start.shape[:-1], goal_arr.shape[:-1])
            self.goal: np.ndarray | None = np.broadcast_to(goal_arr, shape + (d,)).copy()
            vmax = getattr(model.params, "v_max", 1.0)
            self.speed = _gain(vmax if speed is None else speed, "reference speed")
            self.start = np.broadcast_to(start, shape + (d,)).copy()
            delta = self.goal - self.start
            self.direction = _unit_or(delta, norm_last(delta), 1e-9, heading)
            self.target_velocity: np.ndarray | None = None
        elif kind == "velocity":
            if velocity is None or goal is not None:
                raise C3BFInputError("reference kind 'velocity': expected a velocity and no goal")
            if speed is not None:
                raise C3BFInputError("reference kind 'velocity': the speed is |velocity|; do not give 'speed'")
            vel = _task_vector(velocity, d, "reference velocity")
            shape = _batch_shape("reference x0 and velocity", start.shape[:-1], vel.shape[:-1])
            self.goal = None
            self.target_velocity = np.broadcast_to(vel, shape + (d,)).copy()
            self.start = np.broadcast_to(start, shape + (d,)).copy()
            self.speed = norm_last(self.target_velocity)
            self.direction = _unit_or(self.target_velocity, self.speed, 1e-12, heading)
        else:
            raise C3BFInputError(f"reference kind: expected 'goal' or 'velocity', got {kind!r}")
        self.batch_shape: tuple[int, ...] = shape
        self.kind = kind

    def _heading_direction(self) -> np.ndarray:
        e = np.zeros(self.model.dim)
        e[0] = 1.0
        return e

    def _state(self, x: Any) -> tuple[np.ndarray, tuple[int, ...], list]:
        """``(array, output batch shape, columns)`` of the state(s) ``x`` (..., n)."""
        X, xshape, cols = unpack_state(x, self.model.n, f"{type(self).__name__} state x")
        if xshape == self.batch_shape:
            return X, xshape, cols
        return X, _batch_shape(f"{type(self).__name__}: state x and the controller's tasks", xshape,
                               self.batch_shape), cols

    def velocity_command(self, p: np.ndarray) -> np.ndarray:
        """``v_c = sat_V(k_p (p_g - p))`` for a goal, ``v_t`` otherwise (m/s); ``p`` (..., d)."""
        if self.goal is None:
            return self.target_velocity
        vc = getattr(self, "kp_pos", 1.0) * (self.goal - p)
        n = norm_last(vc)
        if np.ndim(n) == 0:
            return vc * (self.speed / n) if n > self.speed else vc
        big = n > self.speed
        return np.where(big[..., None], vc * (self.speed / np.where(big, n, 1.0))[..., None], vc)

    def __call__(self, t: float, x: np.ndarray) -> np.ndarray:
        """Reference input ``u_ref`` (..., m) at time ``t`` (s) and state(s) ``x`` (..., n)."""
        raise NotImplementedError

    def __repr__(self) -> str:
        g = ", ".join(f"{k}={getattr(self, k)}" for k in self.defaults)
        task = f"goal={self.goal.tolist()}" if self.goal is not None else f"velocity={self.target_velocity.tolist()}"
        speed = self.speed.tolist() if isinstance(self.speed, np.ndarray) else self.speed
        return f"{type(self).__name__}({task}, speed={speed}, {g})"


class UnicyclePD(ReferenceController):
    """PD on speed and heading for the acceleration unicycle (module docstring)."""

    models = ("unicycle",)
    defaults = {"k_v": 1.0, "k_theta": 4.0, "k_omega": 3.0, "k_goal": 0.25, "stop_radius": 0.05,
                "fold_radius": 0.3}

    def __call__(self, t: float, x: np.ndarray) -> np.ndarray:
        X, shape, c = self._state(x)
        th, v, w = c[2], c[3], c[4]
        if self.goal is None:
            d0, d1 = columns(self.direction)
            th_d = atan2(d1, d0)
            v_d = self.speed
        else:
            dx, dy = columns(self.goal - self.model.position(X))
            dist = np.hypot(dx, dy)
            # inside stop_radius: no heading control (atan2 of a tiny vector would spin the robot)
            th_d = select(dist > self.stop_radius, atan2(dy, dx), th)
            c_err = cos(th_d - th)
            # goal just behind (overshoot): back up to it instead of turning around
            fold = (dist < self.fold_radius) & (c_err < 0.0)
            v_goal = minimum(self.speed, self.k_goal * dist)
            v_d = select(fold, v_goal * c_err, v_goal * maximum(c_err, 0.0))
            th_d = select(fold, th_d + math.pi, th_d)
        u = stack_vector([self.k_v * (v_d - v), self.k_theta * wrap_angle(th_d - th) - self.k_omega * w], shape)
        return np.clip(u, self.model.u_min, self.model.u_max)


class BicycleStanley(ReferenceController):
    """PD on speed plus Stanley steering, output ``[a, beta]`` (module docstring)."""

    models = ("bicycle", "bicycle-exact")
    defaults = {"k_v": 1.5, "k_stanley": 0.2, "softening": 0.5, "delta_max": 0.4, "k_goal": 0.35}

    def steering_reference(self, c: list) -> float | np.ndarray:
        """Stanley steering angle ``delta_ref`` (rad) from the state columns ``c`` (float or (...,))."""
        th, v = c[2], c[3]
        l_f = self.model.params.l_f
        d0, d1 = columns(self.direction)
        s0, s1 = columns(self.start)
        th_d = atan2(d1, d0)
        # front axle relative to the start, and its cross-track error (> 0 when right of the line)
        r0, r1 = (c[0] + l_f * cos(th)) - s0, (c[1] + l_f * sin(th)) - s1
        e = d1 * r0 - d0 * r1
        delta = wrap_angle(th_d - th) + atan2(self.k_stanley * e, self.softening + abs(v))
        return minimum(maximum(delta, -self.delta_max), self.delta_max)

    def speed_reference(self, X: np.ndarray) -> float | np.ndarray:
        """Desired speed ``v_d`` (m/s): the cruise speed, slowing to the goal along the task line."""
        if self.goal is None:
            return self.speed
        along = dot_last(self.goal - X[..., :2], self.direction)
        return minimum(self.speed, self.k_goal * maximum(along, 0.0))

    def __call__(self, t: float, x: np.ndarray) -> np.ndarray:
        X, shape, c = self._state(x)
        beta = self.model.steering_to_slip(self.steering_reference(c))
        u = stack_vector([self.k_v * (self.speed_reference(X) - c[3]), beta], shape)
        return np.clip(u, self.model.u_min, self.model.u_max)


class QuadrotorPD(ReferenceController):
    """Cascaded position/attitude PD with mixer inversion (module docstring).

    Gains are Crazyflie-like: attitude natural frequency ``sqrt(k_att)`` ~ 14 rad/s,
    damping ~ 0.85; horizontal acceleration limited to ``a_max`` (tilt ~ 17 deg).
    """

    models = ("quadrotor",)
    defaults = {
        "kp_pos": 0.6,
        "k_vel": 2.5,
        "a_max": 3.0,
        "k_att": 200.0,
        "k_rate": 24.0,
        "k_yaw": 40.0,
        "k_yaw_rate": 12.0,
    }

    def __init__(self, model: Model, x0: Any, **kw: Any) -> None:
        super().__init__(model, x0, **kw)
        mix = np.asarray(model.mixer, dtype=float)
        self._alloc_inv = np.linalg.inv(np.vstack([np.ones(4), mix]))
        self._I = np.asarray(model.params.inertia, dtype=float)
        self._fmin, self._fmax = model.u_min, model.u_max

    # The cascade in three stages, so that a deployment (c3bf.deploy.crazyflie) can filter the acceleration
    # between the first and the second and let the robot's own attitude loop play the third.
    def acceleration_command(self, x: Any) -> np.ndarray:
        """Outer loop: ``a_d = k_v (v_c - v)`` with its horizontal part saturated at ``a_max``, m/s^2.

        ``v_c = sat_V(k_p (p_g - p_v))`` (or ``v_t``) from the reference point ``p_v``;
        shape (..., 3) for states ``x`` (..., 12).
        """
        X, shape, c = self._state(x)
        vc = self.velocity_command(self.model.position(X))  # the goal refers to the reference point
        a_d = self.k_vel * (vc - X[..., 3:6])
        ah = np.hypot(a_d[..., 0], a_d[..., 1])
        big = ah > self.a_max
        a_d[..., 0:2] *= np.asarray(select(big, self.a_max / select(big, ah, 1.0), 1.0))[..., None]
        return a_d

    def attitude_command(self, a: np.ndarray, psi: Any) -> tuple[np.ndarray, Any, Any]:
        """Desired force and attitude for an acceleration ``a`` (..., 3) at yaw ``psi`` (rad).

        ``F = m (a + g e_3)`` (N), ``phi_d = asin((F_x sin psi - F_y cos psi)/|F|)``,
        ``theta_d = atan2(F_x cos psi + F_y sin psi, F_z)`` (rad; level for ``F = 0``).
        Returns ``(F, phi_d, theta_d)``.
        """
        prm = self.model.params
        F = prm.mass * (a + np.array([0.0, 0.0, prm.g]))
        Fn = norm_last(F)
        F0, F1, F2 = columns(F)
        sp, cp = sin(psi), cos(psi)
        # F = 0 (free fall commanded): no direction to align with, ask for level attitude
        ratio = (F0 * sp - F1 * cp) / select(Fn > 0.0, Fn, 1.0)
        phi_d = asin(maximum(-1.0, minimum(1.0, ratio)))
        th_d = atan2(F0 * cp + F1 * sp, F2)
        return F, phi_d, th_d

    def attitude_thrusts(self, x: Any, T: Any, phi_d: Any, theta_d: Any, yaw_accel: Any) -> np.ndarray:
        """Inner loop: rotor thrusts (..., 4), N, for collective thrust ``T`` and attitude set points.

        ``tau = I (k_a (eta_d - eta) - k_r omega) + omega x I omega`` on roll and pitch, with
        the yaw row's angular acceleration ``yaw_accel`` (rad/s^2) given; then the inverse of
        ``[T; tau] = [1^T; M] f``, clipped to the rotor bounds.
        """
        X, shape, c = self._state(x)
        w = X[..., 9:12]
        acc = stack_vector(
            [
                self.k_att * (phi_d - c[6]) - self.k_rate * c[9],
                self.k_att * (theta_d - c[7]) - self.k_rate * c[10],
                yaw_accel,
            ],
            shape,
        )
        tau = self._I * acc + cross(w, self._I * w)
        wrench = np.empty(shape + (4,))
        wrench[..., 0] = T
        wrench[..., 1:] = tau
        return np.clip(matvec(self._alloc_inv, wrench), self._fmin, self._fmax)

    def __call__(self, t: float, x: np.ndarray) -> np.ndarray:
        X, shape, c = self._state(x)
        psi = c[8]
        F, phi_d, th_d = self.attitude_command(self.acceleration_command(X), psi)
        R = self.model.rotation(X)
        T = maximum(dot_last(F, R[..., :, 2]), 0.0)
        yaw_accel = self.k_yaw * wrap_angle(0.0 - psi) - self.k_yaw_rate * c[11]
        return self.attitude_thrusts(X, T, phi_d, th_d, yaw_accel)


class PointMassPD(ReferenceController):
    """PD (position -> saturated velocity command -> acceleration) for the point masses."""

    models = ("point2d", "point3d")
    defaults = {"kp_pos": 0.5, "k_vel": 2.0}

    def __call__(self, t: float, x: np.ndarray) -> np.ndarray:
        d = self.model.dim
        X, _, _ = self._state(x)
        vc = self.velocity_command(X[..., :d])
        return np.clip(self.k_vel * (vc - X[..., d:]), self.model.u_min, self.model.u_max)


_REGISTRY: dict[str, type[ReferenceController]] = {}


def register_reference(cls: type[ReferenceController]) -> type[ReferenceController]:
    """Register a controller class for the model names in ``cls.models``."""
    for name in cls.models:
        _REGISTRY[name] = cls
    return cls


for _cls in (UnicyclePD, BicycleStanley, QuadrotorPD, PointMassPD):
    register_reference(_cls)


def make_reference(model: Model, x0: Any, spec: Mapping[str, Any]) -> ReferenceController:
    """Build the reference controller of ``model`` from a ``[reference]`` table.

    Parameters
    ----------
    model : Model
    x0 : array_like, shape (n,) or (..., n)
        Initial state(s).
    spec : mapping
        ``type`` (``"goal"`` or ``"velocity"``), ``goal`` / ``velocity``
        (shape (d,) or (..., d): one task per row of a batch), optional
        ``speed`` and ``gains`` (a mapping of gain names).
    """
    try:
        cls = _REGISTRY[model.name]
    except KeyError:
        raise C3BFInputError(
            f"no reference controller for model {model.name!r}; expected one of {sorted(_REGISTRY)}"
        ) from None
    spec = dict(spec)
    gains = dict(spec.pop("gains", {}) or {})
    kind = spec.pop("type", "goal")
    allowed = {"goal", "velocity", "speed"}
    extra = sorted(set(spec) - allowed)
    if extra:
        raise C3BFInputError(f"reference: unknown key(s) {extra}; expected some of {sorted(allowed)}")
    return cls(model, x0, kind=kind, **spec, **gains)



class BicycleSteerStanley(BicycleStanley):
    """Stanley steering and speed PD of :class:`BicycleStanley` for the ``bicycle-steer`` model.

    The model's input is the steering *rate*, so the Stanley angle becomes the
    set point of a first-order steering loop:

    .. math::

        \\delta_{ref} = \\operatorname{clip}\\big(\\operatorname{wrap}(\\theta_d - \\theta)
            + \\operatorname{atan}(k e / (k_s + |v|)),\\ \\pm\\delta_{max}\\big), \\qquad
        u = \\operatorname{clip}\\big([k_v (v_d - v),\\ k_\\delta (\\delta_{ref} - \\delta)],\\ u_{min}, u_{max}\\big),

    with ``theta_d``, ``e`` (front-axle cross-track error) and ``v_d`` exactly as
    in :class:`BicycleStanley` and the same gains; ``k_delta`` (1/s) is the
    project's choice: a 0.1 s steering time constant, so that a full
    0.4 rad step saturates the model's 3.2 rad/s rate bound.
    """

    models = ("bicycle-steer",)
    defaults = {**BicycleStanley.defaults, "k_delta": 10.0}

    def __call__(self, t: float, x: np.ndarray) -> np.ndarray:
        X, shape, c = self._state(x)
        delta_ref = self.steering_reference(c)
        u = stack_vector([self.k_v * (self.speed_reference(X) - c[3]), self.k_delta * (delta_ref - c[4])], shape)
        return np.clip(u, self.model.u_min, self.model.u_max)


register_reference(BicycleSteerStanley)
__all__ += ["BicycleSteerStanley"]
