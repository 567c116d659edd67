"""PyBullet plants: the filter's commands on the same robots as the MuJoCo plants, in Bullet.

Needs the optional extra ``pybullet`` (``pip install 'c3bf[pybullet]'``, the
``pybullet`` wheel).  The paper validated C3BF in PyBullet; these plants let a
user check that a result does not hang on one engine.  Every plant has its own
physics server in ``DIRECT`` mode (no GUI, no shared state between plants); the
bodies are built from primitive shapes by the project (no URDF or mesh is read
or downloaded).  Bullet draws no random numbers and is stepped with
deterministic overlapping pairs, so a run is reproducible bit for bit.

Robots (the hardware numbers are the dataclasses of :mod:`c3bf.sim.plants.scenes`
that the MuJoCo plants use, the geometry the filter model's parameters):

* **unicycle**: the TurtleBot3 Burger; ``cmd_vel`` integrated and clipped as on
  the robot (:class:`~c3bf.sim.plants.mujoco.MujocoPlant`), the wheel speeds
  ``w_{L,R} = (v_c -+ omega_c b/2) / r_w`` held by Bullet's velocity motors with
  the servo's torque limit (a constraint, stiffer than MuJoCo's ``k_v`` loop);
* **bicycle** / **bicycle-steer**: the 1/10 car; Ackermann split of the
  rate-limited servo angle held by Bullet position motors, the rear wheels
  driven by ``tau = clip(k_drive (v_c - r_w w_rear), +-tau_max)``;
* **quadrotor**: the Crazyflie 2.x as one rigid body; the four lagged thrusts
  ``f <- f + (f_c - f)(1 - e^{-h/tau_m})`` give the body force ``sum f_i e_3``
  and torque ``M f`` (the model's mixer), plus the rotor drag of the MuJoCo
  plant, applied before every physics step.

Obstacles are static bodies placed at ``c(t) = c_0 + c_dot t`` before every
physics step (Bullet has no ellipsoid: an ellipse or ellipsoid is the convex
hull of points on a slightly enlarged surface that contains the true shape).
Collision groups as in the MuJoCo scenes: the floor touches the wheels and the
caster, the obstacles only the robot's footprint shell (the filter's disc or
sphere of radius ``w/2`` at ``p_v``), so an engine contact means the protected
disc entered the obstacle; they are cross-checked with the clearance.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np



def _import_pybullet() -> Any:
    """Import ``pybullet`` with its C-level ``build time`` banner kept off stdout and stderr (``c3bf run --json``)."""
    import os
    import sys

    sys.stdout.flush()
    sys.stderr.flush()
    try:
        saved = [os.dup(1), os.dup(2)]
    except OSError:  # pragma: no cover - no file descriptors 1 and 2
        import pybullet

        return pybullet
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            os.dup2(null.fileno(), 2)
            import pybullet

            try:  # the banner may sit in C's stdio buffer: flush it into /dev/null
                import ctypes

                ctypes.CDLL(None).fflush(None)
            except (OSError, AttributeError):  # pragma: no cover - no C library to call
                pass
    finally:
        for fd, s in zip((1, 2), saved):
            os.dup2(s, fd)
            os.close(s)
    return pybullet


try:
    pb = _import_pybullet()
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError("the PyBullet plant needs the optional extra 'pybullet': pip install 'c3bf[pybullet]'") from exc

from c3bf._checks import integer_at_least
from c3bf.errors import C3BFInputError
from c3bf.geometry import Obstacle
from c3bf.models.base import Model
from c3bf.models.quadrotor import rotation_zyx
from c3bf.sim.plants._robots import CarLogic, CarSteerLogic, DiffDriveLogic, QuadrotorLogic, RobotLogic
from c3bf.sim.plants.base import EnginePlant, register_plant
from c3bf.sim.plants.scenes import _SHELL_HALF_HEIGHT, DEFAULT_TIMESTEP, PLANAR_SHELL_Z, quat_z_to
from c3bf.sim.plants.speed import physics_rate

__all__ = ["PybulletPlant", "SUPPORTED_MODELS", "physics_steps_per_second"]

#: models with a PyBullet robot, and the default physics step of each, s (the MuJoCo plants' defaults)
SUPPORTED_MODELS = {k: DEFAULT_TIMESTEP[k] for k in ("unicycle", "quadrotor", "bicycle", "bicycle-steer")}
#: collision groups (bit masks): the floor and what rolls on it; the footprint shell and the obstacles
_FLOOR, _SHELL = 1, 2
#: points on a meridian/parallel of the convex hull standing in for an ellipse or an ellipsoid
_HULL_N = 24


def _matrix_to_quat(R: np.ndarray) -> tuple[float, float, float, float]:
    """Bullet quaternion ``(x, y, z, w)`` of a rotation matrix (Shepperd's method)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(1.0 + tr)
        w, x, y, z = 0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        w, x, y, z = (R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        w, x, y, z = (R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        w, x, y, z = (R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return (x / n, y / n, z / n, w / n)


def _quat_z_to(axis: np.ndarray) -> tuple[float, float, float, float]:
    """Bullet quaternion ``(x, y, z, w)`` rotating +z onto the unit vector ``axis`` (the MJCF one reordered)."""
    w, x, y, z = quat_z_to(axis)
    return (x, y, z, w)


def _ellipsoid_hull(a: float, b: float, c: float) -> list[list[float]]:
    """Points whose convex hull contains the ellipsoid with semi-axes ``(a, b, c)`` (at most 1.8 % larger).

    A polytope inscribed in the sphere with ``n`` meridians and ``n / 2``
    parallels contains the sphere of radius ``cos(pi / n) cos(pi / n)``;
    scaling by its inverse makes the hull contain the unit sphere.
    """
    n = _HULL_N
    grow = 1.0 / (math.cos(math.pi / n) * math.cos(math.pi / n))
    pts = [[0.0, 0.0, c * grow], [0.0, 0.0, -c * grow]]
    for i in range(1, n // 2):
        el = -0.5 * math.pi + i * (2 * math.pi / n)
        for j in range(n):
            az = j * (2 * math.pi / n)
            pts.append([a * grow * math.cos(el) * math.cos(az), b * grow * math.cos(el) * math.sin(az),
                        c * grow * math.sin(el)])
    return pts


def _elliptic_prism(a: float, b: float, half: float) -> list[list[float]]:
    """Points whose convex hull is a vertical prism containing the ellipse ``(a, b)`` (at most 0.2 % larger)."""
    n = 2 * _HULL_N
    grow = 1.0 / math.cos(math.pi / n)
    pts = []
    for j in range(n):
        az = j * (2 * math.pi / n)
        for z in (-half, half):
            pts.append([a * grow * math.cos(az), b * grow * math.sin(az), z])
    return pts


#: time constant of the shell-obstacle contact, s (MuJoCo's default ``solref`` time constant)
_CONTACT_TC = 0.02


def _finish(cid: int, body: int, links: Sequence[int]) -> None:
    """Settings every robot gets: no default damping, no sleeping, a soft shell contact.

    Bullet damps every body by default (0.04 per second); the robots get their
    losses from the model only.  A hovering or parked robot must not be put to
    sleep.  Bullet's rigid contact stops the shell *before* it enters an
    obstacle (a speculative contact), so the true clearance would never go
    negative and could not confirm a collision: the shell's contact is a
    critically damped spring-damper instead, ``k = m / t_c^2``,
    ``d = 2 m / t_c`` with the robot's mass ``m`` and ``t_c = 0.02`` s, the
    softness of MuJoCo's default contact (applied per contact point, as in
    MuJoCo).  The shell's friction is 1 (with the obstacles' 1, Bullet's
    product rule gives MuJoCo's default 1).
    """
    mass = 0.0
    for k in links:
        pb.changeDynamics(body, k, linearDamping=0.0, angularDamping=0.0, physicsClientId=cid)
        mass += float(pb.getDynamicsInfo(body, k, physicsClientId=cid)[0])
    pb.changeDynamics(body, -1, activationState=pb.ACTIVATION_STATE_DISABLE_SLEEPING,
                      contactStiffness=mass / _CONTACT_TC ** 2, contactDamping=2.0 * mass / _CONTACT_TC,
                      lateralFriction=1.0, physicsClientId=cid)


class _Frame:
    """Pose and twist of a base link frame from Bullet's base, whose reported pose is the centre of mass.

    ``com`` is the centre of mass in the link frame; ``p_frame = p_com - R com``
    and ``v_frame = v_com - omega x (R com)``.
    """

    def __init__(self, com: Sequence[float]) -> None:
        self.com = np.asarray(com, dtype=float)

    def get(self, cid: int, body: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        pos, q = pb.getBasePositionAndOrientation(body, physicsClientId=cid)
        v, w = pb.getBaseVelocity(body, physicsClientId=cid)
        R = np.array(pb.getMatrixFromQuaternion(q)).reshape(3, 3)
        rc = R @ self.com
        w = np.asarray(w)
        return np.asarray(pos) - rc, R, np.asarray(v) - np.cross(w, rc), w

    def set(self, cid: int, body: int, pos, R: np.ndarray, v, w) -> None:
        rc = R @ self.com
        pb.resetBasePositionAndOrientation(body, list(np.asarray(pos) + rc), _matrix_to_quat(R), physicsClientId=cid)
        pb.resetBaseVelocity(body, list(np.asarray(v) + np.cross(w, rc)), list(w), physicsClientId=cid)


def _rot_z(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class _Robot(RobotLogic):
    """Robot-specific part of a PyBullet plant: bodies, state in/out, command mapping."""

    def __init__(self, model: Model, options: dict) -> None:
        super().__init__(model, options)
        self.cid = -1
        self.body = -1

    def build(self, cid: int) -> int:
        raise NotImplementedError

    def set_state(self, x: np.ndarray, u0: np.ndarray | None) -> None:
        raise NotImplementedError

    def command(self, u: np.ndarray, period: float) -> None:
        raise NotImplementedError

    def before_substep(self, h: float) -> None:
        """Forces that depend on the state (drive loop, rotors), applied before each physics step."""

    def measure(self) -> np.ndarray:
        raise NotImplementedError


def _cylinder_y(cid: int, radius: float, width: float) -> int:
    """A wheel: a cylinder whose axis is the link's y axis."""
    return pb.createCollisionShape(pb.GEOM_CYLINDER, radius=radius, height=width,
                                   collisionFrameOrientation=pb.getQuaternionFromEuler((0.5 * math.pi, 0, 0)),
                                   physicsClientId=cid)


def _shell_cylinder(cid: int, radius: float, pos: Sequence[float]) -> int:
    return pb.createCollisionShape(pb.GEOM_CYLINDER, radius=max(radius, 1e-4), height=2 * _SHELL_HALF_HEIGHT,
                                   collisionFramePosition=list(pos), physicsClientId=cid)


def _floor(cid: int) -> int:
    """The floor: friction 1, so that Bullet's product rule gives each wheel its own tyre friction."""
    plane = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=cid)
    body = pb.createMultiBody(0.0, plane, physicsClientId=cid)
    pb.changeDynamics(body, -1, lateralFriction=1.0, physicsClientId=cid)  # Bullet's default is 0.5
    pb.setCollisionFilterGroupMask(body, -1, _FLOOR, _FLOOR, physicsClientId=cid)
    return body


class _TurtleBot(_Robot, DiffDriveLogic):
    def __init__(self, model: Model, options: dict) -> None:
        if "kv" in options:  # silently ignoring it would misreport what ran
            raise C3BFInputError("pybullet plant: expected no 'kv' (MuJoCo's wheel-loop gain): Bullet's velocity "
                                 f"motor has no gain, only the torque limit; got kv={options['kv']!r}")
        super().__init__(model, options)
        self.frame = _Frame(self.hw.chassis_com)

    def build(self, cid):
        hw, r = self.hw, self.hw.wheel_radius
        _floor(cid)
        shell = _shell_cylinder(cid, self.radius, (self.l, 0.0, PLANAR_SHELL_Z - r))
        caster = pb.createCollisionShape(pb.GEOM_SPHERE, radius=hw.caster_radius,
                                         collisionFramePosition=[hw.caster_x, 0.0, hw.caster_radius - r],
                                         physicsClientId=cid)
        wheel = _cylinder_y(cid, r, hw.wheel_width)
        hb = 0.5 * hw.track
        self.body = pb.createMultiBody(
            baseMass=hw.chassis_mass, baseCollisionShapeIndex=shell, basePosition=[0, 0, r],
            baseInertialFramePosition=list(hw.chassis_com),
            linkMasses=[0.0, hw.wheel_mass, hw.wheel_mass], linkCollisionShapeIndices=[caster, wheel, wheel],
            linkVisualShapeIndices=[-1, -1, -1], linkPositions=[[0, 0, 0], [0, hb, 0], [0, -hb, 0]],
            linkOrientations=[[0, 0, 0, 1]] * 3, linkInertialFramePositions=[[0, 0, 0]] * 3,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * 3, linkParentIndices=[0, 0, 0],
            linkJointTypes=[pb.JOINT_FIXED, pb.JOINT_REVOLUTE, pb.JOINT_REVOLUTE],
            linkJointAxis=[[0, 0, 1], [0, 1, 0], [0, 1, 0]], physicsClientId=cid)
        b = self.body
        pb.changeDynamics(b, -1, localInertiaDiagonal=list(hw.chassis_inertia), physicsClientId=cid)
        for k in (1, 2):
            pb.changeDynamics(b, k, localInertiaDiagonal=list(hw.wheel_inertia), lateralFriction=hw.friction,
                              physicsClientId=cid)
            pb.setCollisionFilterGroupMask(b, k, _FLOOR, _FLOOR, physicsClientId=cid)
        pb.changeDynamics(b, 0, lateralFriction=0.0, physicsClientId=cid)  # the frictionless ball caster
        pb.setCollisionFilterGroupMask(b, 0, _FLOOR, _FLOOR, physicsClientId=cid)
        pb.setCollisionFilterGroupMask(b, -1, _SHELL, _SHELL, physicsClientId=cid)
        _finish(cid, b, (-1, 0, 1, 2))
        self.cid = cid
        return b

    def _drive(self, wl: float, wr: float) -> None:
        pb.setJointMotorControlArray(self.body, [1, 2], pb.VELOCITY_CONTROL, targetVelocities=[wl, wr],
                                     forces=[self.hw.torque_limit] * 2, physicsClientId=self.cid)

    def set_state(self, x, u0):
        x0, y0, th, v, w = (float(a) for a in x)
        self.frame.set(self.cid, self.body, (x0, y0, self.hw.wheel_radius), _rot_z(th),
                       (v * math.cos(th), v * math.sin(th), 0.0), np.array([0.0, 0.0, w]))
        wl, wr = self._reset_cmd_vel(v, w, th)
        pb.resetJointState(self.body, 1, 0.0, wl, physicsClientId=self.cid)
        pb.resetJointState(self.body, 2, 0.0, wr, physicsClientId=self.cid)
        self._drive(wl, wr)

    def command(self, u, period):
        self._drive(*self._integrate_cmd_vel(u, period))

    def measure(self):
        p, R, v, w = self.frame.get(self.cid, self.body)
        return self._state(float(p[0]), float(p[1]), R, float(v[0]), float(v[1]), float(w[2]))


class _Crazyflie(_Robot, QuadrotorLogic):
    def __init__(self, model: Model, options: dict) -> None:
        super().__init__(model, options)
        self.mixer = np.asarray(model.mixer, dtype=float)
        self.f = np.full(4, self.hover)
        self.f_cmd = self.f.copy()

    def build(self, cid):
        p = self.model.params
        shell = pb.createCollisionShape(pb.GEOM_SPHERE, radius=max(self.model.default_radius, 1e-4),
                                        collisionFramePosition=[0, 0, float(p.l)], physicsClientId=cid)
        self.body = pb.createMultiBody(baseMass=float(p.mass), baseCollisionShapeIndex=shell, basePosition=[0, 0, 1],
                                       physicsClientId=cid)
        pb.changeDynamics(self.body, -1, localInertiaDiagonal=[float(a) for a in p.inertia], physicsClientId=cid)
        pb.setCollisionFilterGroupMask(self.body, -1, _SHELL, _SHELL, physicsClientId=cid)
        _finish(cid, self.body, (-1,))
        self.cid = cid
        return self.body

    def set_state(self, x, u0):
        R = rotation_zyx(float(x[6]), float(x[7]), float(x[8]))
        pb.resetBasePositionAndOrientation(self.body, [float(a) for a in x[0:3]], _matrix_to_quat(R),
                                           physicsClientId=self.cid)
        pb.resetBaseVelocity(self.body, [float(a) for a in x[3:6]], list(R @ x[9:12]), physicsClientId=self.cid)
        self.f = self._start_thrusts(u0, float(x[8]))
        self.f_cmd = self.f.copy()

    def command(self, u, period):
        self.f_cmd = np.clip(u, 0.0, self.fmax)

    def before_substep(self, h):
        cid, b = self.cid, self.body
        pos, q = pb.getBasePositionAndOrientation(b, physicsClientId=cid)
        v, _ = pb.getBaseVelocity(b, physicsClientId=cid)
        R = np.array(pb.getMatrixFromQuaternion(q)).reshape(3, 3)
        f = np.maximum(self.f, 0.0)
        force_body = self._drag(f, R.T @ np.asarray(v))
        force_body[2] += float(f.sum())
        pb.applyExternalForce(b, -1, list(R @ force_body), pos, pb.WORLD_FRAME, physicsClientId=cid)
        pb.applyExternalTorque(b, -1, list(R @ (self.mixer @ f)), pb.WORLD_FRAME, physicsClientId=cid)
        # the motors' exact first-order step over h (what MuJoCo's filterexact does)
        self.f = self.f + (self.f_cmd - self.f) * (1.0 - math.exp(-h / self.hw.motor_tau))

    def measure(self):
        pos, q = pb.getBasePositionAndOrientation(self.body, physicsClientId=self.cid)
        v, w = pb.getBaseVelocity(self.body, physicsClientId=self.cid)
        R = np.array(pb.getMatrixFromQuaternion(q)).reshape(3, 3)
        return self._state(pos, v, R, R.T @ np.asarray(w))  # Bullet's angular velocity is in the world frame


class _Car(_Robot, CarLogic):
    per_substep = True
    #: link indices: rear left, rear right, knuckle left, front left, knuckle right, front right
    REAR, KNUCKLE, FRONT = (0, 1), (2, 4), (3, 5)

    def __init__(self, model: Model, options: dict) -> None:
        super().__init__(model, options)
        self.frame = _Frame((0.0, 0.0, self.hw.com_height))
        self._sent: float | None = None  # the steering angle last sent to the position motors

    def build(self, cid):
        hw, r = self.hw, self.hw.wheel_radius
        _floor(cid)
        shell = _shell_cylinder(cid, self.model.default_radius, (0.0, 0.0, PLANAR_SHELL_Z - r))
        wheel = _cylinder_y(cid, r, hw.wheel_width)
        hb = 0.5 * hw.track
        self.body = pb.createMultiBody(
            baseMass=hw.chassis_mass, baseCollisionShapeIndex=shell, basePosition=[0, 0, r],
            baseInertialFramePosition=list(self.frame.com),
            linkMasses=[hw.wheel_mass, hw.wheel_mass, hw.knuckle_mass, hw.wheel_mass, hw.knuckle_mass, hw.wheel_mass],
            linkCollisionShapeIndices=[wheel, wheel, -1, wheel, -1, wheel],
            linkVisualShapeIndices=[-1] * 6,
            linkPositions=[[-self.l_r, hb, 0], [-self.l_r, -hb, 0], [self.l_f, hb, 0], [0, 0, 0],
                           [self.l_f, -hb, 0], [0, 0, 0]],
            linkOrientations=[[0, 0, 0, 1]] * 6, linkInertialFramePositions=[[0, 0, 0]] * 6,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * 6, linkParentIndices=[0, 0, 0, 3, 0, 5],
            linkJointTypes=[pb.JOINT_REVOLUTE] * 6,
            linkJointAxis=[[0, 1, 0], [0, 1, 0], [0, 0, 1], [0, 1, 0], [0, 0, 1], [0, 1, 0]], physicsClientId=cid)
        b = self.body
        pb.changeDynamics(b, -1, localInertiaDiagonal=list(hw.chassis_inertia()), physicsClientId=cid)
        for k in self.REAR + self.FRONT:
            pb.changeDynamics(b, k, localInertiaDiagonal=list(hw.wheel_inertia()), lateralFriction=hw.friction,
                              physicsClientId=cid)
            pb.setCollisionFilterGroupMask(b, k, _FLOOR, _FLOOR, physicsClientId=cid)
        for k in self.KNUCKLE:
            # (Bullet has no armature: the MuJoCo knuckle's steer_armature is left out)
            pb.changeDynamics(b, k, localInertiaDiagonal=[hw.knuckle_inertia] * 3, jointDamping=hw.steer_damping,
                              physicsClientId=cid)
        pb.setCollisionFilterGroupMask(b, -1, _SHELL, _SHELL, physicsClientId=cid)
        # free-rolling wheels: switch off Bullet's default velocity motors (the rear ones get torques)
        pb.setJointMotorControlArray(b, list(self.REAR + self.FRONT), pb.VELOCITY_CONTROL, forces=[0.0] * 4,
                                     physicsClientId=cid)
        _finish(cid, b, range(-1, 6))
        self.cid = cid
        return b

    def _steer(self, delta: float) -> None:
        if delta == self._sent:
            return  # the position motors hold their last target
        self._sent = delta
        dl, dr = self.hw.ackermann(delta, self.l_f + self.l_r)
        # Bullet's position motor (a stiff constraint with a torque bound) stands in for the servo's kp loop
        pb.setJointMotorControlArray(self.body, list(self.KNUCKLE), pb.POSITION_CONTROL, targetPositions=[dl, dr],
                                     forces=[self.hw.steer_kp * self.delta_max] * 2, physicsClientId=self.cid)

    def set_state(self, x, u0):
        x0, y0, th, v = (float(a) for a in x[:4])
        r = self.hw.wheel_radius
        self.frame.set(self.cid, self.body, (x0, y0, r), _rot_z(th), (v * math.cos(th), v * math.sin(th), 0.0),
                       np.zeros(3))
        for k in self.REAR + self.FRONT:
            pb.resetJointState(self.body, k, 0.0, v / r, physicsClientId=self.cid)
        for k in self.KNUCKLE:
            pb.resetJointState(self.body, k, 0.0, 0.0, physicsClientId=self.cid)
        self._reset_commands(v, th)
        self._sent = None
        self._steer(0.0)

    def command(self, u, period):
        self._command_slip(u, period)

    def before_substep(self, h):
        step = self.hw.steer_rate * h
        self.delta += min(max(self.delta_target - self.delta, -step), step)
        self._steer(self.delta)
        (_, wl, _, _), (_, wr, _, _) = pb.getJointStates(self.body, list(self.REAR), physicsClientId=self.cid)
        tau = self.hw.k_drive * (self.v_cmd - self.hw.wheel_radius * 0.5 * (wl + wr))
        tau = min(max(tau, -self.hw.tau_max), self.hw.tau_max)
        pb.setJointMotorControlArray(self.body, list(self.REAR), pb.TORQUE_CONTROL, forces=[tau, tau],
                                     physicsClientId=self.cid)

    def measure(self):
        p, R, v, _ = self.frame.get(self.cid, self.body)
        return self._state(float(p[0]), float(p[1]), R, float(v[0]), float(v[1]))


class _CarSteer(_Car, CarSteerLogic):
    """The same car for ``bicycle-steer``: the servo set-point moves at the commanded rate (as on MuJoCo)."""

    def set_state(self, x, u0):
        super().set_state(x[:4], u0)
        self._reset_steering(float(x[4]))
        dl, dr = self.hw.ackermann(self.delta, self.l_f + self.l_r)
        pb.resetJointState(self.body, self.KNUCKLE[0], dl, 0.0, physicsClientId=self.cid)
        pb.resetJointState(self.body, self.KNUCKLE[1], dr, 0.0, physicsClientId=self.cid)
        self._sent = None
        self._steer(self.delta)
        th = float(x[2])
        vx, vy, yaw_rate = self._start_motion(th, float(x[3]))
        self.frame.set(self.cid, self.body, (float(x[0]), float(x[1]), self.hw.wheel_radius), _rot_z(th),
                       (vx, vy, 0.0), np.array([0.0, 0.0, yaw_rate]))

    def command(self, u, period):
        self._command_rate(u, period)

    def before_substep(self, h):
        self.delta = min(max(self.delta + self.rate * h, -self.delta_max), self.delta_max)
        self.delta_target = self.delta
        super().before_substep(h)

    def measure(self):
        x = super().measure()
        (ql, _, _, _), (qr, _, _, _) = pb.getJointStates(self.body, list(self.KNUCKLE), physicsClientId=self.cid)
        return np.append(x, self.hw.bicycle_angle(ql, qr, self.l_f + self.l_r))


_ROBOTS = {"unicycle": _TurtleBot, "quadrotor": _Crazyflie, "bicycle": _Car, "bicycle-steer": _CarSteer}


def _obstacle_shape(cid: int, ob: Obstacle) -> tuple[int, tuple, tuple[float, float, float, float]]:
    """Collision shape, centre offset (the planar shapes' height) and orientation of an obstacle."""
    quat = (0.0, 0.0, 0.0, 1.0)
    if ob.dim == 2:
        if ob.kind == "circle":
            s = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=float(ob.radius), height=1.0, physicsClientId=cid)
            return s, (0.5,), quat
        pts = _elliptic_prism(float(ob.axes[0]), float(ob.axes[1]), 0.5)
        return pb.createCollisionShape(pb.GEOM_MESH, vertices=pts, physicsClientId=cid), (0.5,), quat
    if ob.kind == "sphere":
        return pb.createCollisionShape(pb.GEOM_SPHERE, radius=float(ob.radius), physicsClientId=cid), (), quat
    if ob.kind == "ellipsoid":
        pts = _ellipsoid_hull(*(float(a) for a in ob.axes))
        return pb.createCollisionShape(pb.GEOM_MESH, vertices=pts, physicsClientId=cid), (), quat
    height = float(ob.height) if math.isfinite(ob.height) else 200.0
    s = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=float(ob.radius), height=height, physicsClientId=cid)
    return s, (), _quat_z_to(np.asarray(ob.axis, dtype=float))


@register_plant("pybullet")
class PybulletPlant(EnginePlant):
    """The robot and the scripted obstacles in PyBullet (``DIRECT`` mode; see the module docstring).

    Parameters
    ----------
    model : Model
        The filter's model: ``"unicycle"`` (TurtleBot3 Burger), ``"bicycle"`` or
        ``"bicycle-steer"`` (1/10 car), ``"quadrotor"`` (Crazyflie 2.x).  Its
        parameters set the robot's geometry, mass, inertia, mixer and limits.
    dt : float, optional
        The scenario's integration step: the physics step is ``min(dt, default)``
        (defaults in :data:`SUPPORTED_MODELS`) unless ``timestep`` is given.
    timestep : float, optional
        Physics step, s; each control period ``T_c`` takes ``N = ceil(T_c / timestep)``
        steps of ``T_c / N``.
    solver_iterations : int
        Bullet's constraint-solver iterations per step.  Default 20 (Bullet's
        own is 50): the iterations are most of a step's cost, and 20 and 50
        give the same mismatch report to 0.02 mm and 1.3 mm/s at the p95
        (docs/physics.md).
    **hardware
        Overrides of the hardware dataclass fields, as for the MuJoCo plant.
    """

    robots = _ROBOTS
    default_timesteps = SUPPORTED_MODELS
    supported_what = "PyBullet robot"

    def __init__(self, model: Model, dt: float | None = None, *, timestep: float | None = None,
                 solver_iterations: int = 20, **hardware: Any) -> None:
        super().__init__(model, dt, timestep, hardware)
        self.cid: int | None = None
        self.solver_iterations = integer_at_least(solver_iterations, 1, "pybullet plant solver_iterations")
        self._h = -1.0

    def __del__(self) -> None:
        self.close()

    def close(self) -> None:
        """Disconnect the plant's physics server (also done when the plant is garbage collected)."""
        cid, self.cid = getattr(self, "cid", None), None
        if cid is not None:
            try:
                pb.disconnect(physicsClientId=cid)
            except Exception:  # pragma: no cover - the server is gone already (interpreter shutdown)
                pass

    # ------------------------------------------------------------------ scene
    def _build(self, obs: list[Obstacle]) -> None:
        self.close()
        cid = pb.connect(pb.DIRECT)
        self.cid = cid
        pb.setPhysicsEngineParameter(deterministicOverlappingPairs=1, numSolverIterations=self.solver_iterations,
                                     physicsClientId=cid)
        g = float(getattr(self.model.params, "g", 9.81))
        pb.setGravity(0.0, 0.0, -g, physicsClientId=cid)
        self._h = -1.0
        self.robot.build(cid)
        self._obstacle_ids: list[int] = []
        self._obstacle_of: dict[int, int] = {}
        self._offset: list[tuple] = []
        self._quat: list[tuple] = []
        for k, ob in enumerate(obs):
            shape, off, quat = _obstacle_shape(cid, ob)
            body = pb.createMultiBody(0.0, shape, physicsClientId=cid)
            pb.changeDynamics(body, -1, lateralFriction=1.0, physicsClientId=cid)  # MuJoCo's default friction
            pb.setCollisionFilterGroupMask(body, -1, _SHELL, _SHELL, physicsClientId=cid)
            self._obstacle_ids.append(body)
            self._obstacle_of[body] = k
            self._offset.append(off)
            self._quat.append(quat)

    def _built(self) -> bool:
        return self.cid is not None

    def _start(self, x: np.ndarray, u0: np.ndarray | None) -> np.ndarray:
        self.robot.set_state(x, u0)
        self._place_obstacles(0.0)
        return self.robot.measure()

    def _place_obstacles(self, t: float) -> None:
        c = self._obstacle_centres(t)
        cid = self.cid
        for k, body in enumerate(self._obstacle_ids):
            pos = (float(c[k, 0]), float(c[k, 1])) + self._offset[k] if self.model.dim == 2 else \
                tuple(float(a) for a in c[k])
            pb.resetBasePositionAndOrientation(body, pos, self._quat[k], physicsClientId=cid)

    # ------------------------------------------------------------------- step
    def step(self, u: Any, period: float) -> None:
        ua, T, n = self._begin_step(u, period)
        h = T / n
        cid = self.cid
        if h != self._h:
            pb.setTimeStep(h, physicsClientId=cid)
            self._h = h
        self.robot.command(ua, T)
        t0 = self.time
        near = self._near_obstacles(T)
        moving = self._moving
        robot, body = self.robot, self.robot.body
        for k in range(n):
            t = t0 + k * h
            if moving:
                self._place_obstacles(t)
            robot.before_substep(h)
            pb.stepSimulation(physicsClientId=cid)
            if near:
                self._scan_contacts(t, body)
        self.physics_steps += n
        self.time = t0 + T
        self._place_obstacles(self.time)
        self._x = self.robot.measure()
        if self.diverged is None and not np.all(np.isfinite(self._x)):
            self.diverged = f"PyBullet diverged (non-finite state) during the period starting at t = {t0:.4f} s"

    def _scan_contacts(self, t: float, body: int) -> None:
        seen: set[int] = set()
        for c in pb.getContactPoints(bodyA=body, linkIndexA=-1, physicsClientId=self.cid):
            k = self._obstacle_of.get(int(c[2]))
            if k is None or k in seen or c[8] > 0.0:  # Bullet keeps manifold points just outside contact too
                continue
            seen.add(k)
            self._add_contact(t, k, -float(c[8]))


def physics_steps_per_second(model_name: str, periods: int = 200) -> float:
    """Physics steps per wall-clock second of the PyBullet plant of a model (:func:`~c3bf.sim.plants.speed.physics_rate`)."""
    return physics_rate("pybullet", model_name, periods)["steps_per_second"]
