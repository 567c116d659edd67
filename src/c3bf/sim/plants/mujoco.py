"""MuJoCo plants: the filter's commands on a simulated TurtleBot3 Burger, 1/10 car and Crazyflie 2.x.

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
  body frame already).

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
from c3bf.sim.plants.base import Contact, Plant, register_plant
from c3bf.sim.plants.scenes import ROBOT_BODY, SHELL_GEOM, Car1_10, Crazyflie2, TurtleBot3Burger

__all__ = ["MujocoPlant", "SUPPORTED_MODELS", "physics_steps_per_second", "STEP_HOOKS"]

#: callables ``hook(plant)`` run after every reset and every step of every MuJoCo plant
#: (the render hook: :mod:`c3bf.viz.physics_video` appends a frame recorder for one run)
STEP_HOOKS: list = []

#: models with a MuJoCo scene, and the default physics step of each, s
SUPPORTED_MODELS = {"unicycle": 0.002, "quadrotor": 0.001, "bicycle": 0.002, "bicycle-steer": 0.002}
#: MuJoCo's warnings of a diverged simulation (it then resets the state to the model's initial pose)
_DIVERGED = ("mjWARN_BADQPOS", "mjWARN_BADQVEL", "mjWARN_BADQACC")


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

    def command(self, d: Any, u: np.ndarray, period: float) -> None:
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
        hb = 0.5 * self.hw.track
        return (v - w * hb) / self.hw.wheel_radius, (v + w * hb) / self.hw.wheel_radius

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

    def command(self, d, u, period):
        a, alpha = float(u[0]), float(u[1])
        self.v_cmd = min(max(self.v_cmd + a * period, -self.v_max), self.v_max)
        self.w_cmd = min(max(self.w_cmd + alpha * period, -self.omega_max), self.omega_max)
        d.ctrl[0:2] = self._wheels(self.v_cmd, self.w_cmd)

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

    def command(self, d, u, period):
        d.ctrl[0:4] = np.clip(u, 0.0, self.fmax)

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
    per_substep = True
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
        self.act = {n: aid(n) for n in ("steer_left", "steer_right", "drive_left", "drive_right")}

    def _ackermann(self, delta: float) -> tuple[float, float]:
        L, hb = self.l_f + self.l_r, 0.5 * self.hw.track
        t = math.tan(delta)
        return math.atan2(L * t, L - hb * t), math.atan2(L * t, L + hb * t)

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
        d.ctrl[self.act["steer_left"]] = d.ctrl[self.act["steer_right"]] = 0.0

    def command(self, d, u, period):
        a, beta = float(u[0]), float(u[1])
        lim = self.hw.v_limit
        self.v_cmd = min(max(self.v_cmd + a * period, -lim), lim)
        delta = float(self.model.slip_to_steering(beta))
        self.delta_target = min(max(delta, -self.delta_max), self.delta_max)

    def before_substep(self, m, d):
        h = m.opt.timestep
        step = self.hw.steer_rate * h
        self.delta += min(max(self.delta_target - self.delta, -step), step)
        dl, dr = self._ackermann(self.delta)
        d.ctrl[self.act["steer_left"]], d.ctrl[self.act["steer_right"]] = dl, dr
        w = 0.5 * (float(d.qvel[self.dof["rear_left"]]) + float(d.qvel[self.dof["rear_right"]]))
        tau = self.hw.k_drive * (self.v_cmd - self.hw.wheel_radius * w)
        tau = min(max(tau, -self.hw.tau_max), self.hw.tau_max)
        d.ctrl[self.act["drive_left"]] = d.ctrl[self.act["drive_right"]] = tau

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
        d.ctrl[self.act["steer_left"]], d.ctrl[self.act["steer_right"]] = dl, dr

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

    def command(self, d, u, period):
        a, rate = float(u[0]), float(u[1])
        lim = self.hw.v_limit
        self.v_cmd = min(max(self.v_cmd + a * period, -lim), lim)
        self.rate = min(max(rate, -self.hw.steer_rate), self.hw.steer_rate)

    def before_substep(self, m, d):
        self.delta = min(max(self.delta + self.rate * m.opt.timestep, -self.delta_max), self.delta_max)
        self.delta_target = self.delta  # the set-point itself moves at the rate: no further servo limit
        super().before_substep(m, d)

    def measure(self, m, d):
        x = super().measure(m, d)
        L, hb = self.l_f + self.l_r, 0.5 * self.hw.track
        tl, tr = math.tan(float(d.qpos[self.qadr["steer_left"]])), math.tan(float(d.qpos[self.qadr["steer_right"]]))
        delta = 0.5 * (math.atan2(L * tl, L + hb * tl) + math.atan2(L * tr, L - hb * tr))
        return np.append(x, delta)


_ROBOTS = {"unicycle": _TurtleBot, "quadrotor": _Crazyflie, "bicycle": _Car, "bicycle-steer": _CarSteer}


@register_plant("mujoco")
class MujocoPlant(Plant):
    """The robot and the scripted obstacles in MuJoCo (see the module docstring).

    Parameters
    ----------
    model : Model
        The filter's model; ``"unicycle"`` (TurtleBot3 Burger), ``"bicycle"``
        or ``"bicycle-steer"`` (1/10 car) or ``"quadrotor"`` (Crazyflie 2.x).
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
            self._shell = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, SHELL_GEOM)
            self._obstacle_geom = {
                mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"obstacle{k}"): k for k in range(len(obs))
            }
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
        self._contacts = []
        self.physics_steps = 0
        self.diverged = None
        for hook in STEP_HOOKS:
            hook(self)

    def _warnings(self) -> int:
        return sum(int(self.mj_data.warning[int(getattr(mujoco.mjtWarning, w))].number) for w in _DIVERGED)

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
        ua = self.model.check_input(u, "plant input u")
        T = positive(period, "mujoco plant period", unit="s")
        n = max(1, int(math.ceil(T / self.timestep - 1e-9)))
        m, d = self.mj_model, self.mj_data
        m.opt.timestep = T / n
        self.robot.command(d, ua, T)
        self._contacts = []
        t0 = self.time
        warned = self._warnings()
        near = self._near_obstacles(T)
        moving = self._moving
        if not near and not self.robot.per_substep:
            # no contact is possible this period, so the obstacles' places do not matter until its end
            mujoco.mj_step(m, d, nstep=n)
            n = 0
        for k in range(n):
            t = t0 + k * (T / n)
            if moving:
                self._place_obstacles(t)
            self.robot.before_substep(m, d)
            mujoco.mj_step(m, d)
            if near and d.ncon:
                self._scan_contacts(t)
        self.physics_steps += int(round(T / m.opt.timestep))
        if self.diverged is None and self._warnings() > warned:
            self.diverged = f"MuJoCo diverged (bad qpos/qvel/qacc) during the period starting at t = {t0:.4f} s"
        self.time = t0 + T
        self._place_obstacles(self.time)
        for hook in STEP_HOOKS:
            hook(self)

    def _near_obstacles(self, period: float) -> bool:
        """Whether the shell can touch an obstacle during the coming period (else the contact scan is skipped).

        True when some obstacle's true clearance to the shell is below
        ``2 (|v_v| + |c_dot|) T_c + 5 cm`` at the start of the period.
        """
        if not self.obstacles:
            return False
        x = self.robot.measure(self.mj_model, self.mj_data)
        pk = self.model.point(x)
        speed = float(np.linalg.norm(pk.velocity))
        for ob in self.obstacles:
            reach = 2.0 * (speed + float(np.linalg.norm(ob.velocity))) * period + 0.05
            if ob.at(self.time).clearance(pk.position, self.model.default_radius) < reach:
                return True
        return False

    def _scan_contacts(self, t: float) -> None:
        d = self.mj_data
        g1s, g2s = d.contact.geom1, d.contact.geom2
        hits = np.flatnonzero((g1s == self._shell) | (g2s == self._shell))  # wheel-floor contacts are the rest
        seen: set[int] = set()
        for i in hits:
            c = d.contact[int(i)]
            g1, g2 = int(c.geom1), int(c.geom2)
            k = self._obstacle_geom.get(g2 if g1 == self._shell else g1)
            if k is None or k in seen:
                continue
            seen.add(k)
            name = self.obstacles[k].name or f"obstacle{k}"
            self._contacts.append(Contact(time=t, obstacle=k, name=name, depth=-float(c.dist)))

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
        return self.robot.measure(self.mj_model, self.mj_data)

    def contacts(self) -> list[Contact]:
        return list(self._contacts)


def physics_steps_per_second(model_name: str, periods: int = 200) -> float:
    """Physics steps per wall-clock second of the MuJoCo plant of a model (for ``c3bf bench``).

    The robot holds its start input (standing still, hovering) for ``periods``
    control periods of the built-in scenarios' length, without obstacles or a filter.

    Parameters
    ----------
    model_name : {"unicycle", "bicycle", "quadrotor"}
    periods : int
        Number of control periods to time.

    Returns
    -------
    float
        ``physics_steps / wall time``.
    """
    import time

    from c3bf._checks import integer_at_least
    from c3bf.models import make_model
    from c3bf.sim.plants.mismatch import DEFAULT_PERIOD

    periods = integer_at_least(periods, 1, "physics_steps_per_second periods")
    model = make_model(model_name)
    plant = MujocoPlant(model)
    x0 = np.zeros(model.n)
    u = np.zeros(model.m)
    if model_name == "quadrotor":
        x0[2] = 1.0
        u[:] = model.hover_thrust
    plant.reset(x0, [])
    T = DEFAULT_PERIOD.get(model_name, 0.05)
    start = time.perf_counter()
    for _ in range(periods):
        plant.step(u, T)
    return plant.physics_steps / (time.perf_counter() - start)
