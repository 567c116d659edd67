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

from c3bf.geometry import Obstacle
from c3bf.models.base import Model
from c3bf.models.quadrotor import rotation_zyx
from c3bf.sim.plants._robots import CarLogic, CarSteerLogic, DiffDriveLogic, QuadrotorLogic, RobotLogic
from c3bf.sim.plants.base import EnginePlant, register_plant
from c3bf.sim.plants.scenes import DEFAULT_TIMESTEP, ROBOT_BODY, PointMassPuck
from c3bf.sim.plants.speed import physics_rate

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


class _Robot(RobotLogic):
    """Robot-specific part of a MuJoCo plant: scene, state in/out, command mapping.

    A period far from obstacles is one ``mj_step`` call unless ``per_substep``.
    """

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


class _TurtleBot(_Robot, DiffDriveLogic):
    def mjcf(self, obstacles, timestep):
        return self.hw.mjcf(self.l, self.radius, obstacles, timestep)

    def bind(self, m):
        self.qadr_left = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "wheel_left")]
        self.qadr_right = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "wheel_right")]
        self.vadr_left = m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "wheel_left")]
        self.vadr_right = m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "wheel_right")]

    def set_state(self, m, d, x, u0):
        x0, y0, th, v, w = (float(a) for a in x)
        d.qpos[0:3] = (x0, y0, self.hw.wheel_radius)
        d.qpos[3:7] = (math.cos(0.5 * th), 0.0, 0.0, math.sin(0.5 * th))
        d.qvel[0:6] = (v * math.cos(th), v * math.sin(th), 0.0, 0.0, 0.0, w)
        wl, wr = self._reset_cmd_vel(v, w, th)
        d.qvel[self.vadr_left], d.qvel[self.vadr_right] = wl, wr
        d.ctrl[0:2] = (wl, wr)

    def command(self, d, u, period, n):
        d.ctrl[0:2] = self._integrate_cmd_vel(u, period)
        return [(n, None)]

    def measure(self, m, d):
        R = _quat_to_matrix(d.qpos[3:7])
        # MuJoCo's free-joint angular velocity is in the body frame: the world yaw rate is R[2] @ omega
        return self._state(float(d.qpos[0]), float(d.qpos[1]), R, float(d.qvel[0]), float(d.qvel[1]),
                           float(R[2] @ d.qvel[3:6]))


class _Crazyflie(_Robot, QuadrotorLogic):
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
        f0 = self._start_thrusts(u0, float(x[8]))
        d.act[0:4] = f0
        d.ctrl[0:4] = f0

    def command(self, d, u, period, n):
        d.ctrl[0:4] = np.clip(u, 0.0, self.fmax)
        return [(n, None)]

    def before_substep(self, m, d):
        R = _quat_to_matrix(d.qpos[3:7])
        f = np.maximum(np.asarray(d.act[0:4]), 0.0)
        d.xfrc_applied[self.body, 0:3] = R @ self._drag(f, R.T @ d.qvel[0:3])

    def measure(self, m, d):
        # the free joint's angular velocity is in the body frame already
        return self._state(d.qpos[0:3], d.qvel[0:3], _quat_to_matrix(d.qpos[3:7]), d.qvel[3:6])


class _Car(_Robot, CarLogic):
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
        self._reset_commands(v, th)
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
        self._command_slip(u, period)
        delta_end, k = self._end_of_period(period, n)
        return self._segments(d, period, n, delta_end, k)

    def measure(self, m, d):
        return self._state(float(d.qpos[0]), float(d.qpos[1]), _quat_to_matrix(d.qpos[3:7]), float(d.qvel[0]),
                           float(d.qvel[1]))


class _CarSteer(_Car, CarSteerLogic):
    """The same car for the ``bicycle-steer`` model: the steering angle is a state, its rate the input.

    The servo set-point moves at the commanded rate ``omega_delta`` (clipped to
    the servo's ``steer_rate``) and stays within ``+-delta_max``; the measured
    ``delta`` is the bicycle angle of the two front wheels' actual steering
    angles (the inverse of the Ackermann split, averaged).
    """

    def _joint_angles(self, delta: float, m, d) -> None:
        dl, dr = self._ackermann(delta)
        d.qpos[self.qadr["steer_left"]], d.qpos[self.qadr["steer_right"]] = dl, dr
        d.act[self.steer_act] = (dl, dr)

    def set_state(self, m, d, x, u0):
        super().set_state(m, d, x[:4], u0)
        self._reset_steering(float(x[4]))
        self._joint_angles(self.delta, m, d)
        vx, vy, yaw_rate = self._start_motion(float(x[2]), float(x[3]))
        d.qvel[0:2] = (vx, vy)
        d.qvel[5] = yaw_rate

    def command(self, d, u, period, n):
        self._command_rate(u, period)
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
class MujocoPlant(EnginePlant):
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

    robots = _ROBOTS
    default_timesteps = SUPPORTED_MODELS
    supported_what = "MuJoCo scene"

    def __init__(self, model: Model, dt: float | None = None, *, timestep: float | None = None,
                 **hardware: Any) -> None:
        super().__init__(model, dt, timestep, hardware)
        self.mj_model: Any = None
        self.mj_data: Any = None

    # ------------------------------------------------------------------ scene
    def mjcf(self, obstacles: Sequence[Obstacle] = ()) -> str:
        """The scene's MJCF text for these obstacles (what :meth:`reset` compiles)."""
        return self.robot.mjcf(list(obstacles), self.timestep)

    def _built(self) -> bool:
        return self.mj_data is not None

    def _build(self, obs: list[Obstacle]) -> None:
        self.mj_model = mujoco.MjModel.from_xml_string(self.mjcf(obs))
        self.mj_data = mujoco.MjData(self.mj_model)
        self.robot.bind(self.mj_model)
        self._touch = self.mj_data.sensordata[: 2 * len(obs)]  # (found, dist) per obstacle, a live view

    def _start(self, x: np.ndarray, u0: np.ndarray | None) -> np.ndarray:
        m, d = self.mj_model, self.mj_data
        mujoco.mj_resetData(m, d)
        self.robot.set_state(m, d, x, u0)
        self._place_obstacles(0.0)
        mujoco.mj_forward(m, d)
        return self.robot.measure(m, d)

    def reset(self, x0: Any, obstacles: Sequence[Obstacle] = (), u0: Any = None) -> None:
        super().reset(x0, obstacles, u0)
        for hook in STEP_HOOKS:
            hook(self)

    def _warnings(self) -> int:
        w = self.mj_data.warning
        return sum(int(w[i].number) for i in _DIVERGED_IDS)

    def _place_obstacles(self, t: float) -> None:
        if not self.obstacles:
            return
        c = self._obstacle_centres(t)
        d = self.mj_data
        if self.model.dim == 2:
            d.mocap_pos[:, 0:2] = c
        else:
            d.mocap_pos[:, :] = c

    # ------------------------------------------------------------------- step
    def step(self, u: Any, period: float) -> None:
        ua, T, n = self._begin_step(u, period)
        m, d = self.mj_model, self.mj_data
        m.opt.timestep = T / n
        segments = self.robot.command(d, ua, T, n)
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

    def _read_touch(self, t: float) -> None:
        """Record the shell-obstacle contacts of the last physics step (from the contact sensors)."""
        touch = self._touch
        for k in range(len(self.obstacles)):
            if touch[2 * k] > 0.0:
                self._add_contact(t, k, -float(touch[2 * k + 1]))


def physics_steps_per_second(model_name: str, periods: int = 200) -> float:
    """Physics steps per wall-clock second of the MuJoCo plant of a model (:func:`~c3bf.sim.plants.speed.physics_rate`)."""
    return physics_rate("mujoco", model_name, periods)["steps_per_second"]
