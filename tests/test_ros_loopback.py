"""The ROS 2 loopback end-to-end test: five processes on a private ROS domain (c3bf.deploy.ros_demo).

The simulated TurtleBot (the ideal plant, the graph's /clock), the odometry relay, the obstacle replay of
``unicycle_crossing``, the planner and the filter node talk over loopback only. Sim time runs at twice real
time; every wait is bounded (c3bf.deploy.ros_demo).
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

pytest.importorskip("rclpy", reason="the ROS 2 loopback test needs rclpy (pip install 'c3bf[ros]')")

from c3bf.deploy.ros_core import RosConfig  # noqa: E402
from c3bf.deploy.ros_demo import run_ros_demo  # noqa: E402
from c3bf.models import make_model  # noqa: E402

pytestmark = pytest.mark.slow
SCALE = 2.0


def test_filter_node_brings_the_turtlebot_to_its_goal_without_collision(tmp_path, record_property):
    # a duration past the scenario's (35 s): the run ends 1 s after the goal, but a start-up or load stall
    # (stale data: the robot stops and goes on) must not cut it short
    m = run_ros_demo("unicycle_crossing", 60.0, time_scale=SCALE, workdir=tmp_path)
    print(f"loopback: filter callback latency p50 {m['latency_p50_ms']:.3f} ms, p99 {m['latency_p99_ms']:.3f} ms "
          f"(max {m['latency_max_ms']:.3f} ms), {m['commands_published']} commands, {m['stop_steps']} stop steps, "
          f"wall {m['wall_time_s']:.1f} s")
    record_property("latency_p50_ms", m["latency_p50_ms"])
    record_property("latency_p99_ms", m["latency_p99_ms"])
    assert m["goal_reached"] is True, m
    assert m["collided"] is False and m["min_clearance_m"] > 0, m
    # the crosser is timed to hit the robot: reaching the goal unharmed needs the filter to act
    assert m["modified_steps"] > 20, m
    assert m["commands_published"] > 0.8 * m["time_to_goal_s"] * 20, m
    assert m["commands_received"] > 0.8 * m["commands_published"], m
    assert math.isfinite(m["latency_p50_ms"]) and 0 < m["latency_p50_ms"] <= m["latency_p99_ms"]
    # the node published only filtered steps or stops for stale data (start-up; a starved process on a loaded
    # machine), never an exception, a refused step or an infeasible streak
    assert set(m["statuses"]) <= {"optimal", "relaxed", "infeasible", "skipped"}, m
    assert set(m["stop_reasons"]) <= {"stale_odometry", "stale_obstacles"}, m


def test_killed_odometry_publisher_makes_the_robot_stop(tmp_path):
    # killed at 4 s (sim): a start-up stall on a loaded machine (a stale-data stop, then the robot goes on) must
    # not leave it standing when the kill comes, or the check below tests nothing
    m = run_ros_demo("unicycle_crossing", duration=8.0, time_scale=SCALE, kill_odometry_at=4.0,
                     stop_at_goal=False, workdir=tmp_path)
    assert m["speed_at_kill"] > 0.05, m  # it was driving when its odometry died
    assert m["stop_reasons"].get("stale_odometry", 0) >= 1, m
    # stale after odom_stale_s, then the robot's own deceleration at a_max, plus two periods and 1 s (sim) for
    # a node starved on a loaded machine
    cfg, model = RosConfig(), make_model("unicycle")
    bound = cfg.odom_stale_s + m["speed_at_kill"] / model.params.a_max + 2 * cfg.period + 1.0
    assert m["stopped_after_kill_s"] is not None and m["stopped_after_kill_s"] <= bound, m
    assert m["final_speed"] < 1e-3, m


def _node_env(tmp_path):
    import os
    import random

    env = dict(os.environ, ROS_DOMAIN_ID=str(random.SystemRandom().randint(1, 100)),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_LOG_DIR=str(tmp_path / "log"))
    src = str(Path(__file__).resolve().parents[1] / "src")
    env["PYTHONPATH"] = os.pathsep.join([src, *filter(None, [env.get("PYTHONPATH")])])
    return env


def test_c3bf_ros_cli_starts_the_node_with_parameter_overrides_and_stops_on_sigterm(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    cfg = tmp_path / "node.toml"
    cfg.write_text('[filter]\nmargin = 0.02\n[control]\nrate = 10.0\n')
    stats = tmp_path / "stats.json"
    log = tmp_path / "node.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "c3bf", "ros", "--config", str(cfg), "--stats", str(stats),
                                 "--ros-args", "-p", "filter.gamma:=2.0"], env=_node_env(tmp_path), stdout=out,
                                stderr=subprocess.STDOUT)
        try:
            deadline = time.monotonic() + 60
            while b"c3bf filter:" not in log.read_bytes() and time.monotonic() < deadline and proc.poll() is None:
                time.sleep(0.1)
            time.sleep(1.0)  # a few 10 Hz steps without any input: stops
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=30) == 0, log.read_text()
        finally:
            if proc.poll() is None:
                proc.kill()
    text = log.read_text()
    assert "gamma 2, margin 0.02 m, 10 Hz" in text, text  # the ROS parameter overrode the file
    assert "stop: no odometry received yet" in text, text
    import json

    s = json.loads(stats.read_text())
    assert s["commands_published"] >= 3 and s["stop_reasons"] == {"stale_odometry": 1}, s


def test_c3bf_ros_cli_refuses_a_bad_override(tmp_path):
    import subprocess
    import sys

    cfg = tmp_path / "node.toml"
    cfg.write_text("[filter]\ngamma = 1.0\n")
    out = subprocess.run([sys.executable, "-m", "c3bf", "ros", "--config", str(cfg), "--ros-args", "-p",
                          "filter.gamma:=-1.0"], env=_node_env(tmp_path), capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "filter.gamma" in out.stderr, out.stderr


def test_node_tick_publishes_the_filtered_command_diagnostics_and_cones(monkeypatch, tmp_path):
    """The rclpy shell in-process: messages in through the callbacks, one timer step, the three messages out."""
    import random

    import rclpy
    from geometry_msgs.msg import Twist
    from nav_msgs.msg import Odometry
    from visualization_msgs.msg import Marker, MarkerArray

    from c3bf.deploy.ros import C3BFNode

    monkeypatch.setenv("ROS_DOMAIN_ID", str(random.SystemRandom().randint(1, 100)))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("ROS_LOG_DIR", str(tmp_path / "log"))
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        node = C3BFNode(RosConfig(margin=0.02), context=ctx)
        sent = {"cmd": [], "diag": [], "cones": []}
        node.pub_cmd.publish = sent["cmd"].append
        node.pub_diag.publish = sent["diag"].append
        node.pub_cones.publish = sent["cones"].append
        od = Odometry()
        od.pose.pose.orientation.w = 1.0
        od.twist.twist.linear.x = 0.2
        node._on_odom(od)
        ref = Twist()
        ref.linear.x = 0.2
        node._on_reference(ref)
        arr = MarkerArray()
        mk = Marker()
        mk.header.frame_id, mk.ns, mk.id, mk.type = "odom", "obs", 3, Marker.CYLINDER
        mk.pose.position.x, mk.scale.x, mk.scale.y = 0.8, 0.5, 0.5
        arr.markers.append(mk)
        node._on_obstacles(arr)
        node._tick()
        (cmd,), (diag,), (cones,) = sent["cmd"], sent["diag"], sent["cones"]
        assert 0 <= cmd.linear.x < 0.2  # the filter brakes in front of the obstacle
        values = {kv.key: kv.value for kv in diag.status[0].values}
        assert values["status"] == "optimal" and values["stopped"] == "false" and values["active"] == "obs/3"
        assert float(values["h/obs/3"]) < 1.0 and float(values["solve_time_us"]) > 0
        kinds = [(m.ns, m.type, m.action) for m in cones.markers]
        assert kinds == [("", 0, Marker.DELETEALL), ("c3bf/cone", Marker.LINE_LIST, Marker.ADD),
                         ("c3bf/radius", Marker.CYLINDER, Marker.ADD)]
        disc = cones.markers[2]
        r = 0.25 + node.core.model.params.radius + 0.02  # the radius the constraint enforces
        assert disc.scale.x == pytest.approx(2 * r) and disc.pose.position.x == pytest.approx(0.8)
        assert len(cones.markers[1].points) == 4
        assert node.stats()["commands_published"] == 1 and node.stats()["modified_steps"] == 1
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
