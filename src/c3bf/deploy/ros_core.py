"""The ROS-free logic of the ROS 2 filter node (docs/deploy.md, "ROS 2").

Everything the node decides is computed here from plain numbers, so that it is
tested without ``rclpy``; :mod:`c3bf.deploy.ros` only converts messages to the
arguments of :class:`FilterCore` and its :class:`Command` back to messages.

Conventions (SI units, one planar world frame ``frames.world``, default ``odom``):

* **Robot state from odometry** (``nav_msgs/Odometry``): the pose is the robot's
  base frame and the twist is in that frame (REP 105). For the unicycle
  (TurtleBot3) the base frame sits on the wheel axle (``base_footprint``):
  ``x = [x, y, yaw, twist.linear.x, twist.angular.z]``; the filter's reference
  point lies ``l`` ahead of it. For the bicycle (car) the base frame is the
  centre of mass: ``x = [x, y, yaw, twist.linear.x]``.
* **Reference** (``geometry_msgs/Twist`` on ``cmd_vel_ref``, velocity level) to
  the filter's acceleration-level ``u_ref`` by a P law on the velocity,
  ``a_ref = k_v (v_ref - v)``, ``alpha_ref = k_w (omega_ref - omega)`` (unicycle),
  ``a_ref = k_v (v_ref - v)``, ``beta_ref = asin(clip(omega_ref l_r / v_ref))``
  (bicycle: ``theta_dot = v sin(beta) / l_r``); the default gains ``k = 1/T``
  (``T`` the control period) make the node transparent when no constraint is
  active: ``v + a_ref T = v_ref``. A reference older than
  ``safety.reference_stale_s`` becomes a zero-velocity reference (still filtered).
* **Command** (``geometry_msgs/Twist`` on ``cmd_vel``): the robots take velocity
  commands, so the filtered acceleration ``u*`` is integrated over one control
  period from the measured state and clipped to the robot's limits,
  ``v_cmd = clip(v + a* T, v_lo, v_hi)``, ``omega_cmd = clip(omega + alpha* T, +-omega_max)``
  (unicycle); ``v_cmd`` likewise and ``angular.z = v_cmd sin(beta*) / l_r`` (bicycle;
  the steering angle ``delta = atan((l_f + l_r) tan(beta*) / l_r)`` is in the diagnostics).
* **Obstacles** (``visualization_msgs/MarkerArray``): each message is the complete
  current set. ``SPHERE`` and ``CYLINDER`` markers are discs of radius
  ``max(scale.x, scale.y) / 2`` at ``(pose.position.x, pose.position.y)`` (cylinders
  are taken as vertical); ``CUBE`` markers are enclosed by the disc of radius
  ``hypot(scale.x, scale.y) / 2``; other marker types are ignored and counted.
  A marker's velocity is the finite difference of its centre between successive
  messages with the same ``(ns, id)``, over their header stamps
  (the receipt times when a stamp is zero); a marker seen for the first time has
  velocity zero.  A message in another frame than ``frames.world`` is rejected.
* **Other agents** (``nav_msgs/Odometry`` on each ``agents.topics`` entry): discs of
  radius ``agents.radius`` at the pose, velocity ``R(yaw) [twist.linear.x, twist.linear.y]``.

Stop rules (:meth:`FilterCore.step`): the node publishes the stop command (zero
velocity) and says why when the odometry, the obstacles or an agent's odometry
has not arrived within its configured age (receipt time in the node's clock),
when the filter raised or refused a step (status ``"error"``: its output would
be the unfiltered reference), or when more than ``safety.max_infeasible``
consecutive steps were infeasible.  Every other command it publishes is the
integration of the filter's output: never the reference unfiltered.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple, Sequence

from c3bf import _checks as checks
from c3bf.errors import C3BFInputError
from c3bf.geometry import Obstacle

__all__ = [
    "MODELS",
    "STOP_CAUSES",
    "RosConfig",
    "load_config",
    "MarkerData",
    "MarkerTracker",
    "Command",
    "FilterCore",
    "yaw_from_quaternion",
    "quaternion_from_yaw",
    "cone_lines",
    "summarize_latencies",
    "MARKER_CUBE",
    "MARKER_SPHERE",
    "MARKER_CYLINDER",
    "ACTION_ADD",
    "ACTION_DELETE",
    "ACTION_DELETEALL",
]

#: robots the node drives by velocity commands
MODELS = ("unicycle", "bicycle")

# visualization_msgs/Marker constants (the numbers of the message definition)
MARKER_CUBE = 1
MARKER_SPHERE = 2
MARKER_CYLINDER = 3
ACTION_ADD = 0
ACTION_DELETE = 2
ACTION_DELETEALL = 3

#: the names of the stop rules (:attr:`Command.cause`)
STOP_CAUSES = ("stale_odometry", "stale_obstacles", "stale_agent", "exception", "filter_error", "infeasible",
               "non_finite")

#: |v_ref| below this is "no forward motion" for the bicycle's slip reference, m/s
_V_EPS = 1e-6


# ------------------------------------------------------------------ configuration
_SCHEMA: dict[str, dict[str, Any]] = {
    # section -> key -> default (None: required or "derived")
    "robot": {"model": "unicycle", "params": {}},
    "filter": {"barrier": "c3bf", "gamma": 1.0, "margin": 0.0, "weights": None},
    "control": {"rate": 20.0, "reference_gain": None},
    "topics": {"odom": "odom", "cmd_vel_ref": "cmd_vel_ref", "cmd_vel": "cmd_vel", "obstacles": "obstacles",
               "diagnostics": "c3bf/diagnostics", "cones": "c3bf/cones"},
    "frames": {"world": "odom"},
    "agents": {"topics": [], "radius": 0.105},
    "safety": {"odom_stale_s": 0.5, "obstacles_stale_s": 0.5, "reference_stale_s": 0.5, "max_infeasible": 5},
}


@dataclass(frozen=True)
class RosConfig:
    """The validated configuration of the filter node (TOML sections of the same names).

    Attributes
    ----------
    model : {"unicycle", "bicycle"}
        The robot model (``robot.model``); ``params`` its parameters and limits
        (``robot.params``: ``l``, ``radius``, ``a_max``, ``v_max`` ... of
        :mod:`c3bf.models`).
    barrier, gamma, margin, weights
        Filter options (``filter``): barrier name, ``gamma`` of ``kappa(h) = gamma h`` (1/s), margin (m),
        the diagonal of the QP's tracking weight ``W`` (None: identity; ``[10, 0.1]`` makes braking
        dearer than steering).
    rate : float
        Control rate, Hz (``control.rate``); the control period is ``T = 1 / rate``.
    reference_gain : tuple of float or None
        ``(k_v, k_w)`` of the P law from the reference velocity to ``u_ref``, 1/s
        (``control.reference_gain``); None (default) means ``(rate, rate)``, see :attr:`gains`.
    topics : dict
        ``odom``, ``cmd_vel_ref``, ``cmd_vel``, ``obstacles`` (empty: no obstacle topic),
        ``diagnostics``, ``cones``.
    frame : str
        World frame of the odometry and the obstacles (``frames.world``).
    agent_topics : tuple of str
        Other agents' odometry topics (``agents.topics``); ``agent_radius`` their enclosing radius, m.
    odom_stale_s, obstacles_stale_s, reference_stale_s : float
        Largest accepted ages of the last message, s (``safety``).
    max_infeasible : int
        Consecutive infeasible steps tolerated before the node stops (``safety.max_infeasible``).
    """

    model: str = "unicycle"
    params: Mapping[str, float] = field(default_factory=dict)
    barrier: str = "c3bf"
    gamma: float = 1.0
    margin: float = 0.0
    weights: tuple[float, ...] | None = None
    rate: float = 20.0
    reference_gain: tuple[float, float] | None = None
    topics: Mapping[str, str] = field(default_factory=lambda: dict(_SCHEMA["topics"]))
    frame: str = "odom"
    agent_topics: tuple[str, ...] = ()
    agent_radius: float = 0.105
    odom_stale_s: float = 0.5
    obstacles_stale_s: float = 0.5
    reference_stale_s: float = 0.5
    max_infeasible: int = 5

    @property
    def period(self) -> float:
        """Control period ``T = 1 / rate``, s."""
        return 1.0 / self.rate

    @property
    def gains(self) -> tuple[float, float]:
        """``(k_v, k_w)`` in use: :attr:`reference_gain`, or ``(1/T, 1/T)`` when it is None."""
        return self.reference_gain if self.reference_gain is not None else (self.rate, self.rate)

    # ---------------------------------------------------------------- building
    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = "ros config") -> "RosConfig":
        """Validate a TOML-shaped mapping (sections of :data:`_SCHEMA`); unknown keys are refused.

        Raises
        ------
        C3BFInputError
            Naming the file, the key and what was expected.
        """
        if not isinstance(data, Mapping):
            raise checks.fail(source, "a table of sections", data)
        sec: dict[str, dict[str, Any]] = {}
        for name in data:
            if name not in _SCHEMA:
                raise C3BFInputError(f"{source}: {name}: expected one of the sections {sorted(_SCHEMA)}")
        for name, keys in _SCHEMA.items():
            table = data.get(name, {})
            if not isinstance(table, Mapping):
                raise checks.fail(source, "a table", table, name)
            for k in table:
                if k not in keys:
                    raise C3BFInputError(f"{source}: {name}.{k}: no such key (allowed here: {sorted(keys)})")
            sec[name] = {**keys, **table}
        r, f, c, t, a, s = (sec[k] for k in ("robot", "filter", "control", "topics", "agents", "safety"))
        model = r["model"]
        if model not in MODELS:
            raise checks.fail(source, f"one of {list(MODELS)} (robots driven by velocity commands)", model,
                              "robot.model")
        if not isinstance(r["params"], Mapping):
            raise checks.fail(source, "a table of model parameters", r["params"], "robot.params")
        params = {k: checks.number(v, source, path=f"robot.params.{k}") for k, v in r["params"].items()}
        if not isinstance(f["barrier"], str):
            raise checks.fail(source, "a barrier name", f["barrier"], "filter.barrier")
        rate = checks.positive(c["rate"], source, path="control.rate", unit="Hz")
        gain = c["reference_gain"]
        if gain is not None:
            gain_v = checks.finite_vector(gain, source, 2, path="control.reference_gain")
            if (gain_v <= 0).any():
                raise checks.fail(source, "two gains > 0 (1/s)", gain, "control.reference_gain")
            gain = (float(gain_v[0]), float(gain_v[1]))
        topics = {}
        for k, v in t.items():
            if not isinstance(v, str) or (not v and k != "obstacles"):
                raise checks.fail(source, "a topic name", v, f"topics.{k}")
            topics[k] = v
        agents = a["topics"]
        if not isinstance(agents, (list, tuple)) or not all(isinstance(x, str) and x for x in agents):
            raise checks.fail(source, "a list of odometry topic names", agents, "agents.topics")
        frame = sec["frames"]["world"]
        if not isinstance(frame, str) or not frame:
            raise checks.fail(source, "a frame name", frame, "frames.world")
        out = cls(
            model=model,
            params=params,
            barrier=f["barrier"],
            gamma=checks.positive(f["gamma"], source, path="filter.gamma", unit="1/s"),
            margin=checks.non_negative(f["margin"], source, path="filter.margin", unit="m"),
            weights=None if f["weights"] is None else tuple(
                checks.finite_vector(f["weights"], source, path="filter.weights").tolist()),
            rate=rate,
            reference_gain=gain,
            topics=topics,
            frame=frame,
            agent_topics=tuple(agents),
            agent_radius=checks.non_negative(a["radius"], source, path="agents.radius", unit="m"),
            odom_stale_s=checks.positive(s["odom_stale_s"], source, path="safety.odom_stale_s", unit="s"),
            obstacles_stale_s=checks.positive(s["obstacles_stale_s"], source, path="safety.obstacles_stale_s",
                                              unit="s"),
            reference_stale_s=checks.positive(s["reference_stale_s"], source, path="safety.reference_stale_s",
                                              unit="s"),
            max_infeasible=checks.integer_at_least(s["max_infeasible"], 0, source, path="safety.max_infeasible"),
        )
        out.build_filter(source)  # refuses bad model parameters or barrier names before any ROS work
        return out

    def to_mapping(self) -> dict[str, dict[str, Any]]:
        """The TOML-shaped mapping :meth:`from_mapping` reads back to the same configuration."""
        return {
            "robot": {"model": self.model, "params": dict(self.params)},
            "filter": {"barrier": self.barrier, "gamma": self.gamma, "margin": self.margin,
                       **({} if self.weights is None else {"weights": list(self.weights)})},
            "control": {"rate": self.rate, **({} if self.reference_gain is None else
                                              {"reference_gain": list(self.reference_gain)})},
            "topics": dict(self.topics),
            "frames": {"world": self.frame},
            "agents": {"topics": list(self.agent_topics), "radius": self.agent_radius},
            "safety": {"odom_stale_s": self.odom_stale_s, "obstacles_stale_s": self.obstacles_stale_s,
                       "reference_stale_s": self.reference_stale_s, "max_infeasible": self.max_infeasible},
        }

    def flat(self) -> dict[str, Any]:
        """``{"section.key": value}`` of every setting but ``robot.params`` (one ROS parameter each);
        each model parameter is ``robot.params.NAME``."""
        out: dict[str, Any] = {}
        for name, table in self.to_mapping().items():
            for k, v in table.items():
                if isinstance(v, dict):
                    for pk, pv in v.items():
                        out[f"{name}.{k}.{pk}"] = pv
                else:
                    out[f"{name}.{k}"] = v
        return out

    def with_flat(self, values: Mapping[str, Any], source: str = "ROS parameters") -> "RosConfig":
        """This configuration with ``{"section.key": value}`` overrides applied (validated again)."""
        data = self.to_mapping()
        for key, v in values.items():
            parts = key.split(".")
            if len(parts) == 3 and parts[:2] == ["robot", "params"]:
                data["robot"]["params"][parts[2]] = v
            elif len(parts) == 2 and parts[0] in data:
                data[parts[0]][parts[1]] = list(v) if isinstance(v, tuple) else v
            else:
                raise C3BFInputError(f"{source}: {key}: expected 'section.key' of the node's configuration")
        return RosConfig.from_mapping(data, source)

    # ---------------------------------------------------------------- objects
    def build_model(self, source: str = "ros config"):
        """The :class:`~c3bf.models.Model` of ``robot.model`` with ``robot.params``."""
        from c3bf.models import make_model

        try:
            return make_model(self.model, **self.params)
        except (TypeError, C3BFInputError) as exc:  # unknown parameter names, bad values
            raise C3BFInputError(f"{source}: robot.params: {exc}") from None

    def build_filter(self, source: str = "ros config"):
        """The :class:`~c3bf.SafetyFilter` of this configuration (the model's limits on)."""
        from c3bf.filter import SafetyFilter

        model = self.build_model(source)
        try:
            return SafetyFilter(model, self.barrier, gamma=self.gamma, margin=self.margin,
                                weights=None if self.weights is None else list(self.weights))
        except C3BFInputError as exc:
            raise C3BFInputError(f"{source}: filter: {exc}") from None


def load_config(path: str | Path) -> RosConfig:
    """Read and validate a node configuration TOML file (docs/deploy.md lists its keys).

    Raises
    ------
    C3BFInputError
        Unreadable file, bad TOML, or a bad value (naming the key).
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise C3BFInputError(f"{p}: expected a readable TOML file ({exc.strerror or exc})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise C3BFInputError(f"{p}: expected valid TOML ({exc})") from None
    return RosConfig.from_mapping(data, str(p))


# ------------------------------------------------------------------ message numbers
def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Yaw (rotation about z, ZYX convention) of a unit quaternion, rad in ``(-pi, pi]``.

    .. math:: \\psi = \\operatorname{atan2}(2 (w z + x y),\\ 1 - 2 (y^2 + z^2)).
    """
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quaternion_from_yaw(yaw: float) -> tuple[float, float, float, float]:
    """``(x, y, z, w)`` of the rotation by ``yaw`` about z."""
    return 0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)


class MarkerData(NamedTuple):
    """The numbers of one ``visualization_msgs/Marker`` the node uses.

    ``stamp`` is the header stamp in s (0 when unset), ``x, y`` the position and
    ``sx, sy`` the scale (diameters), m.
    """

    ns: str
    id: int
    type: int
    action: int
    x: float
    y: float
    sx: float
    sy: float
    frame: str = ""
    stamp: float = 0.0


def _all_finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


class MarkerTracker:
    """Obstacles from successive ``MarkerArray`` messages, with finite-difference velocities.

    Parameters
    ----------
    frame : str
        The accepted frame; a message with markers in another frame is rejected.
    """

    def __init__(self, frame: str) -> None:
        self.frame = frame
        #: (ns, id) -> (time, x, y, vx, vy)
        self._tracks: dict[tuple[str, int], tuple[float, float, float, float, float]] = {}
        self.obstacles: list[Obstacle] = []
        self.ignored = 0

    def update(self, markers: Sequence[MarkerData], received: float) -> None:
        """Replace the obstacle set by ``markers`` (one whole MarkerArray) received at ``received`` s.

        The velocity of a marker seen before is ``(c_k - c_{k-1}) / (t_k - t_{k-1})``
        over the stamps (receipt time for a zero stamp); unchanged when the time did not advance.

        Raises
        ------
        C3BFInputError
            A marker in another frame, or a non-finite position or scale
            (the message is then rejected as a whole and the previous set kept).
        """
        tracks: dict[tuple[str, int], tuple[float, float, float, float, float]] = {}
        obstacles: list[Obstacle] = []
        ignored = 0
        for mk in markers:
            if mk.action == ACTION_DELETEALL:
                tracks.clear()
                obstacles.clear()
                continue
            if mk.action != ACTION_ADD:
                continue
            if mk.type not in (MARKER_SPHERE, MARKER_CYLINDER, MARKER_CUBE):
                ignored += 1
                continue
            if mk.frame and mk.frame != self.frame:
                raise C3BFInputError(f"obstacle marker {mk.ns}/{mk.id}: expected frame {self.frame!r}, "
                                     f"got {mk.frame!r}")
            if not _all_finite(mk.x, mk.y, mk.sx, mk.sy, mk.stamp) or mk.sx < 0 or mk.sy < 0:
                raise C3BFInputError(f"obstacle marker {mk.ns}/{mk.id}: expected a finite position and scale "
                                     f">= 0, got ({mk.x}, {mk.y}) scale ({mk.sx}, {mk.sy})")
            if mk.type == MARKER_CUBE:
                radius = 0.5 * math.hypot(mk.sx, mk.sy)
            else:
                radius = 0.5 * max(mk.sx, mk.sy)
            t = mk.stamp if mk.stamp > 0 else received
            key = (mk.ns, mk.id)
            vx = vy = 0.0
            prev = self._tracks.get(key)
            if prev is not None:
                t0, x0, y0, vx, vy = prev
                if t > t0:
                    vx, vy = (mk.x - x0) / (t - t0), (mk.y - y0) / (t - t0)
            tracks[key] = (t, mk.x, mk.y, vx, vy)
            if radius > 0:
                obstacles.append(Obstacle(center=[mk.x, mk.y], velocity=[vx, vy], radius=radius,
                                          name=f"{mk.ns}/{mk.id}"))
        self._tracks = tracks
        self.obstacles = obstacles
        self.ignored = ignored


def cone_lines(p_v: Sequence[float], p: Sequence[float], r: float) -> tuple[tuple[float, float], ...]:
    """The collision cone seen from the vehicle point, for drawing: ``(apex, t_1, t_2)``.

    The cone of obstacle centre ``c = p_v + p`` and enclosing radius ``r``
    (the radius the constraint uses) has half-angle ``phi = asin(r / |p|)``;
    its edges touch the circle at ``t_{1,2} = p_v + s R(+-phi) p / |p|``,
    ``s = sqrt(|p|^2 - r^2)`` (notes, section 1). Inside the circle (``|p| <= r``)
    only the apex is returned.
    """
    ax, ay = float(p_v[0]), float(p_v[1])
    px, py = float(p[0]), float(p[1])
    d = math.hypot(px, py)
    if not d > r:
        return ((ax, ay),)
    s = math.sqrt(d * d - r * r)
    ux, uy = px / d, py / d
    sin_phi, cos_phi = r / d, s / d
    out = [(ax, ay)]
    for sgn in (1.0, -1.0):
        dx = cos_phi * ux - sgn * sin_phi * uy
        dy = sgn * sin_phi * ux + cos_phi * uy
        out.append((ax + s * dx, ay + s * dy))
    return tuple(out)


# ------------------------------------------------------------------ the step
@dataclass(frozen=True)
class Command:
    """What the node publishes after one control step.

    Attributes
    ----------
    linear_x, angular_z : float
        The ``cmd_vel`` Twist, m/s and rad/s (both 0 when ``stopped``).
    stopped : bool
        The stop command; ``reason`` says why and ``cause`` names the rule (one of :data:`STOP_CAUSES`).
    status : str
        The filter's status (``"optimal"``, ``"relaxed"``, ``"infeasible"``, ``"error"``),
        or ``"skipped"`` when no filter step ran (stale data).
    u, u_ref : tuple of float
        Filtered and reference inputs (acceleration level), empty when skipped.
    modified : bool
        The filter changed ``u_ref`` (:attr:`c3bf.FilterInfo.modified`).
    h : tuple of float
        Barrier value per obstacle; ``active`` the indices of the active constraints.
    names : tuple of str
        Obstacle names in the order of ``h``.
    solve_time_s : float
        The filter call's wall time, s.
    infeasible_count : int
        Consecutive infeasible steps so far.
    flags : tuple of str
        ``"reference_stale"`` and the like.
    cones : tuple
        Per obstacle ``(points, centre, r, h)``: :func:`cone_lines` points, the obstacle centre, the
        enforced radius and ``h``.
    steering : float or None
        Bicycle only: the steering angle ``delta`` of ``beta*``, rad.
    """

    linear_x: float
    angular_z: float
    stopped: bool
    reason: str = ""
    status: str = "skipped"
    u: tuple[float, ...] = ()
    u_ref: tuple[float, ...] = ()
    modified: bool = False
    h: tuple[float, ...] = ()
    active: tuple[int, ...] = ()
    names: tuple[str, ...] = ()
    solve_time_s: float = 0.0
    infeasible_count: int = 0
    flags: tuple[str, ...] = ()
    cones: tuple = ()
    steering: float | None = None
    cause: str = ""

    @staticmethod
    def stop(cause: str, reason: str, **kw: Any) -> "Command":
        """The stop command (zero velocity) for ``cause`` (:data:`STOP_CAUSES`), with its reason."""
        return Command(0.0, 0.0, True, reason, cause=cause, **kw)


class FilterCore:
    """The node's logic without ROS: latest messages in, one :class:`Command` per control step out.

    Parameters
    ----------
    config : RosConfig
    filter_fn : callable, optional
        Replaces the safety filter ``(x, u_ref, obstacles) -> (u, info)`` (tests inject failures);
        default :class:`c3bf.SafetyFilter` of ``config``.

    The ``on_*`` methods take the numbers of a message and the time it was
    received in the node's clock (s); :meth:`step` runs one control step at time ``now``.
    A message with non-finite numbers is dropped (counted in :attr:`rejected`, reason in
    :attr:`rejections`), so its topic turns stale rather than feeding NaN to the filter.
    """

    def __init__(self, config: RosConfig, filter_fn: Callable | None = None) -> None:
        self.config = config
        self.filter = config.build_filter()
        self.model = self.filter.model
        self._filter_fn = filter_fn if filter_fn is not None else self.filter
        self.limits = self.model.limit_values()
        self.tracker = MarkerTracker(config.frame)
        self.state: tuple[float, ...] | None = None
        self.odom_time: float | None = None
        self.reference: tuple[float, float] | None = None
        self.reference_time: float | None = None
        self.obstacles_time: float | None = None
        self.agents: list[Obstacle | None] = [None] * len(config.agent_topics)
        self.agent_times: list[float | None] = [None] * len(config.agent_topics)
        self.infeasible_count = 0
        self.rejected = 0
        #: topic kind ("odometry", "obstacles", "reference", "agent K") -> why its last message was dropped
        #: (cleared by the next good message)
        self.rejections: dict[str, str] = {}

    # ------------------------------------------------------------ inputs
    def _reject(self, kind: str, why: str) -> bool:
        self.rejected += 1
        self.rejections[kind] = why
        return False

    def _accept(self, kind: str) -> bool:
        self.rejections.pop(kind, None)
        return True

    def on_odometry(self, received: float, x: float, y: float, yaw: float, v: float, omega: float) -> bool:
        """The robot's odometry: base-frame position ``(x, y)``, ``yaw``, forward speed ``v`` and yaw rate.

        Returns False (message dropped) on a non-finite number.
        """
        if not _all_finite(x, y, yaw, v, omega):
            return self._reject("odometry", f"odometry with a non-finite value {(x, y, yaw, v, omega)}")
        self.state = (x, y, yaw, v, omega) if self.model.name == "unicycle" else (x, y, yaw, v)
        self.odom_time = received
        return self._accept("odometry")

    def on_reference(self, received: float, v: float, omega: float) -> bool:
        """The reference Twist: forward speed ``v`` (m/s) and yaw rate ``omega`` (rad/s)."""
        if not _all_finite(v, omega):
            return self._reject("reference", f"reference with a non-finite value {(v, omega)}")
        self.reference = (v, omega)
        self.reference_time = received
        return self._accept("reference")

    def on_obstacles(self, received: float, markers: Sequence[MarkerData]) -> bool:
        """One MarkerArray (:class:`MarkerTracker`); False when it was rejected."""
        try:
            self.tracker.update(markers, received)
        except C3BFInputError as exc:
            return self._reject("obstacles", str(exc))
        self.obstacles_time = received
        return self._accept("obstacles")

    def on_agent(self, index: int, received: float, x: float, y: float, yaw: float, vx: float,
                 vy: float) -> bool:
        """Agent ``index``'s odometry: position, yaw and the body-frame velocity ``(vx, vy)``."""
        if not _all_finite(x, y, yaw, vx, vy):
            return self._reject(f"agent {index}", f"agent odometry on {self.config.agent_topics[index]} with a "
                                                  "non-finite value")
        c, s = math.cos(yaw), math.sin(yaw)
        self.agents[index] = Obstacle(center=[x, y], velocity=[c * vx - s * vy, s * vx + c * vy],
                                      radius=max(self.config.agent_radius, 1e-9),
                                      name=self.config.agent_topics[index])
        self.agent_times[index] = received
        return self._accept(f"agent {index}")

    # ------------------------------------------------------------ conversions
    def reference_input(self, x: Sequence[float], v_ref: float, omega_ref: float) -> tuple[float, float]:
        """``u_ref`` from the reference velocity by the P law (module docstring)."""
        k_v, k_w = self.config.gains
        a = k_v * (v_ref - x[3])
        if self.model.name == "unicycle":
            return a, k_w * (omega_ref - x[4])
        if abs(v_ref) < _V_EPS:
            return a, 0.0
        ratio = omega_ref * self.model.params.l_r / v_ref
        return a, math.asin(min(1.0, max(-1.0, ratio)))

    def velocity_command(self, x: Sequence[float], u: Sequence[float]) -> tuple[float, float, float | None]:
        """``(linear.x, angular.z, steering)`` from the filtered ``u`` held for one period (module docstring)."""
        T = self.config.period
        q = self.limits
        if self.model.name == "unicycle":
            v = min(q["v_max"], max(-q["v_rev"], x[3] + u[0] * T))
            w = min(q["omega_max"], max(-q["omega_max"], x[4] + u[1] * T))
            return v, w, None
        v = min(q["v_max"], max(q["v_min"], x[3] + u[0] * T))
        beta = float(u[1])
        p = self.model.params
        return v, v * math.sin(beta) / p.l_r, float(self.model.slip_to_steering(beta))

    def _stale(self, what: str, t: float | None, limit: float, now: float) -> str:
        if t is None:
            return f"no {what} received yet"
        age = now - t
        if age > limit:
            return f"stale {what}: last message {age:.3f} s ago (limit {limit:g} s)"
        return ""

    def _stale_data(self, now: float) -> tuple[str, str]:
        """``(cause, reason)`` of the first stale input, or ``("", "")``; the reason adds why that
        topic's last message was rejected, if it was."""
        c = self.config
        checks = [("stale_odometry", "odometry", "odometry", self.odom_time, c.odom_stale_s)]
        if c.topics.get("obstacles"):
            checks.append(("stale_obstacles", "obstacles", "obstacles", self.obstacles_time, c.obstacles_stale_s))
        checks += [("stale_agent", f"agent {k}", f"agent odometry on {topic}", t, c.obstacles_stale_s)
                   for k, (topic, t) in enumerate(zip(c.agent_topics, self.agent_times))]
        for cause, kind, what, t, limit in checks:
            why = self._stale(what, t, limit, now)
            if why:
                if self.rejections.get(kind):
                    why += f" (last message rejected: {self.rejections[kind]})"
                return cause, why
        return "", ""

    # ------------------------------------------------------------ the step
    def step(self, now: float) -> Command:
        """One control step at time ``now`` (s, the node's clock): the command to publish.

        Stop (zero velocity, with the reason) on stale odometry, obstacles or agents,
        an exception or an ``"error"`` status of the filter, or more than
        ``max_infeasible`` consecutive infeasible steps; otherwise the integration of
        the filtered input (:meth:`velocity_command`). Never raises.
        """
        c = self.config
        cause, why = self._stale_data(now)
        if why:
            return Command.stop(cause, why, infeasible_count=self.infeasible_count)
        x = self.state
        flags: tuple[str, ...] = ()
        ref = self.reference
        if ref is None or self._stale("reference", self.reference_time, c.reference_stale_s, now):
            ref, flags = (0.0, 0.0), ("reference_stale",)
        obstacles = [*self.tracker.obstacles, *(a for a in self.agents if a is not None)]
        try:
            u_ref = self.reference_input(x, *ref)
            u, info = self._filter_fn(list(x), list(u_ref), obstacles)
            u = tuple(float(e) for e in u)
            status = str(info.status)
            lin, ang, steer = self.velocity_command(x, u)
            pv = self.model.position(x)
            common = dict(
                status=status, u=u, u_ref=tuple(u_ref), modified=bool(info.modified),
                h=tuple(float(t.h) for t in info.terms),
                active=tuple(int(j) for j, a in enumerate(info.active) if a) if info.terms else (),
                names=tuple(ob.name or f"obstacle{k}" for k, ob in enumerate(obstacles)),
                solve_time_s=float(info.solve_time_s), flags=flags,
                cones=tuple((cone_lines(pv, t.p, t.r), (float(pv[0] + t.p[0]), float(pv[1] + t.p[1])),
                             float(t.r), float(t.h)) for t in info.terms),
            )
        except Exception as exc:  # the loop must go on: stop and say why
            return Command.stop("exception", f"exception in the filter step: {type(exc).__name__}: {exc}",
                                infeasible_count=self.infeasible_count, flags=flags)
        if status == "error":
            return Command.stop("filter_error",
                                "the filter refused the step (status error): its output would be unfiltered",
                                infeasible_count=self.infeasible_count, **common)
        if status == "infeasible":
            self.infeasible_count += 1
        else:
            self.infeasible_count = 0
        if self.infeasible_count > c.max_infeasible:
            return Command.stop("infeasible", f"{self.infeasible_count} consecutive infeasible steps "
                                f"(limit {c.max_infeasible})", infeasible_count=self.infeasible_count, **common)
        if not _all_finite(lin, ang, *u):  # cannot happen for a finite state; never publish NaN
            return Command.stop("non_finite", "non-finite command", infeasible_count=self.infeasible_count,
                                **common)
        return Command(lin, ang, False, "", infeasible_count=self.infeasible_count, steering=steer, **common)


def summarize_latencies(samples: Sequence[float]) -> dict[str, float | None]:
    """``{"p50_ms", "p99_ms", "max_ms", "n"}`` of latencies in s (None without samples)."""
    import numpy as np

    if not samples:
        return {"p50_ms": None, "p99_ms": None, "max_ms": None, "n": 0}
    arr = np.asarray(samples, dtype=float) * 1e3
    return {"p50_ms": float(np.percentile(arr, 50)), "p99_ms": float(np.percentile(arr, 99)),
            "max_ms": float(arr.max()), "n": int(arr.size)}

