"""The ROS-free logic of the ROS 2 node (c3bf.deploy.ros_core), tested without rclpy."""

from __future__ import annotations

import math
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest

import c3bf
from c3bf.deploy.ros_core import (
    ACTION_ADD, ACTION_DELETEALL, MARKER_CUBE, MARKER_CYLINDER, MARKER_SPHERE, STOP_CAUSES, Command, FilterCore,
    MarkerData, MarkerTracker, RosConfig, cone_lines, load_config, quaternion_from_yaw, summarize_latencies,
    yaw_from_quaternion,
)
from c3bf.deploy.ros_demo import demo_config, toml_dumps
from c3bf.errors import C3BFInputError


def marker(x, y, *, mid=0, stamp=0.0, kind=MARKER_CYLINDER, d=0.5, frame="odom", action=ACTION_ADD, ns="obs"):
    return MarkerData(ns, mid, kind, action, x, y, d, d, frame, stamp)


def ready_core(config=None, *, v=0.15, ref=(0.15, 0.0), obstacles=(), t=0.0, **kw):
    """A core with fresh odometry (robot at the origin heading +x), reference and obstacles at time t."""
    core = FilterCore(config or RosConfig(), **kw)
    assert core.on_odometry(t, 0.0, 0.0, 0.0, v, 0.0)
    assert core.on_reference(t, *ref)
    assert core.on_obstacles(t, list(obstacles))
    return core


# ------------------------------------------------------------------ configuration
def test_config_defaults_and_round_trip(tmp_path):
    cfg = RosConfig.from_mapping({"filter": {"gamma": 2.0, "margin": 0.02}, "control": {"rate": 25.0},
                                  "robot": {"params": {"v_max": 0.2}}})
    assert cfg.gamma == 2.0 and cfg.margin == 0.02 and cfg.period == pytest.approx(0.04)
    assert cfg.gains == (25.0, 25.0)  # default k = 1/T: transparent when nothing is active
    assert RosConfig.from_mapping({"control": {"reference_gain": [1.0, 2.0]}}).gains == (1.0, 2.0)
    path = tmp_path / "node.toml"
    path.write_text(toml_dumps(cfg.to_mapping()))
    assert load_config(path) == cfg
    flat = cfg.flat()
    assert flat["filter.gamma"] == 2.0 and flat["robot.params.v_max"] == 0.2 and flat["agents.topics"] == []
    assert cfg.with_flat({"filter.gamma": 3.0, "robot.params.v_max": 0.1}).gamma == 3.0


@pytest.mark.parametrize("data, needle", [
    ({"filtre": {}}, "filtre"),
    ({"filter": {"gama": 1.0}}, "filter.gama"),
    ({"robot": {"model": "quadrotor"}}, "robot.model"),
    ({"filter": {"gamma": -1.0}}, "filter.gamma"),
    ({"control": {"rate": 0}}, "control.rate"),
    ({"control": {"reference_gain": [1.0, 0.0]}}, "control.reference_gain"),
    ({"safety": {"odom_stale_s": float("nan")}}, "safety.odom_stale_s"),
    ({"safety": {"max_infeasible": 1.5}}, "safety.max_infeasible"),
    ({"topics": {"cmd_vel": ""}}, "topics.cmd_vel"),
    ({"agents": {"topics": ["ok", 3]}}, "agents.topics"),
    ({"robot": {"params": {"v_maxx": 1.0}}}, "robot.params"),
    ({"filter": {"barrier": "nope"}}, "filter"),
    ({"filter": {"weights": [1.0, -1.0]}}, "filter"),
    ({"filter": {"weights": [1.0, "a"]}}, "filter.weights"),
])
def test_config_refuses_bad_values_naming_the_key(data, needle):
    with pytest.raises(C3BFInputError, match=needle.replace(".", r"\.")):
        RosConfig.from_mapping(data, "node.toml")


def test_load_config_bad_toml_and_missing_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[filter\n")
    with pytest.raises(C3BFInputError, match="valid TOML"):
        load_config(bad)
    with pytest.raises(C3BFInputError, match="readable"):
        load_config(tmp_path / "missing.toml")
    with pytest.raises(C3BFInputError, match="section.key"):
        RosConfig().with_flat({"gamma": 1.0})


def test_demo_config_takes_the_scenarios_filter():
    from c3bf.scenarios import load_scenario

    sc = load_scenario("unicycle_crossing")
    cfg = demo_config(sc)
    assert (cfg.model, cfg.barrier, cfg.gamma, cfg.margin, cfg.rate) == ("unicycle", "c3bf", 1.0, 0.02, 20.0)


# ------------------------------------------------------------------ message numbers
@pytest.mark.parametrize("yaw", [0.0, 0.3, -2.0, math.pi - 1e-9, 3.0])
def test_yaw_quaternion_round_trip(yaw):
    assert yaw_from_quaternion(*quaternion_from_yaw(yaw)) == pytest.approx(yaw, abs=1e-12)


def test_odometry_becomes_the_model_state():
    core = FilterCore(RosConfig())
    assert core.on_odometry(1.0, 1.0, 2.0, 0.5, 0.1, -0.2)
    assert core.state == (1.0, 2.0, 0.5, 0.1, -0.2)
    car = FilterCore(RosConfig(model="bicycle"))
    assert car.on_odometry(1.0, 1.0, 2.0, 0.5, 0.7, 0.3)
    assert car.state == (1.0, 2.0, 0.5, 0.7)


def test_non_finite_messages_are_dropped_and_make_the_topic_stale():
    cfg = RosConfig()
    core = ready_core(cfg)
    assert not core.on_odometry(0.4, float("nan"), 0.0, 0.0, 0.1, 0.0)
    assert core.state == (0.0, 0.0, 0.0, 0.15, 0.0)  # the last good state is kept
    cmd = core.step(0.6)  # no good odometry since t = 0
    assert cmd.stopped and cmd.cause == "stale_odometry" and "non-finite" in cmd.reason
    assert not core.on_reference(0.6, float("inf"), 0.0) and core.rejected == 2
    core.on_odometry(0.7, 0.0, 0.0, 0.0, 0.1, 0.0)  # a good message clears the odometry's rejection
    assert "odometry" not in core.rejections and "reference" in core.rejections


def test_marker_tracker_shapes_and_finite_difference_velocity():
    tr = MarkerTracker("odom")
    tr.update([marker(2.0, -1.3, stamp=1.0), marker(0.0, 3.0, mid=1, kind=MARKER_CUBE, d=0.6),
               marker(5.0, 5.0, mid=2, kind=MARKER_SPHERE, d=1.0), MarkerData("t", 9, 9, 0, 0, 0, 1, 1)], 1.0)
    assert tr.ignored == 1  # a TEXT marker is no obstacle
    a, b, c = tr.obstacles
    assert a.radius == pytest.approx(0.25) and list(a.velocity) == [0.0, 0.0]  # first sighting: at rest
    assert b.radius == pytest.approx(0.5 * math.hypot(0.6, 0.6))  # a cube is enclosed by its circle
    assert c.radius == pytest.approx(0.5)
    tr.update([marker(2.0, -1.28, stamp=1.2), marker(0.3, 3.0, mid=1, kind=MARKER_CUBE, d=0.6)], 1.25)
    a, b = tr.obstacles  # each message is the whole set: marker 2 is gone
    assert a.velocity == pytest.approx([0.0, 0.1])  # over the stamps (0.2 s), not the receipt times
    assert b.velocity == pytest.approx([0.3 / 0.25, 0.0])  # zero stamp: the receipt times
    tr.update([marker(2.0, -1.28, stamp=1.2)], 1.3)  # the same stamp again: velocity kept
    assert tr.obstacles[0].velocity == pytest.approx([0.0, 0.1])
    tr.update([MarkerData("", 0, 0, ACTION_DELETEALL, 0, 0, 0, 0), marker(1.0, 1.0, mid=7)], 1.4)
    assert [o.name for o in tr.obstacles] == ["obs/7"]


def test_marker_in_another_frame_is_rejected_and_the_obstacles_go_stale():
    cfg = RosConfig()
    core = ready_core(cfg, obstacles=[marker(2.0, 0.0)])
    assert not core.on_obstacles(0.3, [marker(2.0, 0.0, frame="map")])
    assert core.tracker.obstacles[0].center.tolist() == [2.0, 0.0]
    core.on_odometry(0.5, 0.0, 0.0, 0.0, 0.15, 0.0)
    cmd = core.step(0.55)
    assert cmd.stopped and cmd.cause == "stale_obstacles" and "'map'" in cmd.reason


def test_agent_velocity_is_rotated_into_the_world_frame():
    core = FilterCore(RosConfig(agent_topics=("robot2/odom",), agent_radius=0.2))
    assert core.on_agent(0, 0.0, 1.0, 1.0, math.pi / 2, 0.3, 0.1)
    ob = core.agents[0]
    assert ob.velocity == pytest.approx([-0.1, 0.3]) and ob.radius == 0.2


# ------------------------------------------------------------------ reference and command
def test_reference_p_law_is_transparent_without_obstacles():
    cfg = RosConfig()
    core = ready_core(cfg, v=0.1, ref=(0.12, 0.3))
    cmd = core.step(0.05)
    assert not cmd.stopped and cmd.status == "optimal" and not cmd.modified
    assert cmd.u_ref == pytest.approx((20.0 * 0.02, 20.0 * 0.3))
    assert (cmd.linear_x, cmd.angular_z) == pytest.approx((0.12, 0.3))  # v + a T = v_ref


def test_command_integrates_within_the_limits():
    cfg = RosConfig()
    core = ready_core(cfg, v=0.0, ref=(5.0, 50.0))
    cmd = core.step(0.05)
    p = core.model.params
    assert cmd.linear_x == pytest.approx(p.a_max * cfg.period)  # the acceleration bound, not the jump
    assert cmd.angular_z == pytest.approx(p.alpha_max * cfg.period)
    assert core.velocity_command((0, 0, 0, 0.2, 2.8), (1.0, 6.0)) == (p.v_max, p.omega_max, None)


def test_bicycle_reference_and_command():
    core = ready_core(RosConfig(model="bicycle", rate=10.0), v=1.0, ref=(1.0, 0.5))
    p = core.model.params
    assert core.reference_input(core.state, 1.0, 0.5) == pytest.approx((0.0, math.asin(0.5 * p.l_r)))
    assert core.reference_input(core.state, 0.0, 0.5) == (-10.0, 0.0)  # no slip reference at standstill
    cmd = core.step(0.05)
    beta = cmd.u[1]
    assert cmd.angular_z == pytest.approx(cmd.linear_x * math.sin(beta) / p.l_r)
    assert cmd.steering == pytest.approx(float(core.model.slip_to_steering(beta)))


def test_filter_acts_on_an_obstacle_in_the_way():
    """Straight at a static obstacle: the filter brakes and says which constraint is active."""
    core = ready_core(RosConfig(margin=0.02), v=0.2, ref=(0.2, 0.0), obstacles=[marker(0.8, 0.0)])
    cmd = core.step(0.05)
    assert cmd.modified and cmd.linear_x < 0.2 and cmd.active == (0,) and cmd.names == ("obs/0",)
    # the same numbers as calling the filter directly
    filt = c3bf.SafetyFilter(c3bf.make_model("unicycle"), "c3bf", margin=0.02)
    u, info = filt([0, 0, 0, 0.2, 0], list(cmd.u_ref), [c3bf.Obstacle(center=[0.8, 0.0], radius=0.25)])
    assert cmd.u == pytest.approx(tuple(u)) and cmd.h == pytest.approx(tuple(info.h))


def test_stale_reference_becomes_a_filtered_zero_velocity_reference():
    core = ready_core(RosConfig())
    core.on_odometry(0.6, 0.0, 0.0, 0.0, 0.15, 0.0)
    core.on_obstacles(0.6, [])
    cmd = core.step(0.7)
    assert not cmd.stopped and cmd.flags == ("reference_stale",) and cmd.u_ref[0] == pytest.approx(-20 * 0.15)


# ------------------------------------------------------------------ stop rules
def test_stop_before_any_data_and_on_stale_odometry():
    cfg = RosConfig(odom_stale_s=0.3)
    core = FilterCore(cfg)
    first = core.step(0.0)
    assert first.stopped and (first.linear_x, first.angular_z) == (0.0, 0.0) and "no odometry" in first.reason
    core = ready_core(cfg)
    assert not core.step(0.29).stopped
    core.on_obstacles(0.3, [])
    cmd = core.step(0.31)
    assert cmd.stopped and cmd.cause == "stale_odometry" and "limit 0.3 s" in cmd.reason
    assert (cmd.linear_x, cmd.angular_z) == (0.0, 0.0) and cmd.status == "skipped"
    core.on_odometry(0.4, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert not core.step(0.41).stopped  # fresh data: filtered commands again


def test_stop_on_stale_obstacles_and_agents_but_not_without_an_obstacle_topic():
    core = ready_core(RosConfig(obstacles_stale_s=0.2))
    core.on_odometry(0.25, 0.0, 0.0, 0.0, 0.15, 0.0)
    assert core.step(0.25).cause == "stale_obstacles"
    no_topic = RosConfig(topics={**RosConfig().topics, "obstacles": ""})
    core = FilterCore(no_topic)
    core.on_odometry(0.0, 0.0, 0.0, 0.0, 0.15, 0.0)
    assert not core.step(0.1).stopped
    core = ready_core(RosConfig(agent_topics=("r2/odom",)))
    assert core.step(0.1).cause == "stale_agent"
    core.on_agent(0, 0.1, 3.0, 0.0, 0.0, 0.0, 0.0)
    cmd = core.step(0.15)
    assert not cmd.stopped and cmd.names == ("r2/odom",)


def _fake_info(status):
    return SimpleNamespace(status=status, modified=True, terms=(), active=np.zeros(0, bool), solve_time_s=1e-5)


def test_stop_on_an_exception_in_the_filter():
    def broken(x, u_ref, obstacles):
        raise RuntimeError("solver exploded")

    cmd = ready_core(filter_fn=broken).step(0.05)
    assert cmd.stopped and cmd.cause == "exception" and "solver exploded" in cmd.reason


def test_stop_on_status_error_never_publishes_the_unfiltered_reference():
    """status "error" returns clip(u_ref): publishing its integration would be an unfiltered command."""
    cmd = ready_core(filter_fn=lambda x, u, o: (np.array(u), _fake_info("error"))).step(0.05)
    assert cmd.stopped and cmd.cause == "filter_error" and (cmd.linear_x, cmd.angular_z) == (0.0, 0.0)


def test_stop_after_more_than_max_infeasible_consecutive_steps():
    statuses = iter(["infeasible"] * 3 + ["optimal"] + ["infeasible"] * 3)
    core = ready_core(RosConfig(max_infeasible=2),
                      filter_fn=lambda x, u, o: (np.array([-0.1, 0.0]), _fake_info(next(statuses))))
    got = [core.step(0.01 * k) for k in range(7)]
    assert [c.stopped for c in got] == [False, False, True, False, False, False, True]
    assert got[2].cause == "infeasible" and "3 consecutive" in got[2].reason
    assert got[0].linear_x == pytest.approx(0.15 - 0.1 * 0.05)  # the fallback's input, integrated


def test_stop_causes_are_documented():
    assert set(STOP_CAUSES) >= {"stale_odometry", "stale_obstacles", "stale_agent", "exception", "filter_error",
                                "infeasible"}
    assert Command.stop("exception", "x").cause == "exception"


def test_step_never_raises_or_publishes_nan_on_odd_obstacles():
    """Robot inside an inflated obstacle and an obstacle exactly on the robot: a command, no NaN."""
    core = ready_core(obstacles=[marker(0.1, 0.0), marker(0.05, 0.0, mid=1, d=0.0), marker(0.06, 0.0, mid=2)])
    for k in range(3):
        cmd = core.step(0.01 * k)
        assert math.isfinite(cmd.linear_x) and math.isfinite(cmd.angular_z)
        assert all(math.isfinite(h) for h in cmd.h)


# ------------------------------------------------------------------ cones and helpers
def test_cone_lines_touch_the_enforced_circle():
    apex, t1, t2 = cone_lines((0.5, 0.2), (2.0, 1.0), 0.6)
    c = np.array([2.5, 1.2])
    for t in (t1, t2):
        t = np.array(t)
        assert np.linalg.norm(t - c) == pytest.approx(0.6)  # on the circle
        assert (t - np.array(apex)) @ (t - c) == pytest.approx(0.0, abs=1e-12)  # tangent there
    assert cone_lines((0, 0), (0.1, 0.0), 0.5) == ((0.0, 0.0),)  # inside: only the apex


def test_cone_marker_data_uses_the_radius_the_filter_enforces():
    core = ready_core(RosConfig(margin=0.05), obstacles=[marker(2.0, 0.5)])
    (points, centre, r, h), = core.step(0.05).cones
    assert r == pytest.approx(0.25 + core.model.params.radius + 0.05) and centre == pytest.approx((2.0, 0.5))


def test_summarize_latencies():
    s = summarize_latencies([0.001] * 99 + [0.1])
    assert s["p50_ms"] == pytest.approx(1.0) and s["max_ms"] == pytest.approx(100.0) and s["n"] == 100
    assert summarize_latencies([])["p50_ms"] is None


def test_importing_c3bf_deploy_imports_no_middleware():
    code = ("import sys, c3bf.deploy, c3bf.deploy.ros_core; "
            "print(sorted(m for m in ('rclpy', 'cflib') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


# ------------------------------------------------------------------ the node's loop without ROS
def closed_loop(name, *, unfiltered=False):
    """FilterCore at the control rate on the ideal plant, a velocity-tracking robot and the demo planner.

    The same loop as the ROS graph (c3bf.deploy.ros_sim) without the middleware: messages at the control
    instants, the robot reaching each commanded velocity as fast as its acceleration bounds allow.
    """
    from c3bf.deploy.ros_sim import planner_reference
    from c3bf.scenarios import load_scenario
    from c3bf.sim.plants import make_plant

    sc = load_scenario(name)
    agent = sc.agents[0]
    cfg = demo_config(sc)
    real = cfg.build_filter()
    fn = (lambda x, u, o: (np.array(u), real(x, u, o)[1])) if unfiltered else None
    core = FilterCore(cfg, filter_fn=fn)
    model = core.model
    plant = make_plant("ideal", model, dt=sc.dt)
    plant.reset(np.array(agent.state), sc.obstacles)
    x, p, n = plant.state(), model.params, int(round(cfg.period / sc.dt))
    clearance, goal_time = math.inf, None
    for j in range(int(round(sc.duration * cfg.rate))):
        t = j * cfg.period
        core.on_odometry(t, x[0], x[1], x[2], x[3], x[4])
        core.on_obstacles(t, [marker(*ob.at(t).center, mid=k, stamp=t, d=2 * ob.radius)
                              for k, ob in enumerate(sc.obstacles)])
        core.on_reference(t, *planner_reference(model.position(x), x[2], agent.reference.goal, agent.reference.speed,
                                                p.omega_max))
        cmd = core.step(t)
        assert not cmd.stopped, cmd.reason
        for i in range(n):
            u = [np.clip((cmd.linear_x - x[3]) / sc.dt, -p.a_max, p.a_max),
                 np.clip((cmd.angular_z - x[4]) / sc.dt, -p.alpha_max, p.alpha_max)]
            plant.step(u, sc.dt)
            x = plant.state()
            tt = t + (i + 1) * sc.dt
            clearance = min(clearance, *(ob.at(tt).clearance(model.position(x), model.params.radius)
                                         for ob in sc.obstacles))
            if goal_time is None and math.dist(model.position(x), agent.reference.goal) <= agent.reference.tolerance:
                goal_time = tt
    return clearance, goal_time


def test_node_loop_without_ros_reaches_the_goal_and_unfiltered_collides():
    clearance, goal_time = closed_loop("unicycle_crossing")
    assert clearance > 0 and goal_time is not None
    clearance, _ = closed_loop("unicycle_crossing", unfiltered=True)
    assert clearance < 0  # the crosser is timed to hit: the filter is what avoids it


def test_readme_node_config_loads(tmp_path):
    from pathlib import Path
    import re

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = readme.split("## Deploying on a robot", 1)[1]
    toml = re.search(r"```toml\n(.*?)```", section, re.S).group(1)
    path = tmp_path / "turtlebot3.toml"
    path.write_text(toml)
    cfg = load_config(path)
    assert cfg.model == "unicycle" and cfg.margin == 0.05 and cfg.params["l"] == 0.05


def test_filter_weights_reach_the_qp():
    """W = diag(10, 0.1) makes braking dear: in front of an obstacle the robot steers instead of braking."""
    obstacle = [marker(1.0, 0.08)]
    brake = ready_core(RosConfig(), v=0.2, ref=(0.2, 0.0), obstacles=obstacle).step(0.05)
    cfg = RosConfig.from_mapping({"filter": {"weights": [10.0, 0.1]}})
    assert cfg.weights == (10.0, 0.1) and RosConfig.from_mapping(cfg.to_mapping()) == cfg
    steer = ready_core(cfg, v=0.2, ref=(0.2, 0.0), obstacles=obstacle).step(0.05)
    assert brake.modified and steer.modified
    assert abs(steer.u[0]) < abs(brake.u[0]) and abs(steer.u[1]) > abs(brake.u[1])


def test_param_descriptor_types_every_kind_of_config_value():
    """The node declares each config value with its ROS type (bool before int; an empty list is a name list)."""
    pytest.importorskip("rclpy", reason="the parameter descriptors need rcl_interfaces (pip install 'c3bf[ros]')")
    from rcl_interfaces.msg import ParameterType as T

    from c3bf.deploy.ros import _param_descriptor

    cases = [(True, T.PARAMETER_BOOL, False), (3, T.PARAMETER_INTEGER, True), (2.5, T.PARAMETER_DOUBLE, True),
             ("odom", T.PARAMETER_STRING, False), (["a", "b"], T.PARAMETER_STRING_ARRAY, False),
             ([], T.PARAMETER_STRING_ARRAY, False), ([1.0, 2.0], T.PARAMETER_DOUBLE_ARRAY, False)]
    for value, kind, dynamic in cases:
        d = _param_descriptor(value)
        assert (d.type, d.dynamic_typing) == (kind, dynamic), value
