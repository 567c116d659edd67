"""MJCF scenes written by the project: the robots and the scripted obstacles (no asset downloads).

Every scene has the same collision layers:

* bit 1: the floor and the parts that touch it (wheels, caster);
* bit 2: the robot's *footprint shell* and the obstacles.  The shell is the
  disc/sphere the filter protects (radius ``w/2`` about the reference point
  ``p_v``, massless), so an engine contact between the shell and an obstacle
  means exactly that the protected disc entered the true obstacle shape, and
  the contacts can be cross-checked with :meth:`c3bf.Obstacle.clearance`.

Obstacles are mocap bodies (moved by the plant along ``c(t) = c_0 + c_dot t``),
one geom each: a circle is a vertical cylinder of the circle's radius, an
ellipse a tall ellipsoid (vertical semi-axis 1 m, centred at the shell's
height, so its cross-section there is the ellipse to 0.3 %), spheres,
ellipsoids and cylinders are themselves (an unbounded cylinder is 200 m long).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from c3bf.geometry import Obstacle

__all__ = ["TurtleBot3Burger", "Crazyflie2", "Car1_10", "PointMassPuck", "obstacle_bodies", "contact_sensors", "ROBOT_BODY",
           "SHELL_GEOM", "DEFAULT_TIMESTEP"]

ROBOT_BODY = "robot"
SHELL_GEOM = "footprint_shell"
#: height of the centre of a planar robot's shell above the floor, m
PLANAR_SHELL_Z = 0.10
_SHELL_HALF_HEIGHT = 0.08
#: models with a physics scene (MuJoCo and PyBullet), and the default physics step of each, s
DEFAULT_TIMESTEP = {"unicycle": 0.002, "quadrotor": 0.001, "bicycle": 0.002, "bicycle-steer": 0.002,
                    "point2d": 0.002, "point3d": 0.002}


def _f(v: float) -> str:
    return repr(float(v))


def _vec(v) -> str:
    return " ".join(_f(a) for a in v)


def quat_z_to(axis: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) rotating +z onto the unit vector ``axis``."""
    z = np.array([0.0, 0.0, 1.0])
    c = float(z @ axis)
    if c < -1.0 + 1e-12:
        return (0.0, 1.0, 0.0, 0.0)
    cr = np.cross(z, axis)
    w = 1.0 + c
    q = np.array([w, cr[0], cr[1], cr[2]])
    q /= np.linalg.norm(q)
    return tuple(float(a) for a in q)


def _scene(name: str, timestep: float, gravity_z: float, floor: str | None, robot_z: float, robot: str,
           actuators: str, obstacles: list[Obstacle], compiler: str = "", tendon: str = "") -> str:
    """The MJCF document every scene shares: options, floor, the robot's body, the obstacles and their sensors.

    ``floor`` is ``None`` (no floor), ``"contact"`` (the wheels' floor, bit 1)
    or ``"drawn"`` (seen, touching nothing); ``robot`` is the inside of the
    robot's body at height ``robot_z`` (m), ``gravity_z`` the gravity's z
    component (m/s^2).
    """
    layers = {"contact": "1", "drawn": "0"}
    floor_geom = "" if floor is None else (
        f'<geom name="floor" type="plane" size="0 0 0.05" contype="{layers[floor]}" '
        f'conaffinity="{layers[floor]}" rgba="0.8 0.8 0.8 1"/>')
    return f"""<mujoco model="{name}">
  {compiler}
  <option timestep="{_f(timestep)}" integrator="implicitfast" gravity="0 0 {_f(gravity_z)}"/>
  <worldbody>
    {floor_geom}
    <body name="{ROBOT_BODY}" pos="0 0 {_f(robot_z)}">
      {robot}
    </body>
    {obstacle_bodies(obstacles)}
  </worldbody>
  {tendon}
  <actuator>{actuators}</actuator>
  {contact_sensors(len(obstacles))}
</mujoco>
"""


def obstacle_bodies(obstacles: list[Obstacle]) -> str:
    """``<body mocap="true">`` elements of the scripted obstacles at ``t = 0`` (names ``obstacle{k}``)."""
    out = []
    for k, ob in enumerate(obstacles):
        c = ob.center
        quat = "1 0 0 0"
        if ob.dim == 2:
            if ob.kind == "circle":
                geom = f'type="cylinder" size="{_f(ob.radius)} 0.5"'
                pos = (c[0], c[1], 0.5)
            else:
                geom = f'type="ellipsoid" size="{_f(ob.axes[0])} {_f(ob.axes[1])} 1.0"'
                pos = (c[0], c[1], PLANAR_SHELL_Z)
        else:
            pos = tuple(c)
            if ob.kind == "sphere":
                geom = f'type="sphere" size="{_f(ob.radius)}"'
            elif ob.kind == "ellipsoid":
                geom = f'type="ellipsoid" size="{_vec(ob.axes)}"'
            else:
                half = 0.5 * ob.height if math.isfinite(ob.height) else 100.0
                geom = f'type="cylinder" size="{_f(ob.radius)} {_f(half)}"'
                quat = _vec(quat_z_to(ob.axis))
        out.append(
            f'<body name="obstacle{k}" mocap="true" pos="{_vec(pos)}" quat="{quat}">'
            f'<geom name="obstacle{k}" {geom} contype="2" conaffinity="2" rgba="0.85 0.3 0.2 0.6"/></body>'
        )
    return "\n    ".join(out)


def contact_sensors(count: int) -> str:
    """``<sensor>`` with one contact sensor per obstacle: ``found`` and the least ``dist`` of shell-obstacle contacts.

    Obstacle ``k`` owns ``sensordata[2k : 2k + 2]``; all of it is zero while no
    obstacle touches the shell, so the plant checks a whole physics step with one
    ``sensordata.any()`` instead of scanning the contact list in Python.
    """
    if count == 0:
        return ""
    rows = "".join(f'<contact name="touch{k}" geom1="{SHELL_GEOM}" geom2="obstacle{k}" data="found dist" '
                   f'reduce="mindist" num="1"/>' for k in range(count))
    return f"<sensor>{rows}</sensor>"


@dataclass(frozen=True)
class TurtleBot3Burger:
    """A TurtleBot3 Burger-like differential drive (numbers and sources below).

    Geometry and mass, from ROBOTIS's ``turtlebot3_description`` (URDF
    ``turtlebot3_burger``) and the Burger specification sheet:

    * wheel radius 0.033 m, width 0.018 m, track 0.160 m (wheels at ``y = +-0.08``);
    * chassis (``base_link``) 0.82573504 kg, principal moments
      ``(2.2124416e-3, 2.1193702e-3, 2.0064271e-3)`` kg m^2, centre of mass taken
      at the chassis box centre, 0.032 m behind the axle and 0.070 m above the floor;
    * each wheel 2.8498940e-2 kg, moments ``(1.1175580e-5, 2.0712558e-5,
      1.1192413e-5)`` kg m^2 (spin axis second); total 0.883 kg (the spec sheet's
      1 kg includes what the URDF leaves out);
    * a ball caster 0.081 m behind the axle (frictionless point contact);
    * drive: two Dynamixel XL430-W250 servos, stall torque 1.4 N m at 11.1 V
      (ROBOTIS e-manual), so the wheel torque is limited to +-1.4 N m;
    * ``cmd_vel`` limits of the Burger's firmware: 0.22 m/s, 2.84 rad/s (the
      unicycle model's ``v_max``, ``omega_max``).

    Assumed (not published): the servo's velocity loop is a velocity actuator
    ``tau = k_v (w_cmd - w)`` with ``k_v = 0.05`` N m s/rad (about a 10 ms time
    constant on this robot), tyre friction 1.0.

    The chassis frame is the axle midpoint at wheel height, so the model's
    ``(x, y)`` is the frame's position.  The footprint shell (see the module
    docstring) is a cylinder of the robot radius centred ``l`` ahead of the
    axle, on the filter's reference point; the real Burger's body centre is
    behind its axle, the shell follows the filter's disc instead.
    """

    wheel_radius: float = 0.033
    wheel_width: float = 0.018
    track: float = 0.160
    chassis_mass: float = 0.82573504
    chassis_inertia: tuple[float, float, float] = (2.2124416e-3, 2.1193702e-3, 2.0064271e-3)
    chassis_com: tuple[float, float, float] = (-0.032, 0.0, 0.070 - 0.033)
    wheel_mass: float = 2.8498940e-2
    wheel_inertia: tuple[float, float, float] = (1.1175580e-5, 2.0712558e-5, 1.1192413e-5)
    caster_x: float = -0.081
    caster_radius: float = 0.005
    torque_limit: float = 1.4
    kv: float = 0.05
    friction: float = 1.0

    def wheel_speeds(self, v: float, omega: float) -> tuple[float, float]:
        """Wheel-speed commands ``w_{L,R} = (v -+ omega b / 2) / r_w`` (rad/s) of a ``cmd_vel`` ``(v, omega)``."""
        hb = 0.5 * self.track
        return (v - omega * hb) / self.wheel_radius, (v + omega * hb) / self.wheel_radius

    def mjcf(self, l: float, radius: float, obstacles: list[Obstacle], timestep: float) -> str:
        """The MJCF of the robot on a floor with the obstacles; ``l`` and ``radius`` place the shell."""
        r = self.wheel_radius
        half_track = 0.5 * self.track
        shell_r = max(radius, 1e-4)
        wheels = []
        for side, y in (("left", half_track), ("right", -half_track)):
            wheels.append(
                f'<body name="wheel_{side}" pos="0 {_f(y)} 0">'
                f'<joint name="wheel_{side}" type="hinge" axis="0 1 0"/>'
                f'<inertial pos="0 0 0" mass="{_f(self.wheel_mass)}" diaginertia="{_vec(self.wheel_inertia)}"/>'
                f'<geom type="cylinder" size="{_f(r)} {_f(0.5 * self.wheel_width)}" euler="90 0 0" '
                f'contype="1" conaffinity="1" friction="{_f(self.friction)} 0.005 0.0001" rgba="0.2 0.2 0.2 1"/>'
                "</body>"
            )
        acts = "".join(
            f'<velocity name="wheel_{side}" joint="wheel_{side}" kv="{_f(self.kv)}" forcelimited="true" '
            f'forcerange="{_f(-self.torque_limit)} {_f(self.torque_limit)}"/>'
            for side in ("left", "right")
        )
        robot = f"""<freejoint name="base"/>
      <inertial pos="{_vec(self.chassis_com)}" mass="{_f(self.chassis_mass)}"
                diaginertia="{_vec(self.chassis_inertia)}"/>
      <geom name="caster" type="sphere" size="{_f(self.caster_radius)}"
            pos="{_f(self.caster_x)} 0 {_f(self.caster_radius - r)}"
            contype="1" conaffinity="1" condim="1" priority="1" mass="0"/>
      <geom name="{SHELL_GEOM}" type="cylinder" size="{_f(shell_r)} {_f(_SHELL_HALF_HEIGHT)}"
            pos="{_f(l)} 0 {_f(PLANAR_SHELL_Z - r)}" contype="2" conaffinity="2" mass="0" rgba="0.2 0.4 0.9 0.4"/>
      {"".join(wheels)}"""
        return _scene("c3bf_turtlebot3_burger", timestep, -9.81, "contact", r, robot, acts, obstacles)


@dataclass(frozen=True)
class Crazyflie2:
    """A Crazyflie 2.x: rigid body, four rotors, first-order motors, rotor drag.

    From the quadrotor model's parameters (Crazyflie 2.1, the cf2x description
    of gym-pybullet-drones, notes section 7): mass 0.027 kg, arm 0.0397 m,
    ``(Ixx, Iyy, Izz) = (1.4e-5, 1.4e-5, 2.17e-5)`` kg m^2, ``k_f = 3.16e-10`` N/RPM^2,
    ``k_m = 7.94e-12`` N m/RPM^2, so the yaw torque per newton of thrust
    ``c_tau = k_m / k_f``; rotor places and spin directions follow the model's
    mixer (``x`` layout by default).  Rotor ``i`` is a site actuator pushing
    ``f_i`` along the body z axis and twisting ``M[2, i] f_i`` about it.

    Motor: ``f_dot = (f_cmd - f) / tau_m`` (MuJoCo ``filterexact`` dynamics);
    ``tau_m = 0.01`` s is an assumption (the notes give no motor figure; the
    filter's reference controller loses the long quadrotor scenario from about
    0.03 s, see docs/physics.md).  Drag (the cf2x description's rotor-drag model): ``F_body = -diag(k_xy, k_xy, k_z)
    (sum_i Omega_i) v_body`` with ``Omega_i = (2 pi / 60) sqrt(f_i / k_f)`` rad/s,
    ``k_xy = 9.1785e-7``, ``k_z = 10.311e-7`` N s/m per rad/s.

    The footprint shell is a sphere of the robot radius at ``l`` along the
    body z axis (the filter's reference point ``p_v = p + l R e_3``).
    """

    kf: float = 3.16e-10
    motor_tau: float = 0.01
    drag_xy: float = 9.1785e-7
    drag_z: float = 10.311e-7

    def mjcf(self, mass: float, inertia, mixer: np.ndarray, fmax: float, g: float,
             l: float, radius: float, obstacles: list[Obstacle], timestep: float) -> str:
        """The MJCF of the quadrotor with the obstacles (no floor contacts: the floor is drawn only)."""
        sites, acts = [], []
        for i in range(4):
            x_i, y_i = -float(mixer[1, i]), float(mixer[0, i])  # tau_x = y f, tau_y = -x f
            sites.append(f'<site name="rotor{i + 1}" pos="{_f(x_i)} {_f(y_i)} 0" size="0.01"/>')
            acts.append(
                f'<general name="rotor{i + 1}" site="rotor{i + 1}" dyntype="filterexact" '
                f'dynprm="{_f(self.motor_tau)}" gaintype="fixed" gainprm="1" biastype="none" '
                f'ctrllimited="true" ctrlrange="0 {_f(fmax)}" actlimited="false" '
                f'gear="0 0 1 0 0 {_f(mixer[2, i])}"/>'
            )
        robot = f"""<freejoint name="base"/>
      <inertial pos="0 0 0" mass="{_f(mass)}" diaginertia="{_vec(inertia)}"/>
      <geom name="frame" type="box" size="0.03 0.03 0.005" contype="0" conaffinity="0" mass="0" rgba="0.1 0.1 0.1 1"/>
      <geom name="{SHELL_GEOM}" type="sphere" size="{_f(max(radius, 1e-4))}" pos="0 0 {_f(l)}"
            contype="2" conaffinity="2" mass="0" rgba="0.2 0.4 0.9 0.3"/>
      {"".join(sites)}"""
        return _scene("c3bf_crazyflie2", timestep, -g, "drawn", 1.0, robot, "".join(acts), obstacles)


@dataclass(frozen=True)
class Car1_10:
    """A 1/10-scale car (the paper's Stoch-Jeep analogue): Ackermann steering, rear drive, tyres.

    Geometry from the bicycle model (``l_f``, ``l_r``: the axles are ``l_f``
    ahead of and ``l_r`` behind the centre of mass; ``delta_max``).  Assumed
    1/10-scale figures (an F1TENTH-class car, not a published data sheet):
    chassis 3.0 kg as a 0.45 x 0.19 x 0.08 m box, four 0.1 kg wheels of radius
    0.05 m and width 0.04 m, track 0.20 m, tyre friction 1.0.

    * Steering: the bicycle's front angle ``delta`` is split into the
      Ackermann angles ``tan(delta_{L,R}) = L tan(delta) / (L -+ (b/2) tan(delta))``
      (wheelbase ``L = l_f + l_r``, track ``b``), held by two position servos
      (``kp = 20`` N m/rad); the commanded ``delta`` follows its target at most
      ``steer_rate = 6`` rad/s (a hobby servo's 0.17 s per 60 degrees).
    * Drive: the rear wheels are driven with equal torques (an open
      differential) ``tau = clip(k_drive (v_c - r_w w_rear), +-tau_max)`` with
      ``k_drive = 2`` N m s/m and ``tau_max = 0.6`` N m (enough for 5 m/s^2),
      ``w_rear`` the mean rear-wheel speed.  In MJCF: a velocity actuator on a
      fixed tendon ``(q_L + q_R) / 2``; the servos are integrator-dynamics
      actuators whose activation is the set-point (MuJoCo integrates both with
      the rest of the step, no Python in the physics loop).
    """

    chassis_mass: float = 3.0
    chassis_size: tuple[float, float, float] = (0.45, 0.19, 0.08)
    wheel_mass: float = 0.1
    wheel_radius: float = 0.05
    wheel_width: float = 0.04
    track: float = 0.20
    friction: float = 1.0
    steer_kp: float = 20.0
    steer_rate: float = 6.0
    k_drive: float = 2.0
    tau_max: float = 0.6
    v_limit: float = 3.0
    #: height of the chassis' centre of mass above the wheel axles, m
    com_height: float = 0.02
    #: each steering knuckle: mass (kg), principal moment (kg m^2), joint damping (N m s/rad), armature
    knuckle_mass: float = 0.02
    knuckle_inertia: float = 1e-5
    steer_damping: float = 0.2
    steer_armature: float = 0.001

    def ackermann(self, delta: float, wheelbase: float) -> tuple[float, float]:
        """Left and right wheel angles ``tan(delta_{L,R}) = L tan(delta) / (L -+ (b/2) tan(delta))``, rad."""
        hb = 0.5 * self.track
        t = math.tan(delta)
        return math.atan2(wheelbase * t, wheelbase - hb * t), math.atan2(wheelbase * t, wheelbase + hb * t)

    def bicycle_angle(self, delta_left: float, delta_right: float, wheelbase: float) -> float:
        """The bicycle angle of two front-wheel angles: the Ackermann split inverted and averaged, rad."""
        hb = 0.5 * self.track
        tl, tr = math.tan(delta_left), math.tan(delta_right)
        return 0.5 * (math.atan2(wheelbase * tl, wheelbase + hb * tl) + math.atan2(wheelbase * tr, wheelbase - hb * tr))

    def chassis_inertia(self) -> tuple[float, float, float]:
        """Principal moments of the chassis box, kg m^2."""
        sx, sy, sz = self.chassis_size
        m = self.chassis_mass
        return (m / 12 * (sy * sy + sz * sz), m / 12 * (sx * sx + sz * sz), m / 12 * (sx * sx + sy * sy))

    def wheel_inertia(self) -> tuple[float, float, float]:
        """Principal moments of a wheel (solid cylinder, spin axis second), kg m^2."""
        r, mw = self.wheel_radius, self.wheel_mass
        i_across = mw * (3 * r * r + self.wheel_width ** 2) / 12  # about a diameter
        return (i_across, mw * r * r / 2, i_across)

    def mjcf(self, l_f: float, l_r: float, delta_max: float, radius: float, obstacles: list[Obstacle],
             timestep: float) -> str:
        """The MJCF of the car on a floor with the obstacles."""
        r, hw = self.wheel_radius, 0.5 * self.wheel_width
        sx, sy, sz = self.chassis_size
        m = self.chassis_mass
        inertia = self.chassis_inertia()
        mw = self.wheel_mass
        wi = self.wheel_inertia()

        def wheel(name: str) -> str:
            return (f'<joint name="{name}" type="hinge" axis="0 1 0"/>'
                    f'<inertial pos="0 0 0" mass="{_f(mw)}" diaginertia="{_vec(wi)}"/>'
                    f'<geom type="cylinder" size="{_f(r)} {_f(hw)}" euler="90 0 0" contype="1" conaffinity="1" '
                    f'friction="{_f(self.friction)} 0.005 0.0001" rgba="0.15 0.15 0.15 1"/>')

        hb = 0.5 * self.track
        lim = _f(math.degrees(1.5 * delta_max))
        parts = []
        for side, y in (("left", hb), ("right", -hb)):
            parts.append(f'<body name="rear_{side}" pos="{_f(-l_r)} {_f(y)} 0">{wheel("rear_" + side)}</body>')
            parts.append(
                f'<body name="knuckle_{side}" pos="{_f(l_f)} {_f(y)} 0">'
                f'<joint name="steer_{side}" type="hinge" axis="0 0 1" range="-{lim} {lim}" limited="true" '
                f'damping="{_f(self.steer_damping)}" armature="{_f(self.steer_armature)}"/>'
                f'<inertial pos="0 0 0" mass="{_f(self.knuckle_mass)}" diaginertia="{_vec([self.knuckle_inertia] * 3)}"/>'
                f'<body name="front_{side}">{wheel("front_" + side)}</body></body>'
            )
        # steering servos: the set-point is the actuator's activation, moved by the plant at <= steer_rate
        # (ctrl = its rate, integrator dynamics), the torque kp (set-point - angle) (biasprm)
        acts = "".join(
            f'<general name="steer_{side}" joint="steer_{side}" dyntype="integrator" actearly="true" '
            f'actlimited="true" actrange="{_f(-1.5 * delta_max)} {_f(1.5 * delta_max)}" gaintype="fixed" gainprm="{_f(self.steer_kp)}" '
            f'biastype="affine" biasprm="0 {_f(-self.steer_kp)} 0"/>'
            for side in ("left", "right")
        )
        # rear drive: one velocity actuator on the mean rear-wheel speed (a fixed tendon of coefficients 1/2),
        # so both wheels get the same torque tau = F / 2 = k_drive r_w (v_c / r_w - w_rear) (an open differential)
        acts += (f'<velocity name="drive" tendon="rear_drive" kv="{_f(2.0 * self.k_drive * r)}" forcelimited="true" '
                 f'forcerange="{_f(-2.0 * self.tau_max)} {_f(2.0 * self.tau_max)}"/>')
        tendon = ('<tendon><fixed name="rear_drive"><joint joint="rear_left" coef="0.5"/>'
                  '<joint joint="rear_right" coef="0.5"/></fixed></tendon>')
        robot = f"""<freejoint name="base"/>
      <inertial pos="0 0 {_f(self.com_height)}" mass="{_f(m)}" diaginertia="{_vec(inertia)}"/>
      <geom name="chassis" type="box" size="{_f(sx / 2)} {_f(sy / 2)} {_f(sz / 2)}" pos="0 0 0.03"
            contype="0" conaffinity="0" mass="0" rgba="0.7 0.1 0.1 1"/>
      <geom name="{SHELL_GEOM}" type="cylinder" size="{_f(max(radius, 1e-4))} {_f(_SHELL_HALF_HEIGHT)}"
            pos="0 0 {_f(PLANAR_SHELL_Z - r)}" contype="2" conaffinity="2" mass="0" rgba="0.2 0.4 0.9 0.3"/>
      {"".join(parts)}"""
        return _scene("c3bf_car_1_10", timestep, -9.81, "contact", r, robot, acts, obstacles,
                      compiler='<compiler angle="degree"/>', tendon=tendon)


@dataclass(frozen=True)
class PointMassPuck:
    """The point-mass models' robot: a rigid puck (2D) or ball (3D) pushed by a force along each axis.

    The double integrator has no hardware; this is the nearest rigid body: a
    body of ``mass`` (1 kg, assumed: only the response to a contact depends on
    it) on one slide joint per axis, no gravity, no floor, one motor per axis
    whose force is ``mass * u_i`` (``u`` clipped to the model's ``+-a_max``).
    Its shape is the footprint shell itself (a cylinder of the model's radius in
    2D, a sphere in 3D), so the obstacles push it on contact.
    """

    mass: float = 1.0

    def mjcf(self, dim: int, radius: float, a_max: float, obstacles: list[Obstacle], timestep: float) -> str:
        """The MJCF of the puck with the obstacles."""
        axes = ("x", "y", "z")[:dim]
        joints = "".join(
            f'<joint name="{a}" type="slide" axis="{_vec(np.eye(3)[i])}"/>' for i, a in enumerate(axes)
        )
        shell = (f'type="cylinder" size="{_f(max(radius, 1e-4))} {_f(_SHELL_HALF_HEIGHT)}"' if dim == 2 else
                 f'type="sphere" size="{_f(max(radius, 1e-4))}"')
        z = PLANAR_SHELL_Z if dim == 2 else 0.0
        acts = "".join(
            f'<motor name="{a}" joint="{a}" gear="{_f(self.mass)}" ctrllimited="true" '
            f'ctrlrange="{_f(-a_max)} {_f(a_max)}"/>' for a in axes
        )
        robot = f"""{joints}
      <inertial pos="0 0 0" mass="{_f(self.mass)}" diaginertia="1e-3 1e-3 1e-3"/>
      <geom name="{SHELL_GEOM}" {shell} contype="2" conaffinity="2" rgba="0.2 0.4 0.9 0.5"/>"""
        return _scene(f"c3bf_point_mass_{dim}d", timestep, 0.0, None, z, robot, acts, obstacles)
