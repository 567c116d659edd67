"""MuJoCo plants: the filter's commands on a simulated TurtleBot3 Burger, 1/10 car, Crazyflie 2.x and point mass.

Needs the optional extra ``physics`` (``pip install c3bf[physics]``, the
``mujoco`` wheel).  The scenes are MJCF written by the project
(:mod:`c3bf.sim.plants.scenes`); the scripted obstacles are mocap bodies moved
along ``c(t) = c_0 + c_dot t`` before every physics step.

Command mapping
---------------
* **unicycle** (TurtleBot3 Burger): the filter's input ``u = (a, alpha)``
  becomes a ``cmd_vel`` the way a TurtleBot receives one: at each control
  instant ``t_j`` the commanded speeds are integrated over the period and
  clipped to the firmware limits,

  .. math:: v_c \\leftarrow \\mathrm{clip}(v_c + a T_c, \\pm v_{max}), \\quad
            \\omega_c \\leftarrow \\mathrm{clip}(\\omega_c + \\alpha T_c, \\pm\\omega_{max}),

  and held as the wheel-speed commands
  ``w_{L,R} = (v_c \\mp \\omega_c b / 2) / r_w`` (track ``b``, wheel radius ``r_w``)
  of the two velocity-controlled, torque-limited wheels.  ``reset`` sets
  ``(v_c, omega_c)`` to the initial state's ``(v, omega)``.
* **bicycle** (1/10 car): ``beta`` becomes the front steering angle
  ``delta = atan((l_f + l_r) tan(beta) / l_r)``, followed by a rate-limited
  servo and split into Ackermann angles; ``a`` is integrated into a speed
  command tracked by the rear wheels (see :class:`~c3bf.sim.plants.scenes.Car1_10`).
  **bicycle-steer**: the servo set-point moves at the commanded steering rate.
* **quadrotor** (Crazyflie 2.x): the four thrusts are the motor commands
  (first-order motor lag, clipped to ``[0, f_max]``).  ``reset`` starts the
  motors at hover thrust.
* **point2d** / **point3d** (:class:`~c3bf.sim.plants.scenes.PointMassPuck`):
  a 1 kg puck or ball on one slide joint per axis, pushed by ``mass * u_i``.

Measured state (MuJoCo's ``qpos``/``qvel`` in the model's layout)
------------------------------------------------------------------
* unicycle ``[x, y, theta, v, omega]``: the chassis frame (axle midpoint) position,
  its yaw (unwrapped, continuous with the previous measurement), the forward
  speed ``<v_frame, (cos th, sin th)>`` and the world yaw rate;
* bicycle ``[x, y, theta, v]``: CoM position, yaw (unwrapped), signed CoM speed;
  bicycle-steer adds ``delta`` from the front wheels' steering angles;
* quadrotor ``[p, p_dot, phi, theta, psi, omega]``: centre of mass, its world
  velocity, the ZYX Euler angles of ``R = Rz(psi) Ry(theta) Rx(phi)`` (yaw
  unwrapped) and the body rates (MuJoCo's free-joint angular velocity is in the
  body frame already);
* point masses ``[p, v]``: the slide joints' positions and velocities.

The state is measured once at the end of each period (and at ``reset``).
Contacts: one MuJoCo contact sensor per obstacle (shell vs obstacle, ``found``
and the least ``dist``), read after every physics step of a period that can
have one (:meth:`MujocoPlant._near_obstacles`).

Other robots of a multi-agent scenario are not in a robot's scene (each robot
has its own plant); their discs are still obstacles for its filter.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

try:
    import mujoco
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError("the MuJoCo plant needs the optional extra 'physics': pip install 'c3bf[physics]'") from exc

from c3bf._checks import positive
from c3bf._math import wrap_angle
from c3bf.errors import C3BFInputError
from c3bf.geometry import Obstacle
from c3bf.models.base import Model
from c3bf.models.quadrotor import rotation_zyx
from c3bf.sim.plants.base import Contact, Plant, may_touch, register_plant
from c3bf.sim.plants.scenes import (
    DEFAULT_TIMESTEP,
    ROBOT_BODY,
    Car1_10,
    Crazyflie2,
    PointMassPuck,
    TurtleBot3Burger,
)

__all__ = ["MujocoPlant", "SUPPORTED_MODELS", "physics_steps_per_second", "STEP_HOOKS"]

#: callables ``hook(plant)`` run after every reset and every step of every MuJoCo plant
#: (the render hook: :mod:`c3bf.viz.physics_video` appends a frame recorder for one run)
STEP_HOOKS: list = []

#: models with a MuJoCo scene, and the default physics step of each, s (shared with the PyBullet plants)
SUPPORTED_MODELS = DEFAULT_TIMESTEP
#: MuJoCo's warnings of a diverged simulation (it then resets the state to the model's initial pose)
_DIVERGED = ("mjWARN_BADQPOS", "mjWARN_BADQVEL", "mjWARN_BADQACC")
_DIVERGED_IDS = tuple(int(getattr(mujoco.mjtWarning, w)) for w in _DIVERGED)


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion ``(w, x, y, z)`` (body to world)."""
    w, x, y, z = (float(a) for a in q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def _matrix_to_quat(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=float).reshape(9))
    return q


class _Robot:
    """Robot-specific part of a MuJoCo plant: scene, state in/out, command mapping."""

    #: whether :meth:`before_substep` does anything (else a period far from obstacles is one mj_step call)
    per_substep = False

    def __init__(self, model: Model, options: dict) -> None:
        self.model = model

    def mjcf(self, obstacles: list[Obstacle], timestep: float) -> str:
        raise NotImplementedError

    def bind(self, m: Any) -> None:
        """Look up ids once the MJCF is compiled."""

    def set_state(self, m: Any, d: Any, x: np.ndarray, u0: np.ndarray | None) -> None:
        raise NotImplementedError

    def command(self, d: Any, u: np.ndarray, period: float, n: int) -> list[tuple[int, Any]]:
        """Set the actuators for a period of ``n`` physics steps.

        Returns the period's segments ``[(steps, apply), ...]`` (steps summing
        to ``n``): ``apply(d)``, when not ``None``, changes the controls before
        its segment's steps.
        """
        raise NotImplementedError

    def before_substep(self, m: Any, d: Any) -> None:
        """Forces that depend on the state (drag), applied before each physics step."""

    def measure(self, m: Any, d: Any) -> np.ndarray:
        raise NotImplementedError


class _TurtleBot(_Robot):
    def __init__(self, model: Model, options: dict) -> None:
        super().__init__(model, options)
        self.hw = TurtleBot3Burger(**options)
        p = model.params
        self.l, self.radius = float(p.l), float(model.default_radius)
        self.v_max, self.omega_max = float(p.v_max), float(p.omega_max)
        self.v_cmd = self.w_cmd = 0.0
        self._yaw = 0.0

    def mjcf(self, obstacles, timestep):
        return self.hw.mjcf(self.l, self.radius, obstacles, timestep)

    def bind(self, m):
        self.qadr_left = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "wheel_left")]
        self.qadr_right = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "wheel_right")]
        self.vadr_left = m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "wheel_left")]
        self.vadr_right = m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "wheel_right")]

    def _wheels(self, v: float, w: float) -> tuple[float, float]:
        return self.hw.wheel_speeds(v, w)

    def set_state(self, m, d, x, u0):
        x0, y0, th, v, w = (float(a) for a in x)
        d.qpos[0:3] = (x0, y0, self.hw.wheel_radius)
        d.qpos[3:7] = (math.cos(0.5 * th), 0.0, 0.0, math.sin(0.5 * th))
        d.qvel[0:6] = (v * math.cos(th), v * math.sin(th), 0.0, 0.0, 0.0, w)
        wl, wr = self._wheels(v, w)
        d.qvel[self.vadr_left], d.qvel[self.vadr_right] = wl, wr
        d.ctrl[0:2] = (wl, wr)
        self.v_cmd, self.w_cmd = v, w
        self._yaw = th

    def command(self, d, u, period, n):
        a, alpha = float(u[0]), float(u[1])
        self.v_cmd = min(max(self.v_cmd + a * period, -self.v_max), self.v_max)
        self.w_cmd = min(max(self.w_cmd + alpha * period, -self.omega_max), self.omega_max)
        d.ctrl[0:2] = self._wheels(self.v_cmd, self.w_cmd)
        return [(n, None)]

    def measure(self, m, d):
        R = _quat_to_matrix(d.qpos[3:7])
        yaw = math.atan2(R[1, 0], R[0, 0])
        self._yaw = self._yaw + float(wrap_angle(yaw - self._yaw))
        c, s = math.cos(self._yaw), math.sin(self._yaw)
        v = float(d.qvel[0]) * c + float(d.qvel[1]) * s
        w = float(R[2] @ d.qvel[3:6])
        return np.array([float(d.qpos[0]), float(d.qpos[1]), self._yaw, v, w])


class _Crazyflie(_Robot):
    per_substep = True
    def __init__(self, model: Model, options: dict) -> None:
        super().__init__(model, options)
        self.hw = Crazyflie2(**options)
        self.fmax = float(model.u_max[0])
        self.hover = float(model.hover_thrust)
        self._yaw = 0.0

    def mjcf(self, obstacles, timestep):
        p = self.model.params
        return self.hw.mjcf(p.mass, p.inertia, self.model.mixer, self.fmax, p.g, p.l,
                            self.model.default_radius, obstacles, timestep)

    def bind(self, m):
        self.body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, ROBOT_BODY)

    def set_state(self, m, d, x, u0):
        d.qpos[0:3] = x[0:3]
        d.qpos[3:7] = _matrix_to_quat(rotation_zyx(float(x[6]), float(x[7]), float(x[8])))
        d.qvel[0:3] = x[3:6]
        d.qvel[3:6] = x[9:12]
        f0 = np.full(4, self.hover) if u0 is None else np.clip(u0, 0.0, self.fmax)
        d.act[0:4] = f0
        d.ctrl[0:4] = f0
        self._yaw = float(x[8])

    def command(self, d, u, period, n):
        d.ctrl[0:4] = np.clip(u, 0.0, self.fmax)
        return [(n, None)]

    def before_substep(self, m, d):
        R = _quat_to_matrix(d.qpos[3:7])
        v_body = R.T @ d.qvel[0:3]
        f = np.maximum(np.asarray(d.act[0:4]), 0.0)
        omega_sum = (2.0 * math.pi / 60.0) * float(np.sqrt(f / self.hw.kf).sum())
        k = np.array([self.hw.drag_xy, self.hw.drag_xy, self.hw.drag_z])
        d.xfrc_applied[self.body, 0:3] = R @ (-k * omega_sum * v_body)

    def measure(self, m, d):
        R = _quat_to_matrix(d.qpos[3:7])
        phi = math.atan2(R[2, 1], R[2, 2])
        theta = math.asin(min(1.0, max(-1.0, -R[2, 0])))
        psi = math.atan2(R[1, 0], R[0, 0])
        self._yaw = self._yaw + float(wrap_angle(psi - self._yaw))
        x = np.empty(12)
        x[0:3] = d.qpos[0:3]
        x[3:6] = d.qvel[0:3]
        x[6:9] = (phi, theta, self._yaw)
        x[9:12] = d.qvel[3:6]
        return x


class _Car(_Robot):
    """The 1/10 car: the servo set-points are actuator activations, the drive a tendon velocity actuator.

    Over a period of ``n`` steps of ``h`` the steering angle ``delta`` moves
    from its value to the period's end value ``delta_1`` at most
    ``steer_rate`` (the servo), which takes ``k = ceil(|delta_1 - delta| /
    (steer_rate h))`` steps; each wheel's set-point (the Ackermann split) then
    moves at the constant rate that reaches its end value in ``k`` steps
    (integrator dynamics, ``ctrl`` = rate) and holds for the remaining
    ``n - k``.  The drive's ``ctrl`` is ``v_c / r_w``.  So a period far from
    obstacles is at most two ``mj_step(nstep=...)`` calls.
    """

    def __init__(self, model: Model, options: dict) -> None:
        super().__init__(model, options)
        self.hw = Car1_10(**options)
        p = model.params
        self.l_f, self.l_r, self.delta_max = float(p.l_f), float(p.l_r), float(p.delta_max)
        self.v_cmd = 0.0
        self.delta = self.delta_target = 0.0
        self._yaw = 0.0

    def mjcf(self, obstacles, timestep):
        return self.hw.mjcf(self.l_f, self.l_r, self.delta_max, self.model.default_radius, obstacles, timestep)

    def bind(self, m):
        jid = lambda name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)  # noqa: E731
        self.dof = {n: int(m.jnt_dofadr[jid(n)]) for n in
                    ("rear_left", "rear_right", "front_left", "front_right", "steer_left", "steer_right")}
        self.qadr = {n: int(m.jnt_qposadr[jid(n)]) for n in ("steer_left", "steer_right")}
        aid = lambda name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, name)  # noqa: E731
        self.act = {n: aid(n) for n in ("steer_left", "steer_right", "drive")}
        self.steer_ctrl = [self.act["steer_left"], self.act["steer_right"]]
        self.steer_act = [int(m.actuator_actadr[self.act["steer_left"]]), int(m.actuator_actadr[self.act["steer_right"]])]

    def _ackermann(self, delta: float) -> tuple[float, float]:
        return self.hw.ackermann(delta, self.l_f + self.l_r)

    def set_state(self, m, d, x, u0):
        x0, y0, th, v = (float(a) for a in x)
        r = self.hw.wheel_radius
        d.qpos[0:3] = (x0, y0, r)
        d.qpos[3:7] = (math.cos(0.5 * th), 0.0, 0.0, math.sin(0.5 * th))
        d.qvel[0:6] = (v * math.cos(th), v * math.sin(th), 0.0, 0.0, 0.0, 0.0)
        for n in ("rear_left", "rear_right", "front_left", "front_right"):
            d.qvel[self.dof[n]] = v / r
        self.v_cmd, self.delta, self.delta_target = v, 0.0, 0.0
        self._yaw = th
        d.act[self.steer_act] = 0.0
        d.ctrl[self.steer_ctrl] = 0.0
        d.ctrl[self.act["drive"]] = v / r

    def _end_of_period(self, period: float, n: int) -> tuple[float, int]:
        """The steering angle at the end of the period and the number of steps it takes to get there."""
        h = period / n
        step = self.hw.steer_rate * h
        change = self.delta_target - self.delta
        if step <= 0.0 or change == 0.0:  # a servo that cannot move, or nothing to do
            return self.delta, 0
        if abs(change) <= n * step:  # reached within the period, after k steps
            return self.delta_target, max(1, int(math.ceil(abs(change) / step - 1e-9)))
        return self.delta + math.copysign(n * step, change), n

    def _segments(self, d, period: float, n: int, delta_end: float, k: int) -> list[tuple[int, Any]]:
        d.ctrl[self.act["drive"]] = self.v_cmd / self.hw.wheel_radius
        if k <= 0:
            d.ctrl[self.steer_ctrl] = 0.0
            self.delta = delta_end
            return [(n, None)]
        h = period / n
        end = np.array(self._ackermann(delta_end))
        d.ctrl[self.steer_ctrl] = (end - d.act[self.steer_act]) / (k * h)
        self.delta = delta_end
        if k == n:
            return [(n, None)]

        def hold(d):
            d.ctrl[self.steer_ctrl] = 0.0
            d.act[self.steer_act] = end  # exactly the end set-point (the integration's last bit of rounding)

        return [(k, None), (n - k, hold)]

    def command(self, d, u, period, n):
        a, beta = float(u[0]), float(u[1])
        lim = self.hw.v_limit
        self.v_cmd = min(max(self.v_cmd + a * period, -lim), lim)
        delta = float(self.model.slip_to_steering(beta))
        self.delta_target = min(max(delta, -self.delta_max), self.delta_max)
        delta_end, k = self._end_of_period(period, n)
        return self._segments(d, period, n, delta_end, k)

    def measure(self, m, d):
        R = _quat_to_matrix(d.qpos[3:7])
        yaw = math.atan2(R[1, 0], R[0, 0])
        self._yaw = self._yaw + float(wrap_angle(yaw - self._yaw))
        vx, vy = float(d.qvel[0]), float(d.qvel[1])
        speed = math.hypot(vx, vy)
        forward = vx * math.cos(self._yaw) + vy * math.sin(self._yaw)
        return np.array([float(d.qpos[0]), float(d.qpos[1]), self._yaw, speed if forward >= 0 else -speed])


class _CarSteer(_Car):
    """The same car for the ``bicycle-steer`` model: the steering angle is a state, its rate the input.

    The servo set-point moves at the commanded rate ``omega_delta`` (clipped to
    the servo's ``steer_rate``) and stays within ``+-delta_max``; the measured
    ``delta`` is the bicycle angle of the two front wheels' actual steering
    angles (the inverse of the Ackermann split, averaged).
    """

    def __init__(self, model: Model, options: dict) -> None:
        super().__init__(model, options)
        self.rate = 0.0

    def _joint_angles(self, delta: float, m, d) -> None:
        dl, dr = self._ackermann(delta)
        d.qpos[self.qadr["steer_left"]], d.qpos[self.qadr["steer_right"]] = dl, dr
        d.act[self.steer_act] = (dl, dr)

    def set_state(self, m, d, x, u0):
        super().set_state(m, d, x[:4], u0)
        self.delta = self.delta_target = float(x[4])
        self.rate = 0.0
        self._joint_angles(self.delta, m, d)
        # the CoM moves along psi = theta + beta(delta) and the car yaws at v sin(beta) / l_r (the model's f)
        th, v = float(x[2]), float(x[3])
        beta = math.atan2(self.l_r * math.sin(self.delta), (self.l_f + self.l_r) * math.cos(self.delta))
        d.qvel[0:2] = (v * math.cos(th + beta), v * math.sin(th + beta))
        d.qvel[5] = v * math.sin(beta) / self.l_r

    def command(self, d, u, period, n):
        a, rate = float(u[0]), float(u[1])
        lim = self.hw.v_limit
        self.v_cmd = min(max(self.v_cmd + a * period, -lim), lim)
        self.rate = min(max(rate, -self.hw.steer_rate), self.hw.steer_rate)
        # the set-point moves at the rate until it reaches +-delta_max
        free = self.delta + self.rate * period
        delta_end = min(max(free, -self.delta_max), self.delta_max)
        h = period / n
        if self.rate == 0.0 or delta_end == self.delta:
            k = 0
        elif delta_end == free:
            k = n
        else:
            k = min(n, int(math.ceil(abs(delta_end - self.delta) / (abs(self.rate) * h) - 1e-9)))
        self.delta_target = delta_end
        return self._segments(d, period, n, delta_end, k)

    def measure(self, m, d):
        x = super().measure(m, d)
        delta = self.hw.bicycle_angle(float(d.qpos[self.qadr["steer_left"]]), float(d.qpos[self.qadr["steer_right"]]),
                                      self.l_f + self.l_r)
        return np.append(x, delta)


class _Puck(_Robot):
    """The point masses: a puck/ball on one slide joint per axis, a force ``mass * u_i`` along each."""

    def __init__(self, model: Model, options: dict) -> None:
        super().__init__(model, options)
        self.hw = PointMassPuck(**options)
        self.d = int(model.dim)

    def mjcf(self, obstacles, timestep):
        return self.hw.mjcf(self.d, float(self.model.default_radius), float(self.model.params.a_max), obstacles,
                            timestep)

    def set_state(self, m, d, x, u0):
        d.qpos[0:self.d] = x[0:self.d]
        d.qvel[0:self.d] = x[self.d:]

    def command(self, d, u, period, n):
        d.ctrl[0:self.d] = u
        return [(n, None)]

    def measure(self, m, d):
        return np.concatenate([d.qpos[0:self.d], d.qvel[0:self.d]])


_ROBOTS = {"unicycle": _TurtleBot, "quadrotor": _Crazyflie, "bicycle": _Car, "bicycle-steer": _CarSteer,
           "point2d": _Puck, "point3d": _Puck}


@register_plant("mujoco")
class MujocoPlant(Plant):
    """The robot and the scripted obstacles in MuJoCo (see the module docstring).

    Parameters
    ----------
    model : Model
        The filter's model; ``"unicycle"`` (TurtleBot3 Burger), ``"bicycle"``
        or ``"bicycle-steer"`` (1/10 car), ``"quadrotor"`` (Crazyflie 2.x),
        ``"point2d"`` or ``"point3d"`` (a puck or ball).
        Its parameters (offset ``l``, radius, axle distances, steering bound,
        mass, inertia, mixer, speed limits) set the robot's.
    dt : float, optional
        The scenario's integration step: the physics step is
        ``min(dt, default)`` (defaults in :data:`SUPPORTED_MODELS`) unless
        ``timestep`` is given.
    timestep : float, optional
        Physics step, s.  Each control period ``T_c`` takes
        ``N = ceil(T_c / timestep)`` steps of ``T_c / N``.
    **hardware
        Overrides of the robot's hardware dataclass
        (:class:`~c3bf.sim.plants.scenes.TurtleBot3Burger`,
        :class:`~c3bf.sim.plants.scenes.Car1_10` or
        :class:`~c3bf.sim.plants.scenes.Crazyflie2` fields, e.g. ``kv=0.1``,
        ``motor_tau=0.02``).
    """

    def __init__(self, model: Model, dt: float | None = None, *, timestep: float | None = None,
                 **hardware: Any) -> None:
        super().__init__(model)
        if model.name not in _ROBOTS:
            raise C3BFInputError(f"mujoco plant: expected a model with a MuJoCo scene {sorted(_ROBOTS)}, "
                                 f"got {model.name!r}")
        default = SUPPORTED_MODELS[model.name]
        if timestep is not None:
            self.timestep = positive(timestep, "mujoco plant timestep", unit="s")
        elif dt is not None:
            self.timestep = min(positive(dt, "mujoco plant dt", unit="s"), default)
        else:
            self.timestep = default
        try:
            self.robot = _ROBOTS[model.name](model, hardware)
        except TypeError as exc:
            raise C3BFInputError(f"mujoco plant: unknown hardware option ({exc})") from None
        self.mj_model: Any = None
        self.mj_data: Any = None
        self._scene_key: Any = None
        self._contacts: list[Contact] = []
        self.physics_steps = 0
        #: why the simulation stopped being trustworthy (MuJoCo diverged), ``None`` while it is
        self.diverged: str | None = None

    # ------------------------------------------------------------------ scene
    def mjcf(self, obstacles: Sequence[Obstacle] = ()) -> str:
        """The scene's MJCF text for these obstacles (what :meth:`reset` compiles)."""
        return self.robot.mjcf(list(obstacles), self.timestep)

    def reset(self, x0: Any, obstacles: Sequence[Obstacle] = (), u0: Any = None) -> None:
        """Build (or reuse) the scene, put the robot at ``x0``; ``u0`` presets the actuator state (quadrotor)."""
        obs = self._check_obstacles(obstacles)
        x = np.array(self.model.check_state(x0, "plant initial state x0"), dtype=float)
        u0a = None if u0 is None else self.model.check_input(u0, "plant initial input u0")
        key = tuple(repr(ob) for ob in obs)
        if self.mj_model is None or key != self._scene_key:
            self.mj_model = mujoco.MjModel.from_xml_string(self.mjcf(obs))
            self.mj_data = mujoco.MjData(self.mj_model)
            self.robot.bind(self.mj_model)
            m = self.mj_model
            self._touch = self.mj_data.sensordata[: 2 * len(obs)]  # (found, dist) per obstacle, a live view
            self._scene_key = key
        m, d = self.mj_model, self.mj_data
        mujoco.mj_resetData(m, d)
        self.obstacles = obs
        self._c0 = np.array([ob.center for ob in obs], dtype=float).reshape(len(obs), self.model.dim)
        self._cv = np.array([ob.velocity for ob in obs], dtype=float).reshape(len(obs), self.model.dim)
        self._moving = bool(np.any(self._cv))
        self.robot.set_state(m, d, x, u0a)
        self.time = 0.0
        self._place_obstacles(0.0)
        mujoco.mj_forward(m, d)
        self._x = self.robot.measure(m, d)
        self._contacts = []
        self.physics_steps = 0
        self.diverged = None
        for hook in STEP_HOOKS:
            hook(self)

    def _warnings(self) -> int:
        w = self.mj_data.warning
        return sum(int(w[i].number) for i in _DIVERGED_IDS)

    def _place_obstacles(self, t: float) -> None:
        if not self.obstacles:
            return
        c = self._c0 + self._cv * t
        d = self.mj_data
        if self.model.dim == 2:
            d.mocap_pos[:, 0:2] = c
        else:
            d.mocap_pos[:, :] = c

    # ------------------------------------------------------------------- step
    def step(self, u: Any, period: float) -> None:
        if self.mj_data is None:
            raise C3BFInputError("mujoco plant: call reset(x0, obstacles) before step")
        ua = np.asarray(u, dtype=float) if isinstance(u, np.ndarray) else None
        if ua is None or ua.shape != (self.model.m,) or not np.isfinite(ua).all():  # else the fast path
            ua = self.model.check_input(u, "plant input u")
        T = positive(period, "mujoco plant period", unit="s")
        n = max(1, int(math.ceil(T / self.timestep - 1e-9)))
        m, d = self.mj_model, self.mj_data
        m.opt.timestep = T / n
        segments = self.robot.command(d, ua, T, n)
        self._contacts = []
        t0 = self.time
        warned = self._warnings()
        near = self._near_obstacles(T)
        moving = self._moving
        per_substep = self.robot.per_substep
        touch = self._touch
        h = T / n
        k = 0
        for count, apply in segments:
            if apply is not None:
                apply(d)
            if count <= 0:
                continue
            if not near and not per_substep:
                # no contact is possible this period, so the obstacles' places do not matter until its end
                mujoco.mj_step(m, d, nstep=count)
                k += count
                continue
            for _ in range(count):
                t = t0 + k * h
                if moving:
                    self._place_obstacles(t)
                if per_substep:
                    self.robot.before_substep(m, d)
                mujoco.mj_step(m, d)
                if near and touch.any():
                    self._read_touch(t)
                k += 1
        self.physics_steps += int(round(T / m.opt.timestep))
        if self.diverged is None and self._warnings() > warned:
            self.diverged = f"MuJoCo diverged (bad qpos/qvel/qacc) during the period starting at t = {t0:.4f} s"
        self.time = t0 + T
        self._place_obstacles(self.time)
        self._x = self.robot.measure(m, d)
        for hook in STEP_HOOKS:
            hook(self)

    def _near_obstacles(self, period: float) -> bool:
        """Whether the shell can touch an obstacle this period (:func:`c3bf.sim.plants.base.may_touch`)."""
        return may_touch(self.model, self._x, self.obstacles, self.time, period)

    def _read_touch(self, t: float) -> None:
        """Record the shell-obstacle contacts of the last physics step (from the contact sensors)."""
        touch = self._touch
        for k in range(len(self.obstacles)):
            if touch[2 * k] > 0.0:
                name = self.obstacles[k].name or f"obstacle{k}"
                self._contacts.append(Contact(time=t, obstacle=k, name=name, depth=-float(touch[2 * k + 1])))

    def state(self) -> np.ndarray:
        """The measured state; all NaN once the simulation has diverged (see :attr:`diverged`).

        MuJoCo resets a diverged simulation to the model's initial pose and goes
        on; a state from after that would be a silent teleport, so the plant
        reports NaN instead and :func:`c3bf.sim.simulate` stops the run with
        its non-finite-state message.
        """
        if self.mj_data is None:
            raise C3BFInputError("mujoco plant: call reset(x0, obstacles) before state")
        if self.diverged is not None:
            return np.full(self.model.n, np.nan)
        return self._x.copy()

    def contacts(self) -> list[Contact]:
        return list(self._contacts)


def physics_steps_per_second(model_name: str, periods: int = 200) -> float:
    """Physics steps per wall-clock second of the MuJoCo plant of a model (``c3bf bench``).

    See :func:`c3bf.sim.plants.speed.physics_rate` (the robot holds its start
    input for ``periods`` control periods of its first built-in scenario, no
    obstacles, no filter).
    """
    from c3bf.sim.plants.speed import physics_rate

    return physics_rate("mujoco", model_name, periods)["steps_per_second"]
