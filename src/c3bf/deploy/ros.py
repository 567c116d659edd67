"""The ROS 2 safety-filter node (extra ``ros``): a thin ``rclpy`` shell around
:class:`~c3bf.deploy.ros_core.FilterCore`.

Run it as ``c3bf ros --config FILE.toml [--ros-args ...]`` or
``python -m c3bf.deploy.ros --config FILE.toml [--ros-args ...]``.  Every
setting of the TOML file is also a ROS parameter named ``section.key``
(``filter.gamma``, ``control.rate``, ``safety.odom_stale_s``,
``robot.params.v_max`` ...), declared with the file's value as default, so
``--ros-args -p filter.gamma:=2.0`` overrides the file.

Topics (names from ``[topics]``, relative to the node's namespace):

=====================  =====================================  =====================================
topic                  type                                   role
=====================  =====================================  =====================================
``odom``               ``nav_msgs/Odometry``                  subscribed: the robot's state
``cmd_vel_ref``        ``geometry_msgs/Twist``                subscribed: the planner's reference
``obstacles``          ``visualization_msgs/MarkerArray``     subscribed: obstacle discs
each ``agents.topics`` ``nav_msgs/Odometry``                  subscribed: other robots
``cmd_vel``            ``geometry_msgs/Twist``                published: the filtered command
``c3bf/diagnostics``   ``diagnostic_msgs/DiagnosticArray``    published: h, active, status, times
``c3bf/cones``         ``visualization_msgs/MarkerArray``     published: cones and radii for RViz
=====================  =====================================  =====================================

The control step runs on a timer at ``control.rate`` in the node's clock (ROS
time, so ``use_sim_time`` works); conventions and stop rules are those of
:mod:`c3bf.deploy.ros_core`.  A stop is logged (warning) when its reason
changes.  ``--stats FILE`` (this module's option) writes, at shutdown, a JSON
record of the callback latencies (timer entry to ``cmd_vel`` published, wall
clock), commands published, stops and statuses.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any, Sequence

from c3bf.deploy.ros_core import (
    Command, FilterCore, MarkerData, RosConfig, load_config, summarize_latencies,
    yaw_from_quaternion,
)

try:  # the optional extra "ros"
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import Point, Twist
    from nav_msgs.msg import Odometry
    from rcl_interfaces.msg import ParameterDescriptor, ParameterType
    from rclpy.node import Node
    from visualization_msgs.msg import Marker, MarkerArray
except ImportError as _exc:  # pragma: no cover - exercised only without the extra
    rclpy = None
    _IMPORT_ERROR: ImportError | None = _exc
    Node = object  # type: ignore[misc,assignment]
else:
    _IMPORT_ERROR = None

__all__ = ["C3BFNode", "require_rclpy", "main", "stamp_seconds", "odometry_numbers"]


def require_rclpy() -> None:
    """Raise an ImportError naming the extra when ``rclpy`` or the message packages are missing."""
    if _IMPORT_ERROR is not None:
        raise ImportError(f"the ROS 2 node needs the extra 'ros' (pip install 'c3bf[ros]'): {_IMPORT_ERROR}")


def stamp_seconds(stamp: Any) -> float:
    """A ``builtin_interfaces/Time`` in s."""
    return stamp.sec + 1e-9 * stamp.nanosec


def odometry_numbers(msg: Any) -> tuple[float, float, float, float, float, float]:
    """``(x, y, yaw, twist.linear.x, twist.linear.y, twist.angular.z)`` of a ``nav_msgs/Odometry``."""
    p, q, t = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
    return p.x, p.y, yaw_from_quaternion(q.x, q.y, q.z, q.w), t.linear.x, t.linear.y, t.angular.z


#: the ROS parameter type (``ParameterType.PARAMETER_<kind>``) of a scalar's Python type; bool before int
_SCALAR_KINDS = ((bool, "BOOL"), (int, "INTEGER"), (float, "DOUBLE"), (str, "STRING"))


def _param_descriptor(value: Any) -> "ParameterDescriptor":
    kind = next((k for t, k in _SCALAR_KINDS if isinstance(value, t)), None)
    if kind is None:  # a list: of names (also the empty list, agents.topics), else of numbers
        kind = "STRING_ARRAY" if isinstance(value, list) and all(isinstance(v, str) for v in value) else "DOUBLE_ARRAY"
    numeric = isinstance(value, (int, float)) and not isinstance(value, bool)  # 2 or 2.0 for a double
    return ParameterDescriptor(type=getattr(ParameterType, "PARAMETER_" + kind), dynamic_typing=numeric)


class C3BFNode(Node):  # type: ignore[misc]
    """The filter node (module docstring).

    Parameters
    ----------
    config : RosConfig
        Defaults of the ROS parameters; the parameters' values build the node's configuration.
    name : str
        Node name (default ``c3bf_filter``).
    context : rclpy.Context, optional
        The rclpy context (default: the global one).
    """

    def __init__(self, config: RosConfig, name: str = "c3bf_filter", context: Any = None) -> None:
        require_rclpy()
        super().__init__(name, context=context)
        values = {}
        for key, default in config.flat().items():
            param = self.declare_parameter(key, default, _param_descriptor(default))
            values[key] = param.value
        self.config = config.with_flat(values)
        self.core = FilterCore(self.config)
        t = self.config.topics
        self.pub_cmd = self.create_publisher(Twist, t["cmd_vel"], 10)
        self.pub_diag = self.create_publisher(DiagnosticArray, t["diagnostics"], 10)
        self.pub_cones = self.create_publisher(MarkerArray, t["cones"], 10)
        self.create_subscription(Odometry, t["odom"], self._on_odom, 10)
        self.create_subscription(Twist, t["cmd_vel_ref"], self._on_reference, 10)
        if t.get("obstacles"):
            self.create_subscription(MarkerArray, t["obstacles"], self._on_obstacles, 10)
        for k, topic in enumerate(self.config.agent_topics):
            self.create_subscription(Odometry, topic, lambda m, k=k: self._on_agent(k, m), 10)
        self.latencies: list[float] = []
        self.published = 0
        self.stop_steps = 0
        self.stop_events = 0
        self.stop_reasons: Counter[str] = Counter()
        self.statuses: Counter[str] = Counter()
        self.modified = 0
        self.min_h: float | None = None
        self._last_cause = ""
        self.timer = self.create_timer(self.config.period, self._tick)
        self.get_logger().info(
            f"c3bf filter: {self.config.model}, barrier {self.config.barrier}, gamma {self.config.gamma:g}, "
            f"margin {self.config.margin:g} m, {self.config.rate:g} Hz, {t['odom']} + {t['cmd_vel_ref']} -> "
            f"{t['cmd_vel']}"
        )

    # ------------------------------------------------------------ callbacks
    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_odom(self, msg: Any) -> None:
        x, y, yaw, vx, _vy, wz = odometry_numbers(msg)
        self.core.on_odometry(self._now(), x, y, yaw, vx, wz)

    def _on_reference(self, msg: Any) -> None:
        self.core.on_reference(self._now(), msg.linear.x, msg.angular.z)

    def _on_obstacles(self, msg: Any) -> None:
        markers = [
            MarkerData(m.ns, m.id, m.type, m.action, m.pose.position.x, m.pose.position.y, m.scale.x, m.scale.y,
                       m.header.frame_id, stamp_seconds(m.header.stamp))
            for m in msg.markers
        ]
        self.core.on_obstacles(self._now(), markers)

    def _on_agent(self, k: int, msg: Any) -> None:
        x, y, yaw, vx, vy, _wz = odometry_numbers(msg)
        self.core.on_agent(k, self._now(), x, y, yaw, vx, vy)

    def _tick(self) -> None:
        t0 = time.perf_counter()
        now = self._now()
        try:
            cmd = self.core.step(now)
        except Exception as exc:  # step() never raises; this is the last line of defence
            cmd = Command.stop("exception", f"exception in the control step: {type(exc).__name__}: {exc}")
        msg = Twist()
        msg.linear.x = float(cmd.linear_x)
        msg.angular.z = float(cmd.angular_z)
        self.pub_cmd.publish(msg)
        self.latencies.append(time.perf_counter() - t0)
        self.published += 1
        self.statuses[cmd.status] += 1
        if cmd.modified:
            self.modified += 1
        if cmd.h:
            self.min_h = min(cmd.h) if self.min_h is None else min(self.min_h, min(cmd.h))
        if cmd.stopped:
            self.stop_steps += 1
            if cmd.cause != self._last_cause:  # one event (and one log line) per stop rule that fires
                self.stop_events += 1
                self.stop_reasons[cmd.cause] += 1
                self.get_logger().warning(f"stop: {cmd.reason}")
        elif self._last_cause:
            self.get_logger().info("resuming: filtered commands again")
        self._last_cause = cmd.cause if cmd.stopped else ""
        self._publish_diagnostics(cmd, now)
        self._publish_cones(cmd)

    def _publish_diagnostics(self, cmd: Command, now: float) -> None:
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        st = DiagnosticStatus()
        st.name = "c3bf_filter"
        st.hardware_id = self.config.model
        st.level = DiagnosticStatus.ERROR if cmd.stopped else (
            DiagnosticStatus.WARN if cmd.status in ("infeasible", "relaxed") or cmd.flags else DiagnosticStatus.OK)
        st.message = cmd.reason if cmd.stopped else cmd.status
        values = {
            "status": cmd.status,
            "stopped": str(cmd.stopped).lower(),
            "reason": cmd.reason,
            "cause": cmd.cause,
            "solve_time_us": f"{cmd.solve_time_s * 1e6:.1f}",
            "callback_ms": f"{self.latencies[-1] * 1e3:.3f}" if self.latencies else "",
            "active": ",".join(cmd.names[j] for j in cmd.active),
            "infeasible_count": str(cmd.infeasible_count),
            "flags": ",".join(cmd.flags),
            "u": ",".join(f"{v:.6g}" for v in cmd.u),
            "u_ref": ",".join(f"{v:.6g}" for v in cmd.u_ref),
        }
        if cmd.steering is not None:
            values["steering_rad"] = f"{cmd.steering:.6g}"
        for name, h in zip(cmd.names, cmd.h):
            values[f"h/{name}"] = f"{h:.6g}"
        st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        arr.status = [st]
        self.pub_diag.publish(arr)

    def _publish_cones(self, cmd: Command) -> None:
        arr = MarkerArray()
        clear = Marker()
        clear.action = Marker.DELETEALL
        arr.markers.append(clear)
        stamp = self.get_clock().now().to_msg()
        for k, (points, centre, r, h) in enumerate(cmd.cones):
            color = (0.1, 0.8, 0.1) if h >= 0 else (0.9, 0.1, 0.1)
            if len(points) == 3:
                edges = Marker()
                edges.header.frame_id, edges.header.stamp = self.config.frame, stamp
                edges.ns, edges.id, edges.type, edges.action = "c3bf/cone", k, Marker.LINE_LIST, Marker.ADD
                edges.scale.x = 0.01
                edges.pose.orientation.w = 1.0
                edges.color.r, edges.color.g, edges.color.b, edges.color.a = (*color, 1.0)
                apex = Point(x=points[0][0], y=points[0][1])
                for tx, ty in points[1:]:
                    edges.points += [apex, Point(x=tx, y=ty)]
                arr.markers.append(edges)
            disc = Marker()  # the enforced radius r (not the obstacle's own size)
            disc.header.frame_id, disc.header.stamp = self.config.frame, stamp
            disc.ns, disc.id, disc.type, disc.action = "c3bf/radius", k, Marker.CYLINDER, Marker.ADD
            disc.pose.position.x, disc.pose.position.y = centre
            disc.pose.orientation.w = 1.0
            disc.scale.x = disc.scale.y = 2.0 * r
            disc.scale.z = 0.01
            disc.color.r, disc.color.g, disc.color.b, disc.color.a = (*color, 0.3)
            arr.markers.append(disc)
        self.pub_cones.publish(arr)

    def stats(self) -> dict:
        """Latencies (p50/p99/max ms), commands published, stops (events, steps, reasons), statuses."""
        return {
            "latency": summarize_latencies(self.latencies),
            "commands_published": self.published,
            "stop_events": self.stop_events,
            "stop_steps": self.stop_steps,
            "stop_reasons": dict(self.stop_reasons),
            "statuses": dict(self.statuses),
            "modified_steps": self.modified,
            "min_h": self.min_h,
            "rejected_messages": self.core.rejected,
        }


def spin_until_shutdown(node: Any, on_exit: Any = None) -> None:
    """Spin ``node`` until SIGINT/SIGTERM, then call ``on_exit()`` and shut rclpy down."""
    stop = {"flag": False}

    def handler(signum: int, frame: Any) -> None:
        stop["flag"] = True

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)
    try:
        while not stop["flag"] and rclpy.ok():
            rclpy.spin_once(node, timeout_sec=0.05)
    finally:
        if on_exit is not None:
            on_exit()
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m c3bf.deploy.ros --config FILE.toml [--stats FILE.json] [--ros-args ...]``."""
    from c3bf import _io
    from c3bf.errors import C3BFInputError

    argv = list(sys.argv[1:] if argv is None else argv)
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        own, ros_args = argv[:i], argv[i:]
    else:
        own, ros_args = argv, []
    parser = argparse.ArgumentParser(prog="c3bf ros", description="the C3BF safety-filter ROS 2 node")
    parser.add_argument("--config", required=True, help="node configuration (TOML, docs/deploy.md)")
    parser.add_argument("--stats", default=None, help="write latency and stop statistics (JSON) here at exit")
    args = parser.parse_args(own)
    try:
        require_rclpy()
        config = load_config(args.config)
    except (C3BFInputError, ImportError) as exc:
        print(f"c3bf: error: {exc}", file=sys.stderr)
        return 2
    rclpy.init(args=["c3bf_ros", *ros_args])
    try:
        node = C3BFNode(config)
    except Exception as exc:  # a bad ROS parameter override (ours: C3BFInputError; rclpy's: a type mismatch)
        print(f"c3bf: error: {exc}", file=sys.stderr)
        rclpy.shutdown()
        return 2

    def on_exit() -> None:
        if args.stats:
            _io.write_json(Path(args.stats), node.stats())

    spin_until_shutdown(node, on_exit)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
