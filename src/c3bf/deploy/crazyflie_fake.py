"""A fake Crazyflie behind cflib's link boundary: a CRTP driver for ``fake://NAME`` URIs.

cflib talks to a Crazyflie through a *link driver* (:class:`cflib.crtp.crtpdriver.CRTPDriver`:
``connect``, ``send_packet``, ``receive_packet``, ``close``); :func:`cflib.crtp.get_link_driver`
asks every class in ``cflib.crtp.CLASSES`` in turn and the first one whose ``connect`` does not
raise ``WrongUriType`` carries the link.  :func:`register_fake_driver` puts
:class:`FakeLinkDriver` in that list, so ``Crazyflie().open_link("fake://NAME")`` runs cflib's
own code (connection set-up, TOC download, log blocks, parameters, the commander's packets)
against a :class:`FakeCrazyflie` registered under ``NAME``.

What the fake firmware answers (CRTP port: what it does), enough for cflib 0.1.34's connection
sequence and for flying:

* link control (15): the "Bitcraze Crazyflie" sink reply, echo of pings (latency);
* platform (13): the protocol version (:attr:`FakeCrazyflie.protocol_version`, 10: TOC v2);
* log (5): reset, TOC info and items (v2) of :data:`LOG_TOC`, block create/append/start/stop/
  delete, and log-data packets of each started block at its period, from the plant's true state
  (no estimator is simulated);
* param (2): TOC info and items of :data:`PARAM_TOC`, reads and writes;
* memory (4): zero memories;
* commander (3): ``send_setpoint`` (roll, pitch, yaw rate, thrust); generic commander (7): the
  stop setpoint; the notify-setpoint-stop (7, channel 1) is counted;
* localization (6): external positions are counted; other ports are counted and ignored.

The commander follows the firmware's conventions, decoded back to the model's (ZYX, right-handed)
angles: a wire roll ``r`` is ``phi = r`` deg; cflib sends ``-pitch`` and the firmware's attitude
pitch is the *legacy* one (``kalman_core.c`` externalises ``-pitch``), so ``theta = pitch`` of
``send_setpoint``; the firmware negates the legacy yaw rate (``crtp_commander_rpyt.c``), so
``psi_dot = -yawrate``; the thrust integer goes through the adapter's :class:`ThrustMap`.  As
in the firmware, setpoints are ignored until one with zero thrust unlocks the motors; the stop
setpoint turns the motors off (and locks them again); the commander watchdog levels the attitude
after 0.5 s without a setpoint and turns the motors off after 2 s.  The firmware's attitude loop is
the inner loop of the package's cascaded controller
(:meth:`c3bf.control.QuadrotorPD.attitude_thrusts`, yaw row ``k_yaw_rate (psi_dot_d - r)``) at the
plant rate ``dt`` (500 Hz by default); its rotor thrusts drive a :mod:`c3bf.sim.plants` plant (the
ideal RK4 quadrotor by default).  The floor ``z = 0`` holds the robot up (the fake's own contact:
position and downward speed clamped, attitude levelled while it rests).

Time: the fake's clock advances only in :meth:`FakeCrazyflie.advance_to`, so that a flight is
reproducible and as fast as the machine allows; :class:`LockstepClock` is the clock an adapter uses
with it (``sleep_until(t)`` advances the fake to ``t`` and waits until cflib has handled every
packet the fake sent).  :meth:`FakeCrazyflie.fail_link` simulates a radio link loss: packets in both
directions vanish, and after ``report_after`` s the driver reports "Too many packets lost", as
cflib's radio driver does, which makes cflib call ``connection_lost``.
"""

from __future__ import annotations

import math
import queue
import struct
import threading
import time
import weakref
from typing import Any, Callable, Sequence

import numpy as np

from c3bf._checks import positive
from c3bf.deploy.crazyflie import ThrustMap
from c3bf.errors import C3BFInputError
from c3bf.geometry import Obstacle
from c3bf.models.base import Model, make_model

try:  # the fake is a cflib link driver: cflib is needed (extra ``crazyflie``)
    from cflib.crtp.crtpdriver import CRTPDriver
    from cflib.crtp.crtpstack import CRTPPacket, CRTPPort
    from cflib.crtp.exceptions import WrongUriType
except ImportError as exc:  # pragma: no cover - exercised only without cflib
    raise ImportError("c3bf.deploy.crazyflie_fake needs cflib: pip install 'c3bf[crazyflie]'") from exc

__all__ = [
    "SCHEME",
    "FakeCrazyflie",
    "FakeLinkDriver",
    "LockstepClock",
    "register_fake_driver",
    "LOG_TOC",
    "PARAM_TOC",
]

SCHEME = "fake://"

#: log TOC of the fake: (group, name, cflib type id); types: 7 float, 1 uint8, 2 uint16
LOG_TOC: tuple[tuple[str, str, int], ...] = (
    ("stateEstimate", "x", 7), ("stateEstimate", "y", 7), ("stateEstimate", "z", 7),
    ("stateEstimate", "vx", 7), ("stateEstimate", "vy", 7), ("stateEstimate", "vz", 7),
    ("stateEstimate", "roll", 7), ("stateEstimate", "pitch", 7), ("stateEstimate", "yaw", 7),
    ("stabilizer", "roll", 7), ("stabilizer", "pitch", 7), ("stabilizer", "yaw", 7),
    ("stabilizer", "thrust", 7),
    ("gyro", "x", 7), ("gyro", "y", 7), ("gyro", "z", 7),
    ("pm", "vbat", 7),
)
#: param TOC of the fake: (group, name, cflib param type id, value); 0x08 uint8, 0x06 float
PARAM_TOC: tuple[tuple[str, str, int, float], ...] = (
    ("stabilizer", "estimator", 0x08, 2),
    ("stabilizer", "controller", 0x08, 1),
    ("commander", "enHighLevel", 0x08, 0),
    ("flightmode", "stabModeRoll", 0x08, 1),
    ("flightmode", "stabModePitch", 0x08, 1),
    ("flightmode", "stabModeYaw", 0x08, 0),
)
#: the entries ``(group, name, cflib type id)`` each TOC port lists, by port
_TOC_ENTRIES = {CRTPPort.LOGGING: list(LOG_TOC), CRTPPort.PARAM: [(g, n, t) for g, n, t, _ in PARAM_TOC]}
_LOG_STRUCT = {1: "<B", 2: "<H", 3: "<L", 4: "<b", 5: "<h", 6: "<i", 7: "<f", 8: "<e"}
_PARAM_STRUCT = {0x08: "<B", 0x09: "<H", 0x0A: "<L", 0x00: "<b", 0x01: "<h", 0x02: "<i", 0x06: "<f"}

_WDT_STABILIZE = 0.5  # s without a setpoint: level attitude (firmware COMMANDER_WDT_TIMEOUT_STABILIZE)
_WDT_SHUTDOWN = 2.0  # s without a setpoint: motors off (COMMANDER_WDT_TIMEOUT_SHUTDOWN)


def _reply(port: int, channel: int, data: bytes) -> CRTPPacket:
    pk = CRTPPacket()
    pk.set_header(port, channel)
    pk.data = data
    return pk


_FAKES: "weakref.WeakValueDictionary[str, FakeCrazyflie]" = weakref.WeakValueDictionary()
_FAKES_LOCK = threading.Lock()


class FakeLinkDriver(CRTPDriver):
    """cflib link driver of the ``fake://NAME`` URIs: carries packets to and from a :class:`FakeCrazyflie`."""

    def __init__(self) -> None:
        super().__init__()
        self.needs_resending = True  # cflib re-sends requests that get no answer, as over the radio
        self.uri = ""
        self._fake: FakeCrazyflie | None = None
        self._in: "queue.Queue[CRTPPacket | None]" = queue.Queue()
        self._cond = threading.Condition()
        self._queued = 0
        self._handled = 0
        self._holding = False
        self.link_error_callback: Callable[[str], None] | None = None
        self.radio_link_statistics_callback: Callable[[dict], None] | None = None

    def connect(self, uri: str, radio_link_statistics_callback: Any, link_error_callback: Any) -> None:
        if not isinstance(uri, str) or not uri.startswith(SCHEME):
            raise WrongUriType("Not a fake URI")
        name = uri[len(SCHEME):]
        with _FAKES_LOCK:
            fake = _FAKES.get(name)
        if fake is None:
            raise Exception(f"no FakeCrazyflie registered as {uri!r} (known: {sorted(_FAKES.keys())})")
        self.uri = uri
        self.link_error_callback = link_error_callback
        self.radio_link_statistics_callback = radio_link_statistics_callback
        fake._attach(self)
        self._fake = fake

    # -- called by the fake firmware -------------------------------------------------
    def _deliver(self, pk: CRTPPacket) -> None:
        with self._cond:
            self._queued += 1
        self._in.put(pk)

    def wait_delivered(self, timeout: float = 5.0) -> bool:
        """Block until cflib's incoming thread has handled every packet delivered so far (wall ``timeout`` s)."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._handled < self._queued:
                left = deadline - time.monotonic()
                if left <= 0.0 or self._fake is None:
                    return False
                self._cond.wait(left)
        return True

    # -- CRTPDriver ---------------------------------------------------------------
    def send_packet(self, pk: CRTPPacket) -> None:
        fake = self._fake
        if fake is not None:
            fake._receive(pk, self)

    def receive_packet(self, wait: float = 0) -> CRTPPacket | None:
        # cflib's incoming thread calls this again only once it has run every callback of the packet
        # it got last: that is when the packet counts as handled (for wait_delivered)
        with self._cond:
            if self._holding:
                self._holding = False
                self._handled += 1
                self._cond.notify_all()
        try:
            if wait == 0:
                pk = self._in.get_nowait()
            elif wait < 0:
                pk = self._in.get()
            else:
                pk = self._in.get(timeout=wait)
        except queue.Empty:
            return None
        if pk is None:  # close() wakes the reader
            with self._cond:
                self._handled += 1
                self._cond.notify_all()
            return None
        with self._cond:
            self._holding = True
        return pk

    def get_status(self) -> str:
        return "fake link (no radio)"

    def get_name(self) -> str:
        return "fake"

    def scan_interface(self, address: Any = None) -> list:
        with _FAKES_LOCK:
            return [[SCHEME + name, ""] for name in sorted(_FAKES.keys())]

    def enum(self) -> list:
        return self.scan_interface()

    def get_help(self) -> str:
        return "fake://NAME: a c3bf.deploy.crazyflie_fake.FakeCrazyflie registered under NAME"

    def close(self) -> None:
        fake, self._fake = self._fake, None
        if fake is not None:
            fake._detach(self)
        with self._cond:
            self._queued += 1
            self._cond.notify_all()
        self._in.put(None)


def register_fake_driver() -> None:
    """Put :class:`FakeLinkDriver` first in cflib's driver list (idempotent)."""
    import cflib.crtp

    if FakeLinkDriver not in cflib.crtp.CLASSES:
        cflib.crtp.CLASSES.insert(0, FakeLinkDriver)


class _LogBlock:
    __slots__ = ("ident", "items", "period", "next_t", "started")

    def __init__(self, ident: int) -> None:
        self.ident = ident
        self.items: list[tuple[int, int]] = []  # (toc index, fetch type)
        self.period = 0.1
        self.next_t = 0.0
        self.started = False


class FakeCrazyflie:
    """A simulated Crazyflie 2.1 that answers cflib over a :class:`FakeLinkDriver` (module docstring).

    Parameters
    ----------
    x0 : array_like, shape (12,), optional
        Initial quadrotor state (default: at rest on the floor at the origin).
    name : str, optional
        The ``NAME`` of its URI ``fake://NAME`` (default: a fresh one).
    obstacles : sequence of Obstacle, optional
        The true obstacles (at ``t = 0``, moving with their velocity): only for the clearance and
        collision metrics; the fake knows nothing of the filter.
    model : Model, optional
        The quadrotor model (default ``make_model("quadrotor")``).
    plant : str or Plant
        A plant name of :func:`c3bf.sim.plants.make_plant` (default ``"ideal"``).
    dt : float
        Firmware (attitude loop and plant) step, s (default 0.002: 500 Hz).
    thrust_map : ThrustMap, optional
        How the thrust integer maps to newtons (default :class:`ThrustMap`).
    protocol_version : int
        The CRTP protocol version it reports (>= 4: TOC v2).
    record_every : float
        Period of the recorded trajectory :attr:`trace`, s.
    """

    def __init__(
        self,
        x0: Any = None,
        *,
        name: str | None = None,
        obstacles: Sequence[Obstacle] = (),
        model: Model | None = None,
        plant: Any = "ideal",
        dt: float = 0.002,
        thrust_map: ThrustMap | None = None,
        protocol_version: int = 10,
        record_every: float = 0.01,
    ) -> None:
        from c3bf.control import QuadrotorPD
        from c3bf.sim.plants import make_plant

        self.model = make_model("quadrotor") if model is None else model
        if self.model.name != "quadrotor":
            raise C3BFInputError(f"FakeCrazyflie: expected a quadrotor model, got {self.model.name!r}")
        self.dt = positive(dt, "FakeCrazyflie dt", unit="s")
        self.thrust_map = ThrustMap() if thrust_map is None else thrust_map
        if not isinstance(self.thrust_map, ThrustMap):
            raise C3BFInputError(f"FakeCrazyflie: expected a ThrustMap, got {type(thrust_map).__name__}")
        self.protocol_version = int(protocol_version)
        self.record_every = positive(record_every, "FakeCrazyflie record_every", unit="s")
        x = np.zeros(12) if x0 is None else np.array(self.model.check_state(x0, "FakeCrazyflie x0"), dtype=float)
        self.obstacles = list(obstacles)
        for k, ob in enumerate(self.obstacles):
            if not isinstance(ob, Obstacle) or ob.dim != 3:
                raise C3BFInputError(f"FakeCrazyflie obstacles[{k}]: expected a 3D Obstacle, got {ob!r}")
        self._plant = make_plant(plant, self.model, **({"dt": self.dt} if plant == "ideal" else {}))
        self._plant.reset(x, [])
        self._ctrl = QuadrotorPD(self.model, x, kind="velocity", velocity=[0.0, 0.0, 0.0])
        self._lock = threading.RLock()
        self._driver: FakeLinkDriver | None = None
        self.time = 0.0
        # commander
        self._locked = True
        self._motors_on = False
        self._sp = (0.0, 0.0, 0.0, 0)  # phi_d (rad), theta_d (rad), psi_dot_d (rad/s), pwm
        self._t_setpoint = -math.inf
        # link failure
        self._fail_at: float | None = None
        self._report_at: float | None = None
        self._reported = False
        self._next_stats = 0.0
        # log / param
        self._blocks: dict[int, _LogBlock] = {}
        self._params = {i: v for i, (_, _, _, v) in enumerate(PARAM_TOC)}
        self._hooks: list[list] = []  # [callback, period, next_t]
        self._rt_thread: threading.Thread | None = None
        self._rt_stop = threading.Event()
        # counters and metrics
        self.counts: dict[str, int] = {
            "packets_in": 0, "packets_out": 0, "packets_lost": 0, "setpoints": 0, "setpoints_ignored": 0,
            "stop_setpoints": 0, "notify_stop": 0, "extpos": 0, "log_packets": 0, "other": 0,
        }
        self.last_setpoint: dict[str, float] | None = None
        self.trace: list[tuple[float, np.ndarray]] = [(0.0, x.copy())]
        self._next_record = self.record_every
        self.min_clearance = self._clearance(x, 0.0)
        self.touchdown_speed = 0.0
        self._airborne = x[2] > 0.0
        self.name = name if name is not None else f"cf{id(self):x}"
        with _FAKES_LOCK:
            if self.name in _FAKES:
                raise C3BFInputError(f"FakeCrazyflie: the name {self.name!r} is taken by another fake")
            _FAKES[self.name] = self

    # ------------------------------------------------------------------ public
    @property
    def uri(self) -> str:
        """``fake://NAME``."""
        return SCHEME + self.name

    @property
    def clock(self) -> "LockstepClock":
        """A clock for the adapter that advances this fake (:class:`LockstepClock`)."""
        return LockstepClock(self)

    @property
    def motors_on(self) -> bool:
        """Whether the motors run: unlocked, not stopped, a thrust > 0, not cut by the watchdog."""
        return (self._motors_on and not self._locked and self._sp[3] > 0
                and self.time - self._t_setpoint <= _WDT_SHUTDOWN)

    @property
    def link_up(self) -> bool:
        """False once :meth:`fail_link` has taken effect."""
        return self._fail_at is None or self.time < self._fail_at

    def state(self) -> np.ndarray:
        """The plant's true state (12,)."""
        with self._lock:
            return self._plant.state()

    def on_ground(self) -> bool:
        """Resting on the floor (``z <= 0`` and not climbing)."""
        x = self.state()
        return x[2] <= 1e-9 and x[5] <= 1e-9

    def landed(self, max_touchdown_speed: float = 0.5) -> bool:
        """On the floor, motors off, last touchdown slower than ``max_touchdown_speed`` (m/s)."""
        return self.on_ground() and not self.motors_on and self.touchdown_speed <= max_touchdown_speed

    def fail_link(self, at: float | None = None, report_after: float = 0.5) -> None:
        """Lose the link from time ``at`` (default now); report it ``report_after`` s later."""
        with self._lock:
            self._fail_at = self.time if at is None else float(at)
            self._report_at = self._fail_at + positive(report_after, "fail_link report_after", unit="s")

    def every(self, period: float, callback: Callable[[float, np.ndarray], None]) -> Callable[[], None]:
        """Call ``callback(t, true_state)`` every ``period`` s of fake time (e.g. a motion-capture system).

        Returns a function that removes the hook.
        """
        hook = [callback, positive(period, "FakeCrazyflie.every period", unit="s"), self.time]
        self._hooks.append(hook)

        def remove() -> None:
            if hook in self._hooks:
                self._hooks.remove(hook)

        return remove

    def start_realtime(self, speed: float = 1.0) -> None:
        """Run the firmware on a background thread, ``speed`` fake seconds per wall second.

        Then fly the adapter on :class:`~c3bf.deploy.crazyflie.WallClock` (``clock=WallClock()``), as
        over a radio: log data arrive on cflib's thread while the loop sleeps.  :meth:`stop_realtime`
        (or :meth:`close`) stops the thread.
        """
        speed = positive(speed, "FakeCrazyflie.start_realtime speed")
        if self._rt_thread is not None:
            raise C3BFInputError(f"{self.uri}: start_realtime called twice")
        stop = threading.Event()
        t_wall0, t_sim0 = time.monotonic(), self.time

        def run() -> None:
            while not stop.is_set():
                self.advance_to(t_sim0 + speed * (time.monotonic() - t_wall0))
                stop.wait(self.dt)

        self._rt_stop = stop
        self._rt_thread = threading.Thread(target=run, name=f"fake-crazyflie-{self.name}", daemon=True)
        self._rt_thread.start()

    def stop_realtime(self) -> None:
        """Stop the thread of :meth:`start_realtime` (no-op when not running)."""
        thread, self._rt_thread = self._rt_thread, None
        if thread is not None:
            self._rt_stop.set()
            thread.join(timeout=5.0)

    def obstacles_at(self, t: float) -> list[Obstacle]:
        """The true obstacles at fake time ``t``."""
        return [ob.at(t) for ob in self.obstacles]

    @property
    def collided(self) -> bool:
        """The robot's enclosing sphere met a true obstacle at some recorded step."""
        return self.min_clearance < 0.0

    def close(self) -> None:
        """Stop the real-time thread and unregister the URI."""
        self.stop_realtime()
        with _FAKES_LOCK:
            if _FAKES.get(self.name) is self:
                del _FAKES[self.name]

    def __enter__(self) -> "FakeCrazyflie":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # ------------------------------------------------------------------ firmware
    def advance_to(self, t: float) -> None:
        """Run the firmware (commander, attitude loop, plant, log blocks) up to fake time ``t``."""
        t = float(t)
        while self.time + 0.5 * self.dt <= t:
            with self._lock:
                if self.time + 0.5 * self.dt > t:  # another thread got there first
                    break
                calls = self._firmware_step()
            for fn, args in calls:  # cflib callbacks and hooks outside the lock
                fn(*args)

    def _firmware_step(self) -> list:
        calls: list = []
        x = self._plant.state()
        f = self._rotor_thrusts(x)
        self._plant.step(f, self.dt)
        self.time += self.dt
        x = self._plant.state()
        if x[2] < 0.0 or (x[2] <= 0.0 and x[5] < 0.0):  # the floor
            if self._airborne:
                self.touchdown_speed = float(-x[5])
            self._airborne = False
            x[2] = 0.0
            x[3:6] = 0.0
            x[6:8] = 0.0
            x[9:12] = 0.0
            self._plant.reset(x, [])
        elif x[2] > 0.0:
            self._airborne = True
        t = self.time
        self.min_clearance = min(self.min_clearance, self._clearance(x, t))
        if t + 1e-9 >= self._next_record:
            self.trace.append((t, x.copy()))
            self._next_record += self.record_every
        drv = self._driver
        if drv is not None and self.link_up:
            for block in self._blocks.values():
                if block.started and t + 1e-9 >= block.next_t:
                    block.next_t += block.period
                    self._send(self._log_packet(block, x, t))
            if t + 1e-9 >= self._next_stats and drv.radio_link_statistics_callback is not None:
                self._next_stats = t + 0.1
                calls.append((drv.radio_link_statistics_callback, ({"link_quality": 100.0},)))
        if (drv is not None and not self._reported and self._report_at is not None and t + 1e-9 >= self._report_at
                and drv.link_error_callback is not None):
            self._reported = True
            calls.append((drv.link_error_callback, ("Too many packets lost!",)))
        for hook in self._hooks:
            if t + 1e-9 >= hook[2]:
                hook[2] += hook[1]
                calls.append((hook[0], (t, x.copy())))
        return calls

    def _rotor_thrusts(self, x: np.ndarray) -> np.ndarray:
        age = self.time - self._t_setpoint
        if self._locked or not self._motors_on or age > _WDT_SHUTDOWN:
            if age > _WDT_SHUTDOWN:
                self._motors_on = False
            return np.zeros(4)
        phi_d, theta_d, rate_d, pwm = self._sp
        if age > _WDT_STABILIZE:
            phi_d, theta_d, rate_d = 0.0, 0.0, 0.0
        T = self.thrust_map.to_newton(pwm)
        if T <= 0.0:
            return np.zeros(4)
        c = self._ctrl
        return c.attitude_thrusts(x, T, phi_d, theta_d, c.k_yaw_rate * (rate_d - float(x[11])))

    def _clearance(self, x: np.ndarray, t: float) -> float:
        if not self.obstacles:
            return math.inf
        return min(ob.at(t).clearance(x[0:3], self.model.params.radius) for ob in self.obstacles)

    def _log_value(self, index: int, x: np.ndarray) -> float:
        group, name, _ = LOG_TOC[index]
        deg = 180.0 / math.pi
        if group == "stateEstimate":
            table = {"x": x[0], "y": x[1], "z": x[2], "vx": x[3], "vy": x[4], "vz": x[5],
                     "roll": x[6] * deg, "pitch": -x[7] * deg, "yaw": x[8] * deg}  # legacy pitch sign
            return float(table[name])
        if group == "stabilizer":
            if name == "thrust":
                return float(self._sp[3] if self.motors_on else 0)
            return float({"roll": x[6] * deg, "pitch": -x[7] * deg, "yaw": x[8] * deg}[name])
        if group == "gyro":
            return float(x[{"x": 9, "y": 10, "z": 11}[name]] * deg)
        return 4.0  # pm.vbat, V

    def _log_packet(self, block: _LogBlock, x: np.ndarray, t: float) -> CRTPPacket:
        ms = int(round(t * 1000.0)) & 0xFFFFFF
        data = bytearray((block.ident, ms & 0xFF, (ms >> 8) & 0xFF, (ms >> 16) & 0xFF))
        for index, fetch in block.items:
            value = self._log_value(index, x)
            fmt = _LOG_STRUCT[fetch]
            data += struct.pack(fmt, value if fmt in ("<f", "<e") else int(round(value)))
        self.counts["log_packets"] += 1
        return _reply(CRTPPort.LOGGING, 2, bytes(data))

    # ------------------------------------------------------------------ link
    def _attach(self, driver: FakeLinkDriver) -> None:
        with self._lock:
            if self._driver is not None and self._driver is not driver:
                raise Exception(f"{self.uri}: already connected to another link")
            self._driver = driver
            self._blocks.clear()

    def _detach(self, driver: FakeLinkDriver) -> None:
        with self._lock:
            if self._driver is driver:
                self._driver = None
                for block in self._blocks.values():
                    block.started = False

    def _send(self, pk: CRTPPacket) -> None:
        drv = self._driver
        if drv is None or not self.link_up:
            self.counts["packets_lost"] += 1
            return
        self.counts["packets_out"] += 1
        drv._deliver(pk)

    def _receive(self, pk: CRTPPacket, driver: FakeLinkDriver) -> None:
        with self._lock:
            if driver is not self._driver:
                return
            if not self.link_up:
                self.counts["packets_lost"] += 1
                return
            self.counts["packets_in"] += 1
            port, chan, data = pk.port, pk.channel, bytes(pk.data)
            if chan == 0 and port in (CRTPPort.LOGGING, CRTPPort.PARAM):  # the TOC protocol of both ports
                if data:
                    self._toc(port, data, _TOC_ENTRIES[port])
                return
            handler = {
                CRTPPort.LINKCTRL: self._on_linkctrl, CRTPPort.PLATFORM: self._on_platform,
                CRTPPort.LOGGING: self._on_log, CRTPPort.PARAM: self._on_param, CRTPPort.MEM: self._on_mem,
                CRTPPort.COMMANDER: self._on_commander, CRTPPort.COMMANDER_GENERIC: self._on_generic,
                CRTPPort.LOCALIZATION: self._on_localization,
            }.get(port)
            if handler is None:
                self.counts["other"] += 1
                return
            handler(chan, data)

    def _on_linkctrl(self, chan: int, data: bytes) -> None:
        if chan == 0:  # echo (cflib's latency ping)
            self._send(_reply(CRTPPort.LINKCTRL, 0, data))
        elif chan == 1:  # source: identifies a Crazyflie that knows the protocol version
            self._send(_reply(CRTPPort.LINKCTRL, 1, b"Bitcraze Crazyflie"))

    def _on_platform(self, chan: int, data: bytes) -> None:
        if chan == 1 and data[:1] == b"\x00":  # version: get protocol
            self._send(_reply(CRTPPort.PLATFORM, 1, bytes((0, self.protocol_version))))
        elif chan == 1 and data[:1] == b"\x01":  # version: get firmware
            self._send(_reply(CRTPPort.PLATFORM, 1, b"\x01c3bf-fake"))

    def _toc(self, port: int, data: bytes, entries: list[tuple[str, str, int]]) -> None:
        """Answer a TOC request on channel 0 of the log or the param port (the same protocol on both)."""
        cmd = data[0]
        if cmd in (1, 3):  # TOC info (v1, v2)
            crc = 0xC3BF0000 | len(entries) | (port << 8)
            body = struct.pack("<BI", len(entries), crc) if cmd == 1 else struct.pack("<HI", len(entries), crc)
            self._send(_reply(port, 0, bytes((cmd,)) + body))
        elif cmd in (0, 2):  # TOC item (v1, v2)
            index = data[1] if cmd == 0 else struct.unpack("<H", data[1:3])[0]
            if index >= len(entries):
                return
            group, name, typ = entries[index]
            head = bytes((cmd, index)) if cmd == 0 else bytes((cmd,)) + struct.pack("<H", index)
            self._send(_reply(port, 0, head + bytes((typ,)) + group.encode() + b"\0" + name.encode() + b"\0"))

    def _on_log(self, chan: int, data: bytes) -> None:
        if not data or chan != 1:  # channel 0, the TOC, is answered by _toc
            return
        cmd = data[0]
        ident = data[1] if len(data) > 1 else 0
        status = 0
        if cmd == 5:  # reset
            self._blocks.clear()
        elif cmd in (0, 6, 1, 7):  # create / append (v1: 2-byte items, v2: 3-byte items)
            if cmd in (0, 6):
                if ident in self._blocks:
                    status = 17  # EEXIST
                else:
                    self._blocks[ident] = _LogBlock(ident)
            block = self._blocks.get(ident)
            if block is None:
                status = 2  # ENOENT
            elif status == 0:
                step = 3 if cmd in (6, 7) else 2
                body = data[2:]
                for k in range(0, len(body) - step + 1, step):
                    fetch = body[k] & 0x0F
                    index = body[k + 1] if step == 2 else body[k + 1] | (body[k + 2] << 8)
                    if index >= len(LOG_TOC) or fetch not in _LOG_STRUCT:
                        status = 2
                        break
                    block.items.append((index, fetch))
        elif cmd in (3, 4):  # start (period in 10 ms units) / stop
            block = self._blocks.get(ident)
            if block is None:
                status = 2
            elif cmd == 3:
                block.period = max(1, data[2]) * 0.01
                block.next_t = self.time + block.period
                block.started = True
            else:
                block.started = False
        elif cmd == 2:  # delete
            self._blocks.pop(ident, None)
        else:
            status = 8  # ENOEXEC
        self._send(_reply(CRTPPort.LOGGING, 1, bytes((cmd, ident, status))))

    def _on_param(self, chan: int, data: bytes) -> None:
        if not data:  # channel 0, the TOC, is answered by _toc
            return
        index = struct.unpack("<H", data[0:2])[0] if len(data) >= 2 else data[0]
        if index >= len(PARAM_TOC):
            return
        fmt = _PARAM_STRUCT[PARAM_TOC[index][2]]
        if chan == 2:  # write: store, answer with the value
            (value,) = struct.unpack(fmt, data[2:2 + struct.calcsize(fmt)])
            self._params[index] = value
        value = self._params[index]
        packed = struct.pack(fmt, value if fmt == "<f" else int(value))
        if chan == 1:  # read (v2): [id, id, status, value]
            self._send(_reply(CRTPPort.PARAM, 1, data[0:2] + b"\0" + packed))
        elif chan == 2:
            self._send(_reply(CRTPPort.PARAM, 2, data[0:2] + packed))

    def _on_mem(self, chan: int, data: bytes) -> None:
        if chan == 0 and data[:1] == b"\x01":  # number of memories
            self._send(_reply(CRTPPort.MEM, 0, b"\x01\x00"))

    def _on_commander(self, chan: int, data: bytes) -> None:
        if chan != 0 or len(data) < 14:
            return
        roll, pitch, yawrate, thrust = struct.unpack("<fffH", data[:14])
        self._t_setpoint = self.time
        self.counts["setpoints"] += 1
        rad = math.pi / 180.0
        # wire values: roll (deg), legacy pitch (cflib sent -pitch), yaw rate (legacy sign, negated by the firmware)
        sp = (roll * rad, -pitch * rad, -yawrate * rad, int(thrust))
        self.last_setpoint = {"roll_rad": sp[0], "pitch_rad": sp[1], "yaw_rate_rad_s": sp[2], "pwm": sp[3]}
        if self._locked:
            if thrust == 0:
                self._locked = False  # the firmware's thrust lock: a zero-thrust setpoint unlocks
            else:
                self.counts["setpoints_ignored"] += 1
                return
        self._sp = sp
        self._motors_on = True

    def _on_generic(self, chan: int, data: bytes) -> None:
        if not data:
            return
        if chan == 1:
            self.counts["notify_stop"] += 1
            return
        if data[0] == 0:  # TYPE_STOP
            self.counts["stop_setpoints"] += 1
            self._motors_on = False
            self._locked = True
            self._sp = (0.0, 0.0, 0.0, 0)
            self._t_setpoint = self.time
        else:
            self.counts["other"] += 1

    def _on_localization(self, chan: int, data: bytes) -> None:
        self.counts["extpos"] += 1


class LockstepClock:
    """The adapter's clock when it flies a :class:`FakeCrazyflie`: fake time, advanced by waiting.

    ``now()`` is the fake's time (s); ``sleep_until(t)`` runs the fake up to ``t`` and then waits
    (wall time, bounded) until cflib's incoming thread has handled every packet the fake sent, so
    the adapter sees the log data of time ``t`` before it computes the setpoint of time ``t``.
    """

    def __init__(self, fake: FakeCrazyflie) -> None:
        self.fake = fake

    def now(self) -> float:
        return self.fake.time

    def sleep_until(self, t: float) -> None:
        self.fake.advance_to(t)
        drv = self.fake._driver
        if drv is not None:
            drv.wait_delivered()
