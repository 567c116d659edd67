"""Crazyflie adapter: the C3BF safety filter between a user's reference and a Crazyflie, over cflib.

The loop (:class:`CrazyflieAdapter`), at ``rate`` Hz (50-100 Hz):

1. state: position and velocity from the Crazyflie's estimator through cflib logging
   (``stateEstimate.x/y/z/vx/vy/vz``), or from a motion-capture pose the user feeds in
   (:meth:`CrazyflieAdapter.feed_pose`, velocity by the :class:`AlphaBetaFilter`); attitude and
   body rates from logging (``stateEstimate.roll/pitch/yaw``, ``gyro.x/y/z``);
2. reference: the outer loop of the package's cascaded controller
   (:meth:`c3bf.control.QuadrotorPD.acceleration_command`, ``a_ref = k_v (v_c - v)`` towards the
   phase's goal, for the centre of mass);
3. filter: the C3BF-QP (paper eq. 10) on the 3D point mass at the acceleration level,
   ``a* = argmin |a - a_ref|^2`` s.t. ``L_f h_j + L_g h_j a + gamma h_j >= 0`` and the acceleration
   box ``accel_bounds`` (:class:`c3bf.filter.SafetyFilter` with ``make_model("point3d")``);
4. attitude and thrust: the middle stage of the cascade
   (:meth:`~c3bf.control.QuadrotorPD.attitude_command`: ``F = m (a* + g e_3)``, ``phi_d``,
   ``theta_d``), collective thrust ``T = max(F . R e_3, 0)``, yaw rate
   ``psi_dot_d = k_psi wrap(psi_0 - psi)``;
5. setpoint: ``commander.send_setpoint(roll, pitch, yawrate, thrust)`` in the Crazyflie's units
   (:func:`to_setpoint`): degrees, degrees/s and the 0..65535 thrust integer (:class:`ThrustMap`);
   the Crazyflie's own attitude loop is the cascade's inner loop.

The filter certifies the *commanded* acceleration of a point mass; the Crazyflie realises it through
its attitude loop with a lag of a few tens of milliseconds, which ``margin`` has to cover (docs/deploy.md).

Safety behaviour: state older than ``max_age`` (no log data, no pose), a lost link (cflib's
``connection_lost``) or an exception in the loop send ``send_stop_setpoint`` (motors off) and raise
:class:`EmergencyStop`; after a stop the adapter refuses to fly.  Over a lost link nothing reaches the
Crazyflie: its commander watchdog levels it after 0.5 s and stops the motors after 2 s.

Conventions (model: ZYX Euler angles, right-handed, rad; Crazyflie: degrees, *legacy* pitch):
``roll_cf = phi``, ``pitch_cf = theta`` for ``send_setpoint`` (cflib puts ``-pitch`` on the wire
and the firmware's legacy attitude pitch is ``-theta``), ``yawrate_cf = -psi_dot`` (the firmware
negates the legacy yaw rate); logged ``stateEstimate.pitch = -theta`` (``kalman_core.c``).

cflib is imported only when a link is opened (extra ``crazyflie``): the unit conversions, the
velocity filter and the validation work without it.
"""

from __future__ import annotations

import logging
import math
import re
import threading
import time
from dataclasses import dataclass, fields
from typing import Any, Callable, Sequence

import numpy as np

from c3bf._checks import positive
from c3bf.errors import C3BFError, C3BFInputError
from c3bf.geometry import Obstacle
from c3bf.models.base import Model, make_model

__all__ = [
    "CrazyflieAdapter",
    "CrazyflieState",
    "AlphaBetaFilter",
    "ThrustMap",
    "WallClock",
    "EmergencyStop",
    "CrazyflieConnectionError",
    "check_uri",
    "to_setpoint",
    "attitude_from_log",
    "PWM_MAX",
    "STATE_SOURCES",
]

logger = logging.getLogger(__name__)

PWM_MAX = 65535
#: where the loop takes position and velocity from (the choices of ``state_source`` and of the CLI's ``--state``)
STATE_SOURCES = ("estimator", "mocap")
_DEG = 180.0 / math.pi
_RAD = math.pi / 180.0


class EmergencyStop(C3BFError):
    """The adapter stopped the motors; ``reason`` says why (stale state, link lost, exception)."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class CrazyflieConnectionError(C3BFError, ConnectionError):
    """No link to the Crazyflie at the URI (no driver, no radio, no answer, missing log variables)."""


# ---------------------------------------------------------------------------------------------- units
@dataclass(frozen=True)
class ThrustMap:
    """Linear map between the collective thrust ``T`` (N) and the Crazyflie's thrust integer.

    .. math:: \\text{pwm} = \\operatorname{clip}(\\operatorname{round}(65535\\, T / T_{full}), 0, 65535),
              \\qquad T = T_{full}\\, \\text{pwm} / 65535 .

    ``T_full`` is the collective thrust at full command; the default is the Crazyflie 2.1 figure of
    the design notes (section 7): ``thrust_to_weight m g = 2.25 * 0.027 kg * 9.81 m/s^2 = 0.596 N``,
    which puts hover (``m g = 0.265 N``) at ``65535 / 2.25 = 29127``.  The motors' thrust is not
    linear in the PWM duty cycle (closer to quadratic, and it falls with the battery voltage):
    calibrate with :meth:`from_hover` on the hover command your Crazyflie needs.

    Attributes
    ----------
    full_thrust : float
        ``T_full``, N (> 0).
    """

    full_thrust: float = 2.25 * 0.027 * 9.81

    def __post_init__(self) -> None:
        positive(self.full_thrust, "ThrustMap full_thrust", unit="N")

    @classmethod
    def from_hover(cls, hover_pwm: float, mass: float = 0.027, g: float = 9.81) -> "ThrustMap":
        """The map through a measured hover command: ``T_full = 65535 m g / hover_pwm``."""
        hover_pwm = positive(hover_pwm, "ThrustMap.from_hover hover_pwm")
        if hover_pwm > PWM_MAX:
            raise C3BFInputError(f"ThrustMap.from_hover: expected hover_pwm in (0, {PWM_MAX}], got {hover_pwm}")
        return cls(PWM_MAX * positive(mass, "ThrustMap mass", unit="kg") * positive(g, "ThrustMap g") / hover_pwm)

    def to_pwm(self, thrust: float) -> int:
        """Thrust integer (0..65535) for a collective thrust (N); NaN and negative give 0."""
        value = float(thrust) * PWM_MAX / self.full_thrust
        if not value > 0.0:  # also NaN
            return 0
        return PWM_MAX if value >= PWM_MAX else int(round(value))

    def to_newton(self, pwm: float) -> float:
        """Collective thrust (N) of a thrust integer (clipped to 0..65535)."""
        return self.full_thrust * min(max(float(pwm), 0.0), float(PWM_MAX)) / PWM_MAX


def to_setpoint(phi: float, theta: float, yaw_rate: float, thrust: float,
                thrust_map: ThrustMap | None = None) -> tuple[float, float, float, int]:
    """Arguments of cflib's ``send_setpoint`` from the model's attitude set point.

    ``roll = phi * 180/pi`` (deg), ``pitch = theta * 180/pi`` (deg; cflib negates it for the
    firmware's legacy pitch), ``yawrate = -psi_dot * 180/pi`` (deg/s, the legacy yaw-rate sign),
    ``thrust = ThrustMap.to_pwm(T)``.

    Parameters
    ----------
    phi, theta : float
        Roll and pitch set points, rad (ZYX, right-handed: ``theta > 0`` tilts the thrust to +x).
    yaw_rate : float
        Yaw-rate set point ``psi_dot``, rad/s (> 0 turns left, counter-clockwise seen from above).
    thrust : float
        Collective thrust ``T``, N.
    thrust_map : ThrustMap, optional

    Returns
    -------
    (roll_deg, pitch_deg, yawrate_deg_s, thrust_int)
    """
    tm = ThrustMap() if thrust_map is None else thrust_map
    return float(phi) * _DEG, float(theta) * _DEG, -float(yaw_rate) * _DEG, tm.to_pwm(thrust)


def attitude_from_log(roll_deg: float, pitch_deg: float, yaw_deg: float) -> tuple[float, float, float]:
    """Model Euler angles (rad) from ``stateEstimate.roll/pitch/yaw`` (deg, legacy pitch): ``theta = -pitch``."""
    return float(roll_deg) * _RAD, -float(pitch_deg) * _RAD, float(yaw_deg) * _RAD


_RADIO = re.compile(r"^radio://(\d+|[0-9A-Fa-f]{10})/(\d{1,3})(/(250K|1M|2M)(/([0-9A-Fa-f]{1,10}))?)?/?(\?.*)?$")
_SCHEMES = ("radio://", "usb://", "udp://", "tcp://", "serial://", "fake://")


def check_uri(uri: Any) -> str:
    """Validate a Crazyflie URI (``radio://0/80/2M/E7E7E7E7E7``, ``usb://0``, ``udp://``, ``tcp://``, ``fake://NAME``).

    A radio URI needs a dongle number (or 10-hex-digit serial), a channel 0..125, optionally a data
    rate (250K, 1M, 2M) and an address of up to 10 hex digits.  Raises :class:`C3BFInputError`.
    """
    if not isinstance(uri, str) or not uri:
        raise C3BFInputError(f"crazyflie uri: expected a string such as 'radio://0/80/2M/E7E7E7E7E7', got {uri!r}")
    if not uri.startswith(_SCHEMES):
        raise C3BFInputError(f"crazyflie uri: expected one of the schemes {list(_SCHEMES)}, got {uri!r}")
    if uri.startswith("radio://"):
        m = _RADIO.match(uri)
        if m is None or int(m.group(2)) > 125:
            raise C3BFInputError(
                "crazyflie uri: expected radio://DONGLE/CHANNEL(0-125)[/250K|1M|2M[/ADDRESS (hex)]], "
                f"e.g. 'radio://0/80/2M/E7E7E7E7E7', got {uri!r}")
    elif uri.startswith("usb://"):
        if not uri[len("usb://"):].isdigit():
            raise C3BFInputError(f"crazyflie uri: expected usb://N, got {uri!r}")
    elif uri.startswith("fake://") and not re.fullmatch(r"fake://[\w.-]+", uri):
        raise C3BFInputError(f"crazyflie uri: expected fake://NAME (letters, digits, '_', '.', '-'), got {uri!r}")
    return uri


# ---------------------------------------------------------------------------------------------- state
class AlphaBetaFilter:
    """Position and velocity from position fixes (motion capture): an alpha-beta filter.

    For a fix ``z_k`` at time ``t_k`` (``dt = t_k - t_{k-1}``):

    .. math::

        \\hat x^-_k = \\hat x_{k-1} + \\hat v_{k-1} dt, \\quad r_k = z_k - \\hat x^-_k, \\quad
        \\hat x_k = \\hat x^-_k + \\alpha r_k, \\quad \\hat v_k = \\hat v_{k-1} + (\\beta / dt)\\, r_k,

    with ``beta = alpha^2 / (2 - alpha)`` (Benedict-Bordner) by default.  The first fix sets
    ``x = z``, ``v = 0``; the second a finite difference ``v = (z_2 - z_1)/dt``; a gap longer than
    ``max_gap`` restarts the filter.  A fix whose time does not advance is ignored.

    Parameters
    ----------
    alpha : float
        In (0, 1] (1: follow the fixes exactly).
    beta : float, optional
        In (0, 2); default ``alpha^2/(2 - alpha)``.
    max_gap : float
        s.
    """

    def __init__(self, alpha: float = 0.6, beta: float | None = None, max_gap: float = 0.2) -> None:
        self.alpha = positive(alpha, "AlphaBetaFilter alpha")
        if self.alpha > 1.0:
            raise C3BFInputError(f"AlphaBetaFilter alpha: expected a number in (0, 1], got {alpha}")
        self.beta = self.alpha ** 2 / (2.0 - self.alpha) if beta is None else positive(beta, "AlphaBetaFilter beta")
        if not self.beta < 2.0:
            raise C3BFInputError(f"AlphaBetaFilter beta: expected a number in (0, 2), got {beta}")
        self.max_gap = positive(max_gap, "AlphaBetaFilter max_gap", unit="s")
        self.reset()

    def reset(self) -> None:
        """Forget the fixes."""
        self.t: float | None = None
        self.x = np.zeros(3)
        self.v = np.zeros(3)
        self._n = 0

    def update(self, t: float, z: Any) -> tuple[np.ndarray, np.ndarray]:
        """Add the fix ``z`` (3,) at time ``t`` (s); returns copies of ``(x, v)``."""
        z = np.asarray(z, dtype=float).reshape(3)
        if self.t is None or t - self.t > self.max_gap:
            self.t, self.x, self.v, self._n = float(t), z.copy(), np.zeros(3), 1
        elif t > self.t:
            dt = t - self.t
            if self._n == 1:
                self.v = (z - self.x) / dt
                self.x = z.copy()
            else:
                pred = self.x + self.v * dt
                r = z - pred
                self.x = pred + self.alpha * r
                self.v = self.v + (self.beta / dt) * r
            self.t, self._n = float(t), self._n + 1
        return self.x.copy(), self.v.copy()


@dataclass(frozen=True)
class CrazyflieState:
    """One snapshot of the Crazyflie's state in the model's conventions.

    Attributes
    ----------
    t : float
        Clock time of its oldest part, s.
    position, velocity : ndarray (3,)
        m, m/s (world frame).
    attitude : ndarray (3,)
        ``(phi, theta, psi)``, rad (ZYX, right-handed).
    body_rates : ndarray (3,)
        rad/s.
    """

    t: float
    position: np.ndarray
    velocity: np.ndarray
    attitude: np.ndarray
    body_rates: np.ndarray

    def model_state(self) -> np.ndarray:
        """The quadrotor model's state (12,)."""
        return np.concatenate([self.position, self.velocity, self.attitude, self.body_rates])


class WallClock:
    """Monotonic wall-clock time since creation (s); ``sleep_until`` sleeps (never backwards)."""

    def __init__(self) -> None:
        self._t0 = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._t0

    def sleep_until(self, t: float) -> None:
        delay = t - self.now()
        if delay > 0.0:
            time.sleep(delay)


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


_POS_VARS = ("stateEstimate.x", "stateEstimate.y", "stateEstimate.z",
             "stateEstimate.vx", "stateEstimate.vy", "stateEstimate.vz")
_ATT_VARS = ("stateEstimate.roll", "stateEstimate.pitch", "stateEstimate.yaw", "gyro.x", "gyro.y", "gyro.z")
_DRIVERS_LOCK = threading.Lock()


class _NoCacheWarning(logging.Filter):
    """Drops cflib's "Could not save cache" warning: the adapter runs without a TOC cache unless given one."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith("Could not save cache")


_NO_CACHE_FILTER = _NoCacheWarning()


def _cflib():
    try:
        import cflib.crtp
        from cflib.crazyflie import Crazyflie
        from cflib.crazyflie.log import LogConfig
    except ImportError as exc:
        raise CrazyflieConnectionError("the Crazyflie adapter needs cflib: pip install 'c3bf[crazyflie]'") from exc
    with _DRIVERS_LOCK:
        if not cflib.crtp.CLASSES:
            cflib.crtp.init_drivers()
    return cflib, Crazyflie, LogConfig


# ---------------------------------------------------------------------------------------------- adapter
class CrazyflieAdapter:
    """The C3BF filter between a reference and a Crazyflie (module docstring).

    Parameters
    ----------
    uri : str
        ``radio://0/80/2M/E7E7E7E7E7``, ``usb://0``, ... or ``fake://NAME`` (:mod:`c3bf.deploy.crazyflie_fake`).
    obstacles : sequence of Obstacle or callable
        3D obstacles at clock time 0 (moved with their velocity), or ``obstacles(t) -> list`` called
        every step with the clock time (your perception).
    state_source : {"estimator", "mocap"}
        Position and velocity from cflib logging of the Crazyflie's estimator, or from
        :meth:`feed_pose` (attitude and body rates are logged in both cases).
    rate : float
        Setpoint rate, Hz (50-100 Hz is what the Crazyflie expects; > 0).
    gamma, margin : float
        The filter's ``kappa(h) = gamma h`` (1/s) and safety margin (m) added to every radius.
    max_age : float
        Oldest state the loop accepts, s; older: emergency stop.
    model : Model, optional
        The quadrotor model giving the mass, gravity, radius and ``v_max`` (default ``make_model("quadrotor")``).
    thrust_map : ThrustMap, optional
    accel_bounds : (lower (3,), upper (3,))
        The filter's acceleration box, m/s^2 (default +-2.5 horizontal, +-3 vertical: at most
        27 deg of tilt and 0.36 N of thrust).
    use_filter : bool
        False flies the reference unfiltered (to see what the filter prevents).
    clock : object with ``now()`` and ``sleep_until(t)``, optional
        Default: :class:`WallClock`; for ``fake://`` URIs the fake's :class:`~c3bf.deploy.crazyflie_fake.LockstepClock`.
    log_period_ms : int
        Period of the log blocks, ms (multiple of 10).
    velocity_filter : AlphaBetaFilter, optional
        For ``state_source="mocap"``.
    forward_pose : bool
        Also send every fed pose to the Crazyflie's estimator (``extpos.send_extpos``).
    gains : mapping, optional
        Overrides of :attr:`c3bf.control.QuadrotorPD.defaults` (``kp_pos``, ``k_vel``, ``a_max``).
    yaw_gain : float
        ``k_psi`` of the yaw hold, 1/s.
    connect_timeout : float
        Wall time to wait for the link, s.
    toc_cache : str, optional
        A directory for cflib's log/param TOC cache (faster reconnections); default none.
    """

    def __init__(
        self,
        uri: str,
        obstacles: Sequence[Obstacle] | Callable[[float], Sequence[Obstacle]] = (),
        *,
        state_source: str = "estimator",
        rate: float = 50.0,
        gamma: float = 1.0,
        margin: float = 0.05,
        max_age: float = 0.1,
        model: Model | None = None,
        thrust_map: ThrustMap | None = None,
        accel_bounds: Any = ((-2.5, -2.5, -3.0), (2.5, 2.5, 3.0)),
        use_filter: bool = True,
        clock: Any = None,
        log_period_ms: int = 10,
        velocity_filter: AlphaBetaFilter | None = None,
        forward_pose: bool = False,
        gains: dict[str, float] | None = None,
        yaw_gain: float = 2.0,
        connect_timeout: float = 10.0,
        toc_cache: str | None = None,
    ) -> None:
        from c3bf.filter import SafetyFilter

        self.uri = check_uri(uri)
        if state_source not in STATE_SOURCES:
            raise C3BFInputError(f"crazyflie state_source: expected one of {list(STATE_SOURCES)}, got {state_source!r}")
        self.state_source = state_source
        self.rate = positive(rate, "crazyflie rate", unit="Hz")
        self.max_age = positive(max_age, "crazyflie max_age", unit="s")
        self.model = make_model("quadrotor") if model is None else model
        if not isinstance(self.model, Model) or self.model.name != "quadrotor":
            raise C3BFInputError(f"crazyflie model: expected the quadrotor model, got {model!r}")
        self.thrust_map = ThrustMap() if thrust_map is None else thrust_map
        if not isinstance(self.thrust_map, ThrustMap):
            raise C3BFInputError(f"crazyflie thrust_map: expected a ThrustMap, got {type(thrust_map).__name__}")
        if not isinstance(log_period_ms, int) or log_period_ms < 10 or log_period_ms % 10 or log_period_ms > 2540:
            raise C3BFInputError(f"crazyflie log_period_ms: expected a multiple of 10 in [10, 2540], got {log_period_ms!r}")
        self.log_period_ms = log_period_ms
        try:
            lo, hi = (np.asarray(b, dtype=float) for b in accel_bounds)
        except (TypeError, ValueError):
            lo = hi = np.zeros(0)
        if lo.shape != (3,) or hi.shape != (3,) or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))) \
                or np.any(lo >= 0.0) or np.any(hi <= 0.0):
            raise C3BFInputError("crazyflie accel_bounds: expected (lower (3,), upper (3,)), finite, lower < 0 < upper; "
                                 f"got {accel_bounds!r}")
        self.accel_bounds = (lo, hi)
        self.velocity_filter = AlphaBetaFilter() if velocity_filter is None else velocity_filter
        self.forward_pose = bool(forward_pose)
        self.yaw_gain = positive(yaw_gain, "crazyflie yaw_gain", unit="1/s")
        self.connect_timeout = positive(connect_timeout, "crazyflie connect_timeout", unit="s")
        if toc_cache is not None and not isinstance(toc_cache, str):
            raise C3BFInputError(f"crazyflie toc_cache: expected a directory path (str) or None, got {toc_cache!r}")
        self.toc_cache = toc_cache
        p = self.model.params
        # the cascade of the package for the centre of mass (reference point offset l = 0)
        self._ctrl_model = make_model("quadrotor", **{**{f.name: getattr(p, f.name) for f in fields(p)}, "l": 0.0})
        self._gains = dict(gains or {})
        from c3bf.control import QuadrotorPD

        QuadrotorPD(self._ctrl_model, np.zeros(12), kind="velocity", velocity=[0.0, 0.0, 0.0], **self._gains)  # checks
        self._point_model = make_model("point3d", radius=p.radius, a_max=float(max(np.max(hi), -np.min(lo))),
                                       v_max=p.v_max)
        self.filter = SafetyFilter(self._point_model, "c3bf", gamma=gamma, u_min=lo, u_max=hi, margin=margin) \
            if use_filter else None
        self.set_obstacles(obstacles)
        if clock is not None and not (callable(getattr(clock, "now", None)) and callable(getattr(clock, "sleep_until", None))):
            raise C3BFInputError(f"crazyflie clock: expected an object with now() and sleep_until(t), got {clock!r}")
        # the fake's lockstep clock is found at connect(); a real link runs on the wall clock from now on
        self._clock = WallClock() if clock is None and not self.uri.startswith("fake://") else clock
        self._cf: Any = None
        self._confs: list = []
        self._lock = threading.Lock()
        self._pos: tuple[float, np.ndarray, np.ndarray] | None = None  # (arrival t, p, v)
        self._att: tuple[float, np.ndarray, np.ndarray] | None = None  # (arrival t, eta, omega)
        self._lost: str | None = None
        self._unlocked = False
        self._yaw_target: float | None = None
        self._hold: np.ndarray | None = None
        self.stop_reason: str | None = None
        self.link_quality: float | None = None
        self.packets_sent = 0
        self.packets_received = 0
        self.setpoints_sent = 0
        self.stop_setpoints_sent = 0
        self.filter_modified_steps = 0
        self.infeasible_steps = 0
        self.steps = 0
        self.min_clearance_estimated = math.inf
        self.landed = False

    # -------------------------------------------------------------------- obstacles
    def set_obstacles(self, obstacles: Sequence[Obstacle] | Callable[[float], Sequence[Obstacle]]) -> None:
        """Replace the obstacles (a sequence at clock time 0, or a callable of the clock time)."""
        if callable(obstacles):
            self._obstacles: Callable[[float], Sequence[Obstacle]] = obstacles
            return
        obs = list(obstacles)
        for k, ob in enumerate(obs):
            if not isinstance(ob, Obstacle) or ob.dim != 3:
                raise C3BFInputError(f"crazyflie obstacles[{k}]: expected a 3D Obstacle, got {ob!r}")
        self._obstacles = lambda t: [ob.at(t) for ob in obs]

    # -------------------------------------------------------------------- link
    @property
    def clock(self) -> Any:
        """The clock of the loop (set at :meth:`connect` when none was given)."""
        return self._clock

    @property
    def connected(self) -> bool:
        return self._cf is not None and self._cf.link is not None and self._lost is None

    def connect(self) -> "CrazyflieAdapter":
        """Open the link, start the log blocks and wait for the first state (bounded)."""
        cflib, Crazyflie, LogConfig = _cflib()
        if self.uri.startswith("fake://"):
            from c3bf.deploy import crazyflie_fake

            crazyflie_fake.register_fake_driver()
            if self._clock is None:
                fake = crazyflie_fake._FAKES.get(self.uri[len("fake://"):])
                if fake is not None:
                    self._clock = fake.clock
        if self._clock is None:
            self._clock = WallClock()
        if self.toc_cache is None:
            cache_log = logging.getLogger("cflib.crazyflie.toccache")
            if _NO_CACHE_FILTER not in cache_log.filters:
                cache_log.addFilter(_NO_CACHE_FILTER)
        cf = Crazyflie(rw_cache=self.toc_cache)
        done = threading.Event()
        failure: list[str] = []
        cf.connected.add_callback(lambda uri: done.set())
        cf.connection_failed.add_callback(lambda uri, msg: (failure.append(str(msg)), done.set()))
        cf.connection_lost.add_callback(self._on_connection_lost)
        cf.packet_sent.add_callback(self._count_sent)
        cf.packet_received.add_callback(self._count_received)
        cf.link_statistics.link_quality_updated.add_callback(self._on_link_quality)
        cf.open_link(self.uri)
        if not done.wait(self.connect_timeout) or failure:
            cf.close_link()
            why = failure[0].splitlines()[0] if failure else f"no answer within {self.connect_timeout} s"
            raise CrazyflieConnectionError(f"crazyflie: could not connect to {self.uri}: {why}")
        self._cf = cf
        blocks = [("c3bf_att", _ATT_VARS, self._on_att)]
        if self.state_source == "estimator":
            blocks.insert(0, ("c3bf_pos", _POS_VARS, self._on_pos))
        try:
            for name, names, cb in blocks:
                conf = LogConfig(name=name, period_in_ms=self.log_period_ms)
                for var in names:
                    conf.add_variable(var, "float")
                cf.log.add_config(conf)
                conf.data_received_cb.add_callback(cb)
                conf.start()
                self._confs.append(conf)
        except (KeyError, AttributeError) as exc:
            self.close()
            raise CrazyflieConnectionError(f"crazyflie {self.uri}: cannot log the state: {exc}") from exc
        # wait (clock time) for the first log data
        t0 = self._clock.now()
        t = t0
        while (self._att is None or (self.state_source == "estimator" and self._pos is None)) \
                and t - t0 < self.connect_timeout and self._lost is None:
            t += 1.0 / self.rate
            self._clock.sleep_until(t)
        return self

    def close(self) -> None:
        """Stop the log blocks and close the link (cflib sends a zero setpoint first)."""
        cf, self._cf = self._cf, None
        if cf is None:
            return
        for conf in self._confs:
            try:
                conf.stop()
            except Exception:  # noqa: BLE001 - closing anyway
                logger.debug("crazyflie %s: could not stop log block %s", self.uri, conf.name)
        self._confs = []
        cf.close_link()

    def __enter__(self) -> "CrazyflieAdapter":
        return self.connect()

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        try:
            if exc_type is not None and not isinstance(exc, EmergencyStop):
                self.emergency_stop(f"exception: {exc_type.__name__}: {exc}")
        finally:
            self.close()

    # -- cflib callbacks (cflib's incoming thread) ----------------------------------------
    def _count_sent(self, pk: Any) -> None:
        self.packets_sent += 1

    def _count_received(self, pk: Any) -> None:
        self.packets_received += 1

    def _on_link_quality(self, quality: float) -> None:
        self.link_quality = float(quality)

    def _on_connection_lost(self, uri: str, msg: str) -> None:
        self._lost = str(msg) or "connection lost"

    def _on_pos(self, timestamp: int, data: dict, conf: Any) -> None:
        vals = np.array([data[k] for k in _POS_VARS], dtype=float)
        if np.all(np.isfinite(vals)):
            with self._lock:
                self._pos = (self._clock.now(), vals[0:3], vals[3:6])

    def _on_att(self, timestamp: int, data: dict, conf: Any) -> None:
        vals = np.array([data[k] for k in _ATT_VARS], dtype=float)
        if np.all(np.isfinite(vals)):
            eta = np.array(attitude_from_log(vals[0], vals[1], vals[2]))
            with self._lock:
                self._att = (self._clock.now(), eta, vals[3:6] * _RAD)

    # -------------------------------------------------------------------- state
    def feed_pose(self, position: Any, t: float | None = None) -> None:
        """A motion-capture position (3,), m, at clock time ``t`` (default now); velocity by :attr:`velocity_filter`."""
        z = np.asarray(position, dtype=float)
        if z.shape != (3,) or not np.all(np.isfinite(z)):
            raise C3BFInputError(f"crazyflie feed_pose: expected 3 finite numbers (m), got {position!r}")
        if t is None:
            if self._clock is None:
                raise C3BFError(f"crazyflie {self.uri}: feed_pose without a time needs the clock: connect first")
            t = self._clock.now()
        t = float(t)
        with self._lock:
            x, v = self.velocity_filter.update(t, z)
            self._pos = (t, x, v)
        cf = self._cf
        if self.forward_pose and cf is not None and cf.link is not None:
            cf.extpos.send_extpos(float(z[0]), float(z[1]), float(z[2]))

    def state(self, t: float | None = None) -> CrazyflieState:
        """The latest state; raises :class:`EmergencyStop` (after stopping) if older than ``max_age``."""
        t = self._clock.now() if t is None else t
        with self._lock:
            pos, att = self._pos, self._att
        if pos is None or att is None:
            what = "position" if pos is None else "attitude"
            self._stop_and_raise(f"stale state: no {what} received yet")
        age = t - min(pos[0], att[0])
        if age > self.max_age:
            which = "position/velocity" if pos[0] <= att[0] else "attitude"
            self._stop_and_raise(f"stale state: {which} is {age:.3f} s old (max_age {self.max_age} s)")
        return CrazyflieState(min(pos[0], att[0]), pos[1], pos[2], att[1], att[2])

    # -------------------------------------------------------------------- safety
    def emergency_stop(self, reason: str) -> None:
        """Send the stop setpoint (motors off) and refuse to fly from now on."""
        if self.stop_reason is None:
            self.stop_reason = reason
            logger.warning("crazyflie %s: emergency stop: %s", self.uri, reason)
        cf = self._cf
        if cf is not None and cf.link is not None:
            try:
                cf.commander.send_stop_setpoint()
                self.stop_setpoints_sent += 1
            except Exception:  # noqa: BLE001 - the watchdog of the firmware is the last resort
                logger.exception("crazyflie %s: could not send the stop setpoint", self.uri)

    def _stop_and_raise(self, reason: str) -> None:
        self.emergency_stop(reason)
        raise EmergencyStop(reason)

    # -------------------------------------------------------------------- flight phases
    def take_off(self, height: float = 0.5, speed: float = 0.3, tolerance: float = 0.05,
                 timeout: float = 10.0) -> bool:
        """Climb to ``height`` (m) above the current point at up to ``speed`` m/s; True when within ``tolerance``."""
        height = positive(height, "crazyflie take_off height", unit="m")
        s = self._ready()
        goal = np.array([s.position[0], s.position[1], height])
        return self._fly(goal, speed, tolerance, timeout)

    def hover(self, duration: float) -> None:
        """Hold the goal just reached (or else the current position) for ``duration`` s (filtered)."""
        s = self._ready()
        duration = positive(duration, "crazyflie hover duration", unit="s")
        hold = s.position.copy() if self._hold is None else self._hold.copy()
        self._fly(hold, 0.3, 0.0, duration)
        self._hold = hold

    def fly_to(self, goal: Any, speed: float = 0.5, tolerance: float = 0.1, timeout: float | None = None) -> bool:
        """Fly to ``goal`` (3,), m, at cruise ``speed`` (m/s) through the filter; True when within ``tolerance``."""
        g = np.asarray(goal, dtype=float)
        if g.shape != (3,) or not np.all(np.isfinite(g)):
            raise C3BFInputError(f"crazyflie fly_to goal: expected 3 finite numbers (m), got {goal!r}")
        s = self._ready()
        speed = positive(speed, "crazyflie fly_to speed", unit="m/s")
        if timeout is None:
            timeout = 3.0 * float(np.linalg.norm(g - s.position)) / speed + 5.0
        return self._fly(g, speed, tolerance, timeout)

    def land(self, speed: float = 0.3, cutoff: float = 0.02, timeout: float = 15.0) -> bool:
        """Descend at up to ``speed`` m/s to the floor; turn the motors off there (zero setpoint). True if landed.

        The motors stop once the height is at most ``cutoff`` m and the vertical speed at most
        0.05 m/s (the Crazyflie rests on the floor), not in the air: a cut at height ``h`` would
        add ``sqrt(2 g h)`` to the touchdown speed.
        """
        s = self._ready()
        goal = np.array([s.position[0], s.position[1], -0.1])  # below the floor: keeps descending to it
        cutoff = positive(cutoff, "crazyflie land cutoff", unit="m")
        down = self._fly(goal, speed, 0.0, timeout,
                         until=lambda st: st.position[2] <= cutoff and abs(st.velocity[2]) <= 0.05)
        if not down:
            return False
        cf = self._cf
        for _ in range(3):
            cf.commander.send_setpoint(0.0, 0.0, 0.0, 0)
            self.setpoints_sent += 1
        cf.commander.send_notify_setpoint_stop()
        self._clock.sleep_until(self._clock.now() + 1.0 / self.rate)
        self.landed = True
        self._hold = None
        return True

    def _ready(self) -> CrazyflieState:
        if self._cf is None:
            raise C3BFError(f"crazyflie {self.uri}: not connected (call connect() or use 'with')")
        if self.stop_reason is not None:
            raise EmergencyStop(f"stopped earlier: {self.stop_reason}")
        self._check_link()
        s = self.state()
        if not self._unlocked:  # the firmware's thrust lock opens on a zero-thrust setpoint
            self._cf.commander.send_setpoint(0.0, 0.0, 0.0, 0)
            self.setpoints_sent += 1
            self._unlocked = True
            self._yaw_target = float(s.attitude[2])
        self.landed = False
        return s

    def _check_link(self) -> None:
        if self._lost is not None:
            self._stop_and_raise(f"link lost: {self._lost}")

    def _fly(self, goal: np.ndarray, speed: float, tolerance: float, timeout: float,
             until: Callable[[CrazyflieState], bool] | None = None) -> bool:
        from c3bf.control import QuadrotorPD

        self._hold = None
        s = self.state()
        ref = QuadrotorPD(self._ctrl_model, s.model_state(), kind="goal", goal=goal, speed=speed, **self._gains)
        period = 1.0 / self.rate
        clock = self._clock
        t_next = clock.now()
        t_end = t_next + timeout
        while True:
            self._check_link()
            t = clock.now()
            try:
                s = self.state(t)
                self._step(t, s, ref)
            except EmergencyStop:
                raise
            except Exception as exc:
                self.emergency_stop(f"exception: {type(exc).__name__}: {exc}")
                raise
            if until is not None:
                if until(s):
                    return True
            elif tolerance > 0.0 and np.linalg.norm(s.position - goal) <= tolerance \
                    and np.linalg.norm(s.velocity) <= 0.1:
                self._hold = goal.copy()
                return True
            if t >= t_end:
                return False
            t_next = max(t_next + period, t)  # an overrun skips ticks instead of bursting setpoints
            clock.sleep_until(t_next)

    def _step(self, t: float, s: CrazyflieState, ref: Any) -> None:
        from c3bf.models.quadrotor import rotation_zyx

        X = s.model_state()
        a_ref = ref.acceleration_command(X)
        obstacles = list(self._obstacles(t))
        if self.filter is not None:
            a, info = self.filter(np.concatenate([s.position, s.velocity]), a_ref, obstacles)
            self.filter_modified_steps += int(info.modified)
            self.infeasible_steps += int(info.status == "infeasible")
        else:
            a = np.clip(a_ref, *self.accel_bounds)
        phi, theta, psi = (float(v) for v in s.attitude)
        F, phi_d, theta_d = ref.attitude_command(np.asarray(a, dtype=float), psi)
        R = rotation_zyx(phi, theta, psi)
        T = max(float(np.dot(F, R[:, 2])), 0.0)
        yaw_rate = self.yaw_gain * _wrap((self._yaw_target or 0.0) - psi)
        roll, pitch, yawrate, pwm = to_setpoint(float(phi_d), float(theta_d), yaw_rate, T, self.thrust_map)
        self._cf.commander.send_setpoint(roll, pitch, yawrate, pwm)
        self.setpoints_sent += 1
        self.steps += 1
        r = self.model.params.radius
        for ob in obstacles:
            self.min_clearance_estimated = min(self.min_clearance_estimated, ob.clearance(s.position, r))

    # -------------------------------------------------------------------- report
    def metrics(self) -> dict[str, Any]:
        """Counters of the flight so far (strict-JSON-friendly: ``None`` for missing numbers)."""
        mc = self.min_clearance_estimated
        return {
            "uri": self.uri,
            "state_source": self.state_source,
            "filter": self.filter is not None,
            "steps": self.steps,
            "setpoints_sent": self.setpoints_sent,
            "stop_setpoints_sent": self.stop_setpoints_sent,
            "link_packets": self.packets_sent + self.packets_received,
            "packets_sent": self.packets_sent,
            "packets_received": self.packets_received,
            "filter_modified_steps": self.filter_modified_steps,
            "infeasible_steps": self.infeasible_steps,
            "min_clearance_estimated": mc if math.isfinite(mc) else None,
            "link_quality": self.link_quality,
            "landed": self.landed,
            "stopped": self.stop_reason,
        }
