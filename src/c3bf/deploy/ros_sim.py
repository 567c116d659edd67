"""The simulated robot graph of ``c3bf ros-demo`` and the loopback test (extra ``ros``).

Four small nodes, each its own process (``python -m c3bf.deploy.ros_sim ROLE --scenario NAME ...``),
around the filter node (:mod:`c3bf.deploy.ros`):

``plant``
    The simulated robot: the scenario's robot on a plant of :mod:`c3bf.sim.plants` (``ideal``, the
    model's own dynamics with RK4, or ``mujoco``), driven by velocity commands on ``cmd_vel`` like a
    TurtleBot3: each plant step of ``dt`` its low-level controller applies
    ``a = clip((v_cmd - v) / dt, +-a_max)`` and ``alpha = clip((omega_cmd - omega) / dt, +-alpha_max)``
    (unicycle; the car: ``a`` likewise and ``beta = asin(clip(omega_cmd l_r / v_cmd))``), i.e. it reaches
    the commanded velocity as fast as its acceleration limits allow. Before the first command it holds
    the scenario's initial velocity. It is the clock of the graph: it publishes ``/clock`` (ROS sim time)
    every plant step, paced at ``time_scale`` times real time, and its true state as
    ``nav_msgs/Odometry`` on ``sim/ground_truth`` at 50 Hz sim time. It measures the true clearance to
    the scripted obstacles and the goal, and writes them (JSON) at the end.
``relay``
    The odometry publisher (in place of the robot's odometry or a motion-capture bridge): republishes
    ``sim/ground_truth`` on ``odom``. Killing it is the "odometry publisher died" case.
``obstacles``
    Replays the scenario's scripted obstacles, ``c(t) = c_0 + c_dot t`` in sim time, as a
    ``MarkerArray`` of ``CYLINDER`` markers (diameter ``2 max(radius, axes)``) at twice the control rate.
``reference``
    The planner: a velocity reference toward the scenario's goal on ``cmd_vel_ref``,
    ``v_ref = min(V, k_g d) max(cos e, 0)``, ``omega_ref = clip(k_e e, +-omega_max)`` with ``d`` the
    distance of the reference point to the goal, ``e = wrap(atan2(goal - p) - theta)``,
    ``k_g = max(0.25, V / 2)`` 1/s, ``k_e = 2`` 1/s; zero within 5 cm of the goal (a velocity task: the target
    speed, ``e`` the heading error to its direction). It knows nothing of obstacles.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from c3bf import _io
from c3bf.deploy.ros import odometry_numbers, require_rclpy, spin_until_shutdown
from c3bf.deploy.ros_core import MARKER_CYLINDER, quaternion_from_yaw

try:
    import rclpy
    from geometry_msgs.msg import Twist
    from rclpy.clock import Clock as SteadyClock, ClockType
    from nav_msgs.msg import Odometry
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock
    from visualization_msgs.msg import Marker, MarkerArray
except ImportError:  # pragma: no cover - require_rclpy() says what is missing
    Node = object  # type: ignore[misc,assignment]

__all__ = ["ROLES", "main", "planner_reference", "check_demo_scenario", "GROUND_TRUTH"]

ROLES = ("plant", "relay", "obstacles", "reference")
#: the plant's true-state topic (the relay republishes it on ``odom``)
GROUND_TRUTH = "sim/ground_truth"
#: ground-truth / odometry rate, Hz of sim time
ODOM_RATE = 50.0


def _time_msg(t: float) -> Any:
    from builtin_interfaces.msg import Time

    sec = int(math.floor(t))
    return Time(sec=sec, nanosec=min(int(round((t - sec) * 1e9)), 999_999_999))


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def planner_reference(position: Sequence[float], theta: float, goal: Sequence[float] | None, speed: float,
                      omega_max: float, velocity: Sequence[float] | None = None, k_goal: float | None = None,
                      k_heading: float = 2.0, stop_radius: float = 0.05) -> tuple[float, float]:
    """The demo planner's ``(v_ref, omega_ref)`` (module docstring), m/s and rad/s.

    With no ``goal``, the target ``velocity`` (m/s) is held: ``e`` is the heading error to its
    direction and ``v_ref = |velocity| max(cos e, 0)``.
    """
    if goal is None:
        vx, vy = velocity if velocity is not None else (0.0, 0.0)
        e = _wrap(math.atan2(vy, vx) - theta)
        return math.hypot(vx, vy) * max(math.cos(e), 0.0), min(omega_max, max(-omega_max, k_heading * e))
    if k_goal is None:
        k_goal = max(0.25, 0.5 * speed)
    dx, dy = goal[0] - position[0], goal[1] - position[1]
    d = math.hypot(dx, dy)
    if d <= stop_radius:
        return 0.0, 0.0
    e = _wrap(math.atan2(dy, dx) - theta)
    v = min(speed, k_goal * d) * max(math.cos(e), 0.0)
    return v, min(omega_max, max(-omega_max, k_heading * e))


def check_demo_scenario(sc: Any) -> None:
    """Refuse a scenario the graph cannot replay: one robot, unicycle or bicycle (C3BFInputError)."""
    from c3bf.errors import C3BFInputError

    if len(sc.agents) != 1 or sc.agents[0].model not in ("unicycle", "bicycle"):
        raise C3BFInputError(f"ros-demo: expected a scenario with one unicycle or bicycle robot, got {sc.name} "
                             f"({len(sc.agents)} robot(s), model {sc.agents[0].model})")


def _scenario(name: str):
    from c3bf.scenarios import load_scenario

    sc = load_scenario(name)
    check_demo_scenario(sc)
    return sc, sc.agents[0]


def _sim_time_node(name: str) -> Any:
    from rclpy.parameter import Parameter

    return Node(name, parameter_overrides=[Parameter("use_sim_time", Parameter.Type.BOOL, True)])


def _now(node: Any) -> float:
    return node.get_clock().now().nanoseconds * 1e-9


def _serve(node: Any, args: argparse.Namespace, matched: list[tuple[Any, int]]) -> None:
    """Spin until SIGTERM/SIGINT; write ``args.ready`` once every ``(endpoint, n)`` has ``n`` matched peers.

    An endpoint is a publisher (its matched subscriptions count) or a subscription (its matched
    publishers): DDS matching, not the graph cache, so a message sent then is delivered.
    """
    state = {"ready": not args.ready}

    def count(e: Any) -> int:
        return e.get_subscription_count() if hasattr(e, "get_subscription_count") else e.get_publisher_count()

    def check() -> None:
        if not state["ready"] and all(count(e) >= n for e, n in matched):
            _io.write_json(Path(args.ready), {"node": node.get_name()})
            state["ready"] = True

    node.create_timer(0.05, check, clock=SteadyClock(clock_type=ClockType.STEADY_TIME))
    spin_until_shutdown(node)


# ------------------------------------------------------------------ plant
def run_plant(args: argparse.Namespace) -> int:
    from c3bf.models import make_model
    from c3bf.sim.plants import make_plant

    sc, agent = _scenario(args.scenario)
    model = make_model(agent.model, **agent.params)
    radius = agent.radius if agent.radius is not None else model.default_radius
    plant = make_plant(args.plant, model, **({"dt": sc.dt} if args.plant == "ideal" else {}))
    plant.reset(np.array(agent.state, dtype=float), sc.obstacles)
    dt = sc.dt
    duration = args.duration if args.duration is not None else sc.duration
    goal = agent.reference.goal
    tol = agent.reference.tolerance
    x = plant.state()
    cmd = {"v": float(x[3]), "w": float(x[4]) if model.name == "unicycle" else 0.0, "n": 0}

    node = Node("c3bf_sim_plant")
    pub_clock = node.create_publisher(Clock, "/clock", 10)
    pub_gt = node.create_publisher(Odometry, GROUND_TRUTH, 10)

    def on_cmd(msg: Any) -> None:
        cmd["v"], cmd["w"], cmd["n"] = float(msg.linear.x), float(msg.angular.z), cmd["n"] + 1

    sub_cmd = node.create_subscription(Twist, "cmd_vel", on_cmd, 10)

    # wait until the graph is connected, bounded in time: the plant's own endpoints matched (the clock
    # to the filter, the obstacle replay and the planner; the true state to the relay; cmd_vel to the
    # filter) and the other simulated nodes ready (their publishers matched: the relay's odom to the
    # filter and the planner, the obstacles and the reference to the filter)
    need = {"clock": (pub_clock.get_subscription_count, 3), "ground truth": (pub_gt.get_subscription_count, 1),
            "cmd_vel": (sub_cmd.get_publisher_count, 1)}
    deadline = time.monotonic() + args.startup_timeout
    while True:
        missing = [k for k, (count, n) in need.items() if count() < n]
        missing += [f"ready file {f}" for f in args.wait_for if not Path(f).exists()]
        if not missing:
            break
        if time.monotonic() > deadline:
            print(f"plant: graph not connected after {args.startup_timeout} s: missing {missing}", file=sys.stderr)
            node.destroy_node()
            rclpy.shutdown()
            return 3
        rclpy.spin_once(node, timeout_sec=0.05)

    rec: dict[str, Any] = {"min_clearance_m": math.inf, "collided": False, "goal_reached": False,
                           "time_to_goal_s": None, "samples": []}
    odom_every = max(1, int(round(1.0 / (ODOM_RATE * dt))))
    wall0 = time.time()
    mono0 = time.monotonic()
    _io.write_json(Path(args.started), {"wall": wall0})
    t, k, goal_time = 0.0, 0, None
    stopping = {"flag": False}

    import signal

    signal.signal(signal.SIGTERM, lambda *a: stopping.__setitem__("flag", True))
    try:
        beta = 0.0
        while t < duration - 1e-9 and not stopping["flag"]:
            # publish the clock and (at ODOM_RATE) the true state at time t, from t = 0 on
            clock = Clock()
            clock.clock = _time_msg(t)
            pub_clock.publish(clock)
            if k % odom_every == 0:
                od = Odometry()
                od.header.stamp = clock.clock
                od.header.frame_id, od.child_frame_id = "odom", "base_footprint"
                od.pose.pose.position.x, od.pose.pose.position.y = float(x[0]), float(x[1])
                qx, qy, qz, qw = quaternion_from_yaw(float(x[2]))
                o = od.pose.pose.orientation
                o.x, o.y, o.z, o.w = qx, qy, qz, qw
                od.twist.twist.linear.x = float(x[3])
                od.twist.twist.angular.z = float(x[4]) if model.name == "unicycle" else float(
                    x[3] * math.sin(beta) / model.params.l_r)
                pub_gt.publish(od)
                rec["samples"].append([time.time(), t, float(x[3]), cmd["v"], cmd["w"]])
            # the robot's velocity controller, then one plant step
            v, w = float(x[3]), float(x[4]) if model.name == "unicycle" else 0.0
            p = model.params
            a = min(p.a_max, max(-p.a_max, (cmd["v"] - v) / dt))
            if model.name == "unicycle":
                u2 = min(p.alpha_max, max(-p.alpha_max, (cmd["w"] - w) / dt))
            else:
                ratio = cmd["w"] * p.l_r / cmd["v"] if abs(cmd["v"]) > 1e-6 else 0.0
                u2 = beta = float(np.clip(math.asin(min(1.0, max(-1.0, ratio))), model.u_min[1], model.u_max[1]))
            plant.step([a, u2], dt)
            x = plant.state()
            t, k = (k + 1) * dt, k + 1
            pos = model.position(x)
            for ob in sc.obstacles:
                clr = ob.at(t).clearance(pos, radius)
                rec["min_clearance_m"] = min(rec["min_clearance_m"], clr)
            rec["collided"] = rec["collided"] or rec["min_clearance_m"] < 0
            if goal is not None and not rec["goal_reached"] and math.dist(pos, goal) <= tol:
                rec["goal_reached"], rec["time_to_goal_s"], goal_time = True, t, t
            if goal_time is not None and args.stop_at_goal and t >= goal_time + 1.0:
                break
            # pace to time_scale x real time, serving callbacks meanwhile
            target = mono0 + t / args.time_scale
            while True:
                rest = target - time.monotonic()
                if rest <= 0:
                    rclpy.spin_once(node, timeout_sec=0.0)
                    break
                rclpy.spin_once(node, timeout_sec=rest)
    finally:
        rec.update(sim_time_s=t, wall_time_s=time.time() - wall0, commands_received=cmd["n"],
                   final_state=[float(e) for e in x], wall0=wall0, dt=dt)
        _io.write_json(Path(args.out), rec)
        node.destroy_node()
        rclpy.shutdown()
    return 0


# ------------------------------------------------------------------ relay
def run_relay(args: argparse.Namespace) -> int:
    node = Node("c3bf_sim_odometry")
    pub = node.create_publisher(Odometry, "odom", 10)
    sub = node.create_subscription(Odometry, GROUND_TRUTH, pub.publish, 10)
    _serve(node, args, [(pub, 2), (sub, 1)])  # odom to the filter and the planner
    return 0


# ------------------------------------------------------------------ obstacles
def run_obstacles(args: argparse.Namespace) -> int:
    sc, _ = _scenario(args.scenario)
    node = _sim_time_node("c3bf_sim_obstacles")
    pub = node.create_publisher(MarkerArray, "obstacles", 10)

    def tick() -> None:
        t = _now(node)
        arr = MarkerArray()
        for k, ob in enumerate(sc.obstacles):
            c = ob.at(t).center
            m = Marker()
            m.header.frame_id, m.header.stamp = "odom", _time_msg(t)
            m.ns, m.id, m.type, m.action = "scenario", k, MARKER_CYLINDER, Marker.ADD
            m.pose.position.x, m.pose.position.y = float(c[0]), float(c[1])
            m.pose.orientation.w = 1.0
            size = 2.0 * float(ob.radius if ob.radius is not None else max(ob.axes))
            m.scale.x = m.scale.y = size
            m.scale.z = 0.3
            m.color.r, m.color.a = 0.8, 1.0
            arr.markers.append(m)
        pub.publish(arr)

    node.create_timer(0.5 / sc.control_rate, tick)  # twice the control rate: fresh at the filter's first step
    _serve(node, args, [(pub, 1)])
    return 0


# ------------------------------------------------------------------ reference
def run_reference(args: argparse.Namespace) -> int:
    from c3bf.models import make_model

    sc, agent = _scenario(args.scenario)
    model = make_model(agent.model, **agent.params)
    goal, velocity = agent.reference.goal, agent.reference.velocity
    speed = agent.reference.speed or model.params.v_max
    omega_max = model.limit_values().get("omega_max", 1.0)
    node = _sim_time_node("c3bf_sim_planner")
    pub = node.create_publisher(Twist, "cmd_vel_ref", 10)
    state: dict[str, Any] = {}

    def on_odom(msg: Any) -> None:
        state["odom"] = odometry_numbers(msg)

    def tick() -> None:
        if "odom" not in state:
            return
        x, y, yaw, vx, _vy, wz = state["odom"]
        xs = [x, y, yaw, vx, wz] if model.name == "unicycle" else [x, y, yaw, vx]
        v, w = planner_reference(model.position(np.array(xs)), yaw, goal, speed, omega_max, velocity)
        msg = Twist()
        msg.linear.x, msg.angular.z = v, w
        pub.publish(msg)

    sub = node.create_subscription(Odometry, "odom", on_odom, 10)
    node.create_timer(1.0 / sc.control_rate, tick)
    _serve(node, args, [(pub, 1), (sub, 1)])
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m c3bf.deploy.ros_sim ROLE --scenario NAME [options] [--ros-args ...]``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args: list[str] = []
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        argv, ros_args = argv[:i], argv[i:]
    ap = argparse.ArgumentParser(prog="python -m c3bf.deploy.ros_sim")
    ap.add_argument("role", choices=ROLES)
    ap.add_argument("--scenario", default="unicycle_crossing")
    ap.add_argument("--plant", default="ideal")
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--time-scale", type=float, default=1.0)
    ap.add_argument("--stop-at-goal", action="store_true")
    ap.add_argument("--startup-timeout", type=float, default=30.0)
    ap.add_argument("--out", default="plant.json")
    ap.add_argument("--started", default="started.json")
    ap.add_argument("--ready", default=None, help="write this file once the node's endpoints are matched")
    ap.add_argument("--wait-for", nargs="*", default=[], help="plant: ready files to wait for before the clock")
    args = ap.parse_args(argv)
    require_rclpy()
    rclpy.init(args=["c3bf_sim", *ros_args])
    return {"plant": run_plant, "relay": run_relay, "obstacles": run_obstacles,
            "reference": run_reference}[args.role](args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
