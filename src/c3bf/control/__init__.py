"""Reference (nominal) controllers: the ``u_ref`` a safety filter modifies.

Every controller is a small class with ``__call__(t, x) -> u_ref`` and
validated parameters; :func:`make_reference` builds the right one for a model
from a scenario's ``[reference]`` table.  None of them knows about obstacles:
left alone they drive straight into whatever is in the way, which is what
makes a scenario test the filter.

Two kinds of task (``kind``):

* ``"goal"``: go to a goal point ``p_g`` at cruise speed ``V`` and stop there;
* ``"velocity"``: hold a target velocity ``v_t`` (speed and heading).

Each controller exposes ``direction`` (unit vector of the nominal motion, used
by the behaviour metrics), ``goal`` (or ``None``) and ``speed``.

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
  ``F = m (a_d + g e_3)``, collective thrust ``T = F . R e_3``, desired attitude
  (yaw ``psi_d = 0``, ZYX): ``phi_d = asin((F_x sin psi - F_y cos psi)/|F|)``,
  ``theta_d = atan2(F_x cos psi + F_y sin psi, F_z)``; attitude PD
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

from c3bf.errors import C3BFInputError
from c3bf.models.base import Model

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


def wrap_angle(a: float) -> float:
    """Angle wrapped to ``(-pi, pi]``, rad."""
    return math.atan2(math.sin(a), math.cos(a))


def _gain(value: Any, what: str, allow_zero: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise C3BFInputError(f"{what}: expected a number, got {value!r}") from None
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise C3BFInputError(f"{what}: expected a finite number {'>=' if allow_zero else '>'} 0, got {value!r}")
    return v


def _vec(value: Any, size: int, what: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise C3BFInputError(f"{what}: expected {size} numbers, got {value!r}") from None
    if arr.size != size or not np.all(np.isfinite(arr)):
        raise C3BFInputError(f"{what}: expected {size} finite numbers, got {value!r}")
    return arr


class ReferenceController:
    """Base class: task bookkeeping shared by all reference controllers.

    Parameters
    ----------
    model : Model
    x0 : array_like
        Initial state (sets the start point and, without a goal, the line to follow).
    kind : {"goal", "velocity"}
    goal : array_like, shape (d,), optional
        Goal position of the reference point (``kind="goal"``), m.
    velocity : array_like, shape (d,), optional
        Target velocity (``kind="velocity"``), m/s.
    speed : float, optional
        Cruise speed towards a goal, m/s (default: the model's ``v_max``).
    """

    #: model registry names this controller serves
    models: ClassVar[tuple[str, ...]] = ()
    #: gain names and defaults (overridable by keyword)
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
        self.x0 = model.check_state(x0, "initial state")
        d = model.dim
        self.start = np.asarray(model.position(self.x0), dtype=float)
        unknown = sorted(set(gains) - set(self.defaults))
        if unknown:
            raise C3BFInputError(
                f"{type(self).__name__}: unknown gain(s) {unknown}; expected some of {sorted(self.defaults)}"
            )
        for name, default in self.defaults.items():
            setattr(self, name, _gain(gains.get(name, default), f"{type(self).__name__} gain {name}"))
        if kind == "goal":
            if goal is None or velocity is not None:
                raise C3BFInputError("reference kind 'goal': expected a goal and no velocity")
            self.goal: np.ndarray | None = _vec(goal, d, "reference goal")
            vmax = getattr(model.params, "v_max", 1.0)
            self.speed = _gain(vmax if speed is None else speed, "reference speed")
            delta = self.goal - self.start
            dist = float(np.linalg.norm(delta))
            self.direction = delta / dist if dist > 1e-9 else self._heading_direction()
            self.target_velocity: np.ndarray | None = None
        elif kind == "velocity":
            if velocity is None or goal is not None:
                raise C3BFInputError("reference kind 'velocity': expected a velocity and no goal")
            if speed is not None:
                raise C3BFInputError("reference kind 'velocity': the speed is |velocity|; do not give 'speed'")
            self.goal = None
            self.target_velocity = _vec(velocity, d, "reference velocity")
            self.speed = float(np.linalg.norm(self.target_velocity))
            self.direction = (
                self.target_velocity / self.speed if self.speed > 1e-12 else self._heading_direction()
            )
        else:
            raise C3BFInputError(f"reference kind: expected 'goal' or 'velocity', got {kind!r}")
        self.kind = kind

    def _heading_direction(self) -> np.ndarray:
        e = np.zeros(self.model.dim)
        e[0] = 1.0
        return e

    def velocity_command(self, p: np.ndarray) -> np.ndarray:
        """``v_c = sat_V(k_p (p_g - p))`` for a goal, ``v_t`` otherwise (m/s)."""
        if self.goal is None:
            return self.target_velocity
        vc = getattr(self, "kp_pos", 1.0) * (self.goal - p)
        n = float(np.linalg.norm(vc))
        return vc * (self.speed / n) if n > self.speed else vc

    def __call__(self, t: float, x: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def __repr__(self) -> str:
        g = ", ".join(f"{k}={getattr(self, k)}" for k in self.defaults)
        task = f"goal={self.goal.tolist()}" if self.goal is not None else f"velocity={self.target_velocity.tolist()}"
        return f"{type(self).__name__}({task}, speed={self.speed}, {g})"


class UnicyclePD(ReferenceController):
    """PD on speed and heading for the acceleration unicycle (module docstring)."""

    models = ("unicycle",)
    defaults = {"k_v": 1.0, "k_theta": 4.0, "k_omega": 3.0, "k_goal": 0.25, "stop_radius": 0.05,
                "fold_radius": 0.3}

    def __call__(self, t: float, x: np.ndarray) -> np.ndarray:
        th, v, w = float(x[2]), float(x[3]), float(x[4])
        if self.goal is None:
            th_d = math.atan2(self.direction[1], self.direction[0])
            v_d = self.speed
        else:
            dp = self.goal - self.model.position(x)
            dist = float(np.hypot(dp[0], dp[1]))
            # inside stop_radius: no heading control (atan2 of a tiny vector would spin the robot)
            th_d = math.atan2(dp[1], dp[0]) if dist > self.stop_radius else th
            c = math.cos(th_d - th)
            if dist < self.fold_radius and c < 0.0:
                # goal just behind (overshoot): back up to it instead of turning around
                th_d += math.pi
                v_d = min(self.speed, self.k_goal * dist) * c
            else:
                v_d = min(self.speed, self.k_goal * dist) * max(c, 0.0)
        u = np.array([self.k_v * (v_d - v), self.k_theta * wrap_angle(th_d - th) - self.k_omega * w])
        return np.clip(u, self.model.u_min, self.model.u_max)


class BicycleStanley(ReferenceController):
    """PD on speed plus Stanley steering, output ``[a, beta]`` (module docstring)."""

    models = ("bicycle", "bicycle-exact")
    defaults = {"k_v": 1.5, "k_stanley": 0.2, "softening": 0.5, "delta_max": 0.4, "k_goal": 0.35}

    def __call__(self, t: float, x: np.ndarray) -> np.ndarray:
        th, v = float(x[2]), float(x[3])
        prm = self.model.params
        d = self.direction
        th_d = math.atan2(d[1], d[0])
        front = np.array([x[0] + prm.l_f * math.cos(th), x[1] + prm.l_f * math.sin(th)])
        rel = front - self.start
        e = float(d[1] * rel[0] - d[0] * rel[1])  # > 0 when right of the line
        delta = wrap_angle(th_d - th) + math.atan2(self.k_stanley * e, self.softening + abs(v))
        delta = min(max(delta, -self.delta_max), self.delta_max)
        if self.goal is None:
            v_d = self.speed
        else:
            along = float((self.goal - np.asarray(x[:2])) @ d)
            v_d = min(self.speed, self.k_goal * max(along, 0.0))
        beta = float(self.model.steering_to_slip(delta))
        u = np.array([self.k_v * (v_d - v), beta])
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

    def __call__(self, t: float, x: np.ndarray) -> np.ndarray:
        prm = self.model.params
        p, v = self.model.position(x), np.asarray(x[3:6])  # goal refers to the reference point
        phi, th, psi = float(x[6]), float(x[7]), float(x[8])
        w = np.asarray(x[9:12])
        vc = self.velocity_command(p)
        a_d = self.k_vel * (vc - v)
        ah = float(np.hypot(a_d[0], a_d[1]))
        if ah > self.a_max:
            a_d[0:2] *= self.a_max / ah
        F = prm.mass * (a_d + np.array([0.0, 0.0, prm.g]))
        Fn = float(np.linalg.norm(F))
        sp, cp = math.sin(psi), math.cos(psi)
        phi_d = math.asin(max(-1.0, min(1.0, (F[0] * sp - F[1] * cp) / Fn)))
        th_d = math.atan2(F[0] * cp + F[1] * sp, F[2])
        R = self.model.rotation(x)
        T = max(float(F @ R[:, 2]), 0.0)
        eta_err = np.array([phi_d - phi, th_d - th, wrap_angle(0.0 - psi)])
        acc = np.array(
            [
                self.k_att * eta_err[0] - self.k_rate * w[0],
                self.k_att * eta_err[1] - self.k_rate * w[1],
                self.k_yaw * eta_err[2] - self.k_yaw_rate * w[2],
            ]
        )
        tau = self._I * acc + np.cross(w, self._I * w)
        f = self._alloc_inv @ np.concatenate(([T], tau))
        return np.clip(f, self._fmin, self._fmax)


class PointMassPD(ReferenceController):
    """PD (position -> saturated velocity command -> acceleration) for the point masses."""

    models = ("point2d", "point3d")
    defaults = {"kp_pos": 0.5, "k_vel": 2.0}

    def __call__(self, t: float, x: np.ndarray) -> np.ndarray:
        d = self.model.dim
        vc = self.velocity_command(np.asarray(x[:d]))
        return np.clip(self.k_vel * (vc - np.asarray(x[d:])), self.model.u_min, self.model.u_max)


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
    x0 : array_like
        Initial state.
    spec : mapping
        ``type`` (``"goal"`` or ``"velocity"``), ``goal`` / ``velocity``,
        optional ``speed`` and ``gains`` (a mapping of gain names).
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

