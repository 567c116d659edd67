"""The engine-independent half of the physics plants' robots (MuJoCo and PyBullet share it).

Each engine's robot class (``_TurtleBot``, ``_Crazyflie``, ``_Car``,
``_CarSteer`` in :mod:`c3bf.sim.plants.mujoco` and
:mod:`c3bf.sim.plants.pybullet`) builds its bodies and talks to its engine; the
classes here hold what is the same on both engines: the hardware dataclass, the
command mapping of the filter's input to set-points (the firmware's ``cmd_vel``
integration, the car's speed command and steering target) and the conversion of
a measured pose and twist into the filter model's state.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from c3bf._math import wrap_angle
from c3bf.models.base import Model
from c3bf.sim.plants.scenes import Car1_10, Crazyflie2, TurtleBot3Burger

__all__ = ["RobotLogic", "DiffDriveLogic", "QuadrotorLogic", "CarLogic", "CarSteerLogic"]


def _clip(value: float, limit: float) -> float:
    return min(max(value, -limit), limit)


class RobotLogic:
    """Base of the engine robots: the filter model and the unwrapped yaw of the last measurement."""

    #: whether the engine's ``before_substep`` does anything (else a period far from obstacles may be one call)
    per_substep = False

    def __init__(self, model: Model, options: dict) -> None:
        self.model = model
        self._yaw = 0.0

    def _unwrap_yaw(self, yaw: float) -> float:
        """The yaw continuous with the previous measurement, ``psi_j = psi_{j-1} + wrap(yaw - psi_{j-1})``."""
        self._yaw = self._yaw + float(wrap_angle(yaw - self._yaw))
        return self._yaw


class DiffDriveLogic(RobotLogic):
    """The TurtleBot3 Burger's ``cmd_vel`` firmware and its unicycle state ``[x, y, theta, v, omega]``."""

    def __init__(self, model: Model, options: dict) -> None:
        super().__init__(model, options)
        self.hw = TurtleBot3Burger(**options)
        p = model.params
        self.l, self.radius = float(p.l), float(model.default_radius)
        self.v_max, self.omega_max = float(p.v_max), float(p.omega_max)
        self.v_cmd = self.w_cmd = 0.0

    def _reset_cmd_vel(self, v: float, w: float, theta: float) -> tuple[float, float]:
        """Start the commands at the state's speeds; returns the wheel speeds ``w_{L,R}`` (rad/s)."""
        self.v_cmd, self.w_cmd = v, w
        self._yaw = theta
        return self.hw.wheel_speeds(v, w)

    def _integrate_cmd_vel(self, u: np.ndarray, period: float) -> tuple[float, float]:
        """``v_c <- clip(v_c + a T_c, +-v_max)``, ``omega_c <- clip(omega_c + alpha T_c, +-omega_max)``.

        Returns the wheel-speed commands ``w_{L,R} = (v_c -+ omega_c b / 2) / r_w`` (rad/s).
        """
        a, alpha = float(u[0]), float(u[1])
        self.v_cmd = _clip(self.v_cmd + a * period, self.v_max)
        self.w_cmd = _clip(self.w_cmd + alpha * period, self.omega_max)
        return self.hw.wheel_speeds(self.v_cmd, self.w_cmd)

    def _state(self, x: float, y: float, R: np.ndarray, vx: float, vy: float, yaw_rate: float) -> np.ndarray:
        """``[x, y, theta, v, omega]`` with the forward speed ``v = <v_frame, (cos theta, sin theta)>``."""
        yaw = self._unwrap_yaw(math.atan2(R[1, 0], R[0, 0]))
        v = vx * math.cos(yaw) + vy * math.sin(yaw)
        return np.array([x, y, yaw, v, yaw_rate])


class QuadrotorLogic(RobotLogic):
    """The Crazyflie 2.x: thrust limits, start thrusts, rotor drag and the state ``[p, p_dot, phi, theta, psi, omega]``."""

    per_substep = True

    def __init__(self, model: Model, options: dict) -> None:
        super().__init__(model, options)
        self.hw = Crazyflie2(**options)
        self.fmax = float(model.u_max[0])
        self.hover = float(model.hover_thrust)
        self._k = np.array([self.hw.drag_xy, self.hw.drag_xy, self.hw.drag_z])

    def _start_thrusts(self, u0: np.ndarray | None, psi: float) -> np.ndarray:
        """Motor thrusts at reset: hover, or ``u0`` clipped to ``[0, f_max]``; the yaw starts at ``psi``."""
        self._yaw = psi
        return np.full(4, self.hover) if u0 is None else np.clip(u0, 0.0, self.fmax)

    def _drag(self, f: np.ndarray, v_body: np.ndarray) -> np.ndarray:
        """Rotor drag in the body frame, ``F = -diag(k_xy, k_xy, k_z) (sum_i Omega_i) v_body``.

        ``Omega_i = (2 pi / 60) sqrt(f_i / k_f)`` rad/s for the thrusts ``f >= 0`` (N).
        """
        omega_sum = (2.0 * math.pi / 60.0) * float(np.sqrt(f / self.hw.kf).sum())
        return -self._k * omega_sum * v_body

    def _state(self, p: Sequence[float], v: Sequence[float], R: np.ndarray, omega_body: Sequence[float]) -> np.ndarray:
        """The 12-state: position, world velocity, ZYX Euler angles of ``R`` (yaw unwrapped), body rates."""
        phi = math.atan2(R[2, 1], R[2, 2])
        theta = math.asin(min(1.0, max(-1.0, -R[2, 0])))
        psi = self._unwrap_yaw(math.atan2(R[1, 0], R[0, 0]))
        x = np.empty(12)
        x[0:3] = p
        x[3:6] = v
        x[6:9] = (phi, theta, psi)
        x[9:12] = omega_body
        return x


class CarLogic(RobotLogic):
    """The 1/10 car: speed command, steering target from the slip angle, state ``[x, y, theta, v]``."""

    def __init__(self, model: Model, options: dict) -> None:
        super().__init__(model, options)
        self.hw = Car1_10(**options)
        p = model.params
        self.l_f, self.l_r, self.delta_max = float(p.l_f), float(p.l_r), float(p.delta_max)
        self.v_cmd = 0.0
        self.delta = self.delta_target = 0.0

    def _reset_commands(self, v: float, theta: float) -> None:
        """Speed command at the state's speed, steering straight, yaw at ``theta``."""
        self.v_cmd, self.delta, self.delta_target = v, 0.0, 0.0
        self._yaw = theta

    def _command_speed(self, a: float, period: float) -> None:
        """``v_c <- clip(v_c + a T_c, +-v_limit)``."""
        lim = self.hw.v_limit
        self.v_cmd = _clip(self.v_cmd + a * period, lim)

    def _command_slip(self, u: np.ndarray, period: float) -> None:
        """The bicycle input ``(a, beta)``: the speed command and ``delta* = clip(atan(L tan(beta) / l_r), +-delta_max)``."""
        a, beta = float(u[0]), float(u[1])
        self._command_speed(a, period)
        delta = float(self.model.slip_to_steering(beta))
        self.delta_target = _clip(delta, self.delta_max)

    def _state(self, x: float, y: float, R: np.ndarray, vx: float, vy: float) -> np.ndarray:
        """``[x, y, theta, v]``: CoM position, unwrapped yaw, CoM speed signed by its forward component."""
        yaw = self._unwrap_yaw(math.atan2(R[1, 0], R[0, 0]))
        speed = math.hypot(vx, vy)
        forward = vx * math.cos(yaw) + vy * math.sin(yaw)
        return np.array([x, y, yaw, speed if forward >= 0 else -speed])


class CarSteerLogic(CarLogic):
    """The car for ``bicycle-steer``: the steering angle is a state, its rate ``omega_delta`` the input."""

    def __init__(self, model: Model, options: dict) -> None:
        super().__init__(model, options)
        self.rate = 0.0

    def _reset_steering(self, delta: float) -> None:
        self.delta = self.delta_target = delta
        self.rate = 0.0

    def _start_motion(self, theta: float, v: float) -> tuple[float, float, float]:
        """CoM velocity along ``psi = theta + beta(delta)`` and yaw rate ``v sin(beta) / l_r`` (the model's f).

        ``beta = atan(l_r tan(delta) / (l_f + l_r))``; returns ``(vx, vy, yaw_rate)``.
        """
        beta = math.atan2(self.l_r * math.sin(self.delta), (self.l_f + self.l_r) * math.cos(self.delta))
        return v * math.cos(theta + beta), v * math.sin(theta + beta), v * math.sin(beta) / self.l_r

    def _command_rate(self, u: np.ndarray, period: float) -> None:
        """The input ``(a, omega_delta)``: the speed command and the rate clipped to the servo's ``steer_rate``."""
        a, rate = float(u[0]), float(u[1])
        self._command_speed(a, period)
        self.rate = _clip(rate, self.hw.steer_rate)
