"""The ROS 2 loopback end-to-end test: five processes on a private ROS domain (c3bf.deploy.ros_demo).

The simulated TurtleBot (the ideal plant, the graph's /clock), the odometry relay, the obstacle replay of
``unicycle_crossing``, the planner and the filter node talk over loopback only. Sim time runs at twice real
time; every wait is bounded (c3bf.deploy.ros_demo).
"""

from __future__ import annotations

import math

import pytest

pytest.importorskip("rclpy", reason="the ROS 2 loopback test needs rclpy (pip install 'c3bf[ros]')")

from c3bf.deploy.ros_core import RosConfig  # noqa: E402
from c3bf.deploy.ros_demo import run_ros_demo  # noqa: E402
from c3bf.models import make_model  # noqa: E402

pytestmark = pytest.mark.slow
SCALE = 2.0


def test_filter_node_brings_the_turtlebot_to_its_goal_without_collision(tmp_path, record_property):
    m = run_ros_demo("unicycle_crossing", time_scale=SCALE, workdir=tmp_path)
    print(f"loopback: filter callback latency p50 {m['latency_p50_ms']:.3f} ms, p99 {m['latency_p99_ms']:.3f} ms "
          f"(max {m['latency_max_ms']:.3f} ms), {m['commands_published']} commands, wall {m['wall_time_s']:.1f} s")
    record_property("latency_p50_ms", m["latency_p50_ms"])
    record_property("latency_p99_ms", m["latency_p99_ms"])
    assert m["goal_reached"] is True, m
    assert m["collided"] is False and m["min_clearance_m"] > 0, m
    # the crosser is timed to hit the robot: reaching the goal unharmed needs the filter to act
    assert m["modified_steps"] > 20, m
    assert m["commands_published"] > 0.8 * m["time_to_goal_s"] * 20, m
    assert m["commands_received"] > 0.8 * m["commands_published"], m
    assert math.isfinite(m["latency_p50_ms"]) and 0 < m["latency_p50_ms"] <= m["latency_p99_ms"]
    # the node published only filtered steps or start-up stops (no stale data, no failure on the way)
    assert set(m["statuses"]) <= {"optimal", "relaxed", "infeasible", "skipped"}, m
    assert m["stop_steps"] <= 3, m


def test_killed_odometry_publisher_makes_the_robot_stop(tmp_path):
    m = run_ros_demo("unicycle_crossing", duration=5.0, time_scale=SCALE, kill_odometry_at=2.5,
                     stop_at_goal=False, workdir=tmp_path)
    assert m["speed_at_kill"] > 0.05, m  # it was driving when its odometry died
    assert m["stop_reasons"].get("stale_odometry", 0) >= 1, m
    # stale after odom_stale_s, then the robot's own deceleration from ~0.15 m/s at a_max, plus two periods
    cfg, model = RosConfig(), make_model("unicycle")
    bound = cfg.odom_stale_s + m["speed_at_kill"] / model.params.a_max + 2 * cfg.period + 0.2
    assert m["stopped_after_kill_s"] is not None and m["stopped_after_kill_s"] <= bound, m
    assert m["final_speed"] < 1e-3, m
