"""Tests of the PyBullet plants (c3bf.sim.plants.pybullet): robots, obstacles, contacts, runs, mismatch."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import c3bf
from c3bf.errors import C3BFInputError
from c3bf.geometry import Obstacle
from c3bf.scenarios import parse_scenario
from c3bf.sim import simulate
from c3bf.sim.metrics import compute_metrics
from c3bf.sim.plants import available_plants, make_plant, mismatch

pytest.importorskip("pybullet", reason="pybullet is not installed (extra 'pybullet')")

import pybullet as pb  # noqa: E402


def _obs_pose(p, k):
    pos, _ = pb.getBasePositionAndOrientation(p._obstacle_ids[k], physicsClientId=p.cid)
    return np.array(pos)


def test_pybullet_is_a_registered_plant_and_rejects_bad_input():
    assert "pybullet" in available_plants()
    with pytest.raises(C3BFInputError, match="PyBullet robot"):
        make_plant("pybullet", c3bf.make_model("point2d"))
    with pytest.raises(C3BFInputError, match="hardware option"):
        make_plant("pybullet", c3bf.make_model("unicycle"), wheel_count=3)
    with pytest.raises(C3BFInputError, match="no 'kv'"):
        make_plant("pybullet", c3bf.make_model("unicycle"), kv=0.1)
    p = make_plant("pybullet", c3bf.make_model("unicycle"))
    with pytest.raises(C3BFInputError, match="reset"):
        p.step([0.0, 0.0], 0.05)
    with pytest.raises(C3BFInputError, match="solver_iterations"):
        make_plant("pybullet", c3bf.make_model("unicycle"), solver_iterations=0)


@pytest.mark.parametrize("model_name", ["unicycle", "bicycle", "bicycle-steer", "quadrotor"])
def test_measured_state_round_trips_through_the_engine(model_name, tools):
    """reset(x) then state() gives x back: the base's centre-of-mass pose <-> model state map is consistent."""
    model = c3bf.make_model(model_name)
    p = make_plant("pybullet", model)
    rng = np.random.default_rng(3)
    for _ in range(10):
        x = tools.random_state(model_name, model, rng) if model_name != "bicycle-steer" else \
            np.array([rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-3, 3), rng.uniform(0.5, 2.0),
                      rng.uniform(-0.3, 0.3)])
        if model_name == "unicycle":
            x[3] = abs(x[3]) * 0.3
        p.reset(x, [])
        got = p.state()
        if model_name != "quadrotor":
            np.testing.assert_allclose(got, x, atol=1e-7)
        else:
            keep = [0, 1, 2, 3, 4, 5, 6, 7, 9, 10, 11]
            np.testing.assert_allclose(got[keep], x[keep], atol=1e-7)
            assert np.cos(got[8] - x[8]) == pytest.approx(1.0, abs=1e-12)


def test_turtlebot_drives_straight_turns_with_the_expected_sign_and_clips_cmd_vel():
    model = c3bf.make_model("unicycle")
    p = make_plant("pybullet", model)
    p.reset([0.0, 0.0, 0.0, 0.1, 0.0], [])
    for _ in range(40):
        p.step([0.0, 0.0], 0.05)
    x = p.state()
    assert x[0] == pytest.approx(0.2, abs=0.005) and abs(x[1]) < 1e-4 and abs(x[2]) < 1e-3
    assert x[3] == pytest.approx(0.1, abs=0.002)
    for sign in (1.0, -1.0):
        p.reset([0.0, 0.0, 0.0, 0.1, 0.0], [])
        for _ in range(10):
            p.step([0.0, sign * 2.0], 0.05)
        x = p.state()
        assert sign * x[4] == pytest.approx(1.0, abs=0.1)  # omega_cmd = 2 rad/s^2 * 0.5 s
        assert sign * x[2] > 0.15 and sign * x[1] > 0.0
    p.reset([0.0, 0.0, 0.0, 0.0, 0.0], [])
    for _ in range(40):
        p.step([1.0, 0.0], 0.05)
    assert p.state()[3] == pytest.approx(model.params.v_max, abs=0.005)


def test_crazyflie_hovers_at_hover_thrust_and_climbs_with_more():
    model = c3bf.make_model("quadrotor")
    p = make_plant("pybullet", model)
    x0 = np.r_[0.3, -0.2, 1.0, np.zeros(9)]
    p.reset(x0, [])
    for _ in range(300):  # 3 s: Bullet must not put the hovering body to sleep either
        p.step(np.full(4, model.hover_thrust), 0.01)
    x = p.state()
    assert p.time == pytest.approx(3.0)
    np.testing.assert_allclose(x[0:3], x0[0:3], atol=1e-3)
    np.testing.assert_allclose(x[3:], 0.0, atol=1e-3)
    p.reset(x0, [])
    for _ in range(50):
        p.step(np.full(4, 1.1 * model.hover_thrust), 0.01)
    assert p.state()[2] > x0[2] + 0.05
    # a yaw torque from the mixer's third row turns the body the model's way
    u = model.hover_thrust + 0.2 * model.hover_thrust * np.sign(model.mixer[2])
    p.reset(x0, [])
    for _ in range(20):
        p.step(u, 0.01)
    assert p.state()[11] > 0.1


def test_crazyflie_motor_lag_is_the_first_order_filter():
    """One period from hover with a thrust step: the lagged thrusts are f_c + (f_0 - f_c) e^{-T/tau_m}."""
    model = c3bf.make_model("quadrotor")
    p = make_plant("pybullet", model)
    p.reset(np.r_[0.0, 0.0, 1.0, np.zeros(9)], [])
    f0, fc = model.hover_thrust, 1.5 * model.hover_thrust
    p.step(np.full(4, fc), 0.01)
    tau = p.robot.hw.motor_tau
    np.testing.assert_allclose(p.robot.f, fc + (f0 - fc) * np.exp(-0.01 / tau), rtol=1e-12)


def test_car_drives_straight_turns_with_the_expected_sign_and_rate_limits_its_steering():
    model = c3bf.make_model("bicycle")
    p = make_plant("pybullet", model)
    p.reset([0.0, 0.0, 0.0, 2.0], [])
    for _ in range(50):
        p.step([0.0, 0.0], 0.02)
    x = p.state()
    assert x[0] == pytest.approx(2.0, abs=0.02) and abs(x[1]) < 1e-3 and x[3] == pytest.approx(2.0, abs=0.02)
    rate = p.robot.hw.steer_rate
    for sign in (1.0, -1.0):
        p.reset([0.0, 0.0, 0.0, 2.0], [])
        p.step([0.0, sign * 0.1], 0.02)
        assert sign * p.robot.delta == pytest.approx(min(rate * 0.02, model.slip_to_steering(0.1)), abs=1e-9)
        for _ in range(49):
            p.step([0.0, sign * 0.1], 0.02)
        x = p.state()
        # beta > 0 turns left; the kinematic yaw rate is v sin(beta) / l_r = 1 rad/s
        assert sign * x[2] == pytest.approx(1.0, abs=0.15) and sign * x[1] > 0.5
    # braking: a < 0 slows the car down
    p.reset([0.0, 0.0, 0.0, 2.0], [])
    for _ in range(25):
        p.step([-2.0, 0.0], 0.02)
    assert p.state()[3] == pytest.approx(1.0, abs=0.15)


def test_steered_car_measures_its_steering_angle_and_follows_the_commanded_rate():
    model = c3bf.make_model("bicycle-steer")
    p = make_plant("pybullet", model)
    x0 = [0.0, 0.0, 0.3, 1.0, 0.2]
    p.reset(x0, [])
    np.testing.assert_allclose(model.point_velocity(p.state()), model.f(np.array(x0))[0:2], atol=1e-7)
    p.reset([0.0, 0.0, 0.0, 2.0, 0.0], [])
    for _ in range(2):
        p.step([0.0, 1.0], 0.05)
    assert p.robot.delta == pytest.approx(0.1, abs=1e-9)
    assert p.state()[4] == pytest.approx(0.1, abs=0.02)
    for _ in range(10):
        p.step([0.0, 1.0], 0.05)
    assert p.state()[4] == pytest.approx(model.params.delta_max, abs=0.01) and p.state()[2] > 0.3


def _all_shapes(dim):
    if dim == 2:
        return [Obstacle(center=[2.0, 0.5], radius=0.3, velocity=[-0.2, 0.1]),
                Obstacle(center=[-2.0, 1.0], axes=[0.5, 0.2])]
    return [
        Obstacle(center=[2.0, 0.0, 1.0], radius=0.3, velocity=[0.0, 0.1, 0.0]),
        Obstacle(center=[0.0, 2.0, 1.0], axes=[0.3, 0.2, 0.1]),
        Obstacle(center=[-2.0, 2.0, 1.0], radius=0.05, axis=[0.0, 0.0, 1.0]),
        Obstacle(center=[-2.0, -2.0, 1.0], radius=0.05, axis=[1.0, 1.0, 0.0], height=2.0),
    ]


@pytest.mark.parametrize("model_name", ["unicycle", "bicycle", "quadrotor"])
def test_obstacles_of_every_shape_move_on_their_scripted_paths(model_name):
    model = c3bf.make_model(model_name)
    p = make_plant("pybullet", model)
    obs = _all_shapes(model.dim)
    start = {"unicycle": [0.0, 0.0, 0.0, 0.1, 0.0], "bicycle": [0.0, 0.0, 0.0, 1.0],
             "quadrotor": [0.0, 0.0, 1.0] + [0.0] * 9}[model_name]
    p.reset(start, obs)
    u = np.full(4, model.hover_thrust) if model_name == "quadrotor" else np.zeros(model.m)
    for _ in range(10):
        p.step(u, 0.05)
    for k, ob in enumerate(obs):
        np.testing.assert_allclose(_obs_pose(p, k)[: model.dim], ob.at(p.time).center, atol=1e-12)
    assert p.contacts() == []


@pytest.mark.parametrize("kind", ["circle", "ellipse"])
def test_a_contact_comes_exactly_when_the_protected_disc_enters_the_shape(kind):
    """Push the TurtleBot's disc into a static obstacle: contact iff the true clearance is <= 0 (to 2 mm)."""
    model = c3bf.make_model("unicycle")
    r = model.default_radius
    ob = Obstacle(center=[1.0, 0.0], radius=0.2) if kind == "circle" else Obstacle(center=[1.0, 0.0], axes=[0.2, 0.4])
    p = make_plant("pybullet", model)
    p.reset([0.3, 0.0, 0.0, 0.2, 0.0], [ob])
    seen = []
    for _ in range(60):
        p.step([0.0, 0.0], 0.05)
        x = p.state()
        clear = ob.clearance(model.point(x).position, r)
        seen.append((clear, bool(p.contacts())))
        if p.contacts():
            assert p.contacts()[0].depth >= 0.0 and p.contacts()[0].name == "obstacle0"
    for clear, touched in seen:
        if clear > 0.002:
            assert not touched, seen
        if clear < -0.002:
            assert touched, seen
    assert any(t for _, t in seen)


def test_contacts_report_an_unfiltered_collision_and_agree_with_the_distance():
    res = simulate("bicycle_crossing", barrier="none", plant="pybullet", duration=5.0)
    m = compute_metrics(res)
    c = m["contacts"]["robot"]
    assert m["plant"] == "pybullet" and m["collided"] and c["collided_by_distance"]
    assert c["collided_by_contact"] and c["count"] > 0 and len(c["obstacles"]) == 1 and c["agree"]
    assert c["max_depth_m"] == pytest.approx(-m["min_clearance_m"], abs=0.005)
    tr = res.agents[0]
    first_neg = tr.t[np.argmax(tr.clearance[:, 0] < 0)]
    assert abs(c["first_contact_s"] - first_neg) <= res.control_dt + 1e-9


def test_runs_are_reproducible_bit_for_bit():
    a = simulate("bicycle_crossing", plant="pybullet", duration=3.0)
    b = simulate("bicycle_crossing", plant="pybullet", duration=3.0)
    assert np.array_equal(a.agents[0].x, b.agents[0].x)


def test_plant_table_selects_pybullet_with_options():
    data = {
        "name": "t", "description": "d", "duration": 1.0, "dt": 0.01, "control_rate": 20.0,
        "robot": {"model": "unicycle", "state": [0.0, 0.0, 0.0, 0.2, 0.0]},
        "reference": {"type": "velocity", "velocity": [0.2, 0.0]},
        "plant": {"engine": "pybullet", "timestep": 0.001, "options": {"torque_limit": 1.0}},
    }
    s = parse_scenario(data, "t.toml")
    assert s.plant == {"engine": "pybullet", "timestep": 0.001, "torque_limit": 1.0}
    res = simulate(s)
    assert res.meta["plant"] == "pybullet" and res.aborted is None
    assert res.agents[0].x[-1, 0] == pytest.approx(0.2, abs=0.01)


def test_cli_run_on_pybullet_prints_clean_json(tmp_path):
    """The pybullet banner must not reach stdout: ``c3bf run --json`` stays parseable."""
    import json

    out = subprocess.run([sys.executable, "-m", "c3bf", "run", "quadrotor_sphere", "--plant", "pybullet", "--json",
                          "--out", str(tmp_path / "o")], capture_output=True, text=True, check=True)
    m = json.loads(out.stdout)
    assert m["plant"] == "pybullet" and not m["collided"]
    assert "build time" not in out.stderr


def test_mismatch_report_on_pybullet(capsys):
    for name in ("unicycle", "bicycle", "quadrotor"):
        rep = mismatch(name, "pybullet", samples=20, seed=1)
        assert rep.plant == "pybullet"
        for st in (rep.position, rep.velocity):
            assert all(np.isfinite(v) for v in st.values()) and st["median"] <= st["p95"] <= st["max"]
        assert rep.position["max"] < 0.05
    assert "pybullet plant" in capsys.readouterr().out


def test_physics_steps_per_second_runs():
    from c3bf.sim.plants.pybullet import physics_steps_per_second

    assert physics_steps_per_second("bicycle", periods=2) > 0
    with pytest.raises(C3BFInputError, match="PyBullet robot"):
        physics_steps_per_second("point3d", periods=2)
    with pytest.raises(C3BFInputError, match="periods"):
        physics_steps_per_second("bicycle", periods=0)


def test_a_robot_pushing_on_an_obstacle_enters_it_and_the_contacts_say_how_deep():
    """The shell's contact is soft (as MuJoCo's): a slow push shows in the clearance, not only in the engine.

    A rigid Bullet contact would stop the disc a fraction of a millimetre
    outside (a speculative contact), and neither the contacts nor the clearance
    would report the push.
    """
    model = c3bf.make_model("unicycle")
    r = model.default_radius
    ob = Obstacle(center=[1.0, 0.0], radius=0.2)
    p = make_plant("pybullet", model)
    x0 = 1.0 - 0.2 - r - model.params.l - 0.01  # the disc 1 cm short of the obstacle
    p.reset([x0, 0.0, 0.0, 0.1, 0.0], [ob])
    for _ in range(40):  # 2 s pushing with the held 0.1 m/s cmd_vel
        p.step(np.array([0.0, 0.0]), 0.05)
    clear = ob.clearance(model.point(p.state()).position, r)
    # the wheels' traction (friction 1 on the 2 N they carry while the push loads the caster) over the
    # contact springs (k = m / t_c^2 per contact point, three points): a fraction of a millimetre, where a
    # rigid contact stays outside (clearance > 0)
    assert clear < -1e-4
    hits = p.contacts()
    assert hits and all(c.obstacle == 0 for c in hits)
    assert hits[-1].depth == pytest.approx(-clear, abs=1e-4)


def test_crazyflie_coasting_loses_speed_to_the_rotor_drag_only():
    """At hover thrust a sideways speed decays as exp(-k_xy sum(Omega_i) t / m): no Bullet damping on top."""
    model = c3bf.make_model("quadrotor")
    p = make_plant("pybullet", model)
    v0 = 0.5
    p.reset(np.r_[0.0, 0.0, 1.0, v0, 0.0, 0.0, np.zeros(6)], [])
    for _ in range(100):
        p.step(np.full(4, model.hover_thrust), 0.01)
    hw = p.robot.hw
    omega_sum = 4 * (2 * np.pi / 60) * np.sqrt(model.hover_thrust / hw.kf)
    rate = hw.drag_xy * omega_sum / model.params.mass
    assert p.state()[3] == pytest.approx(v0 * np.exp(-rate * 1.0), rel=2e-3)
    assert abs(p.state()[5]) < 1e-3 and abs(p.state()[2] - 1.0) < 1e-3


@pytest.mark.parametrize("axes", [(1.0, 1.0, 1.0), (0.3, 0.2, 0.1), (0.2, 0.5, 1.0)])
def test_the_hulls_standing_in_for_ellipses_and_ellipsoids_contain_them(axes):
    """Every face plane n.x = d of the hull has d >= the ellipsoid's support sqrt(sum a_i^2 n_i^2)."""
    from scipy.spatial import ConvexHull

    from c3bf.sim.plants.pybullet import _elliptic_prism, _ellipsoid_hull

    a = np.array(axes)
    for pts, semi, dims, grow in ((_ellipsoid_hull(*axes), a, 3, 1.018), (_elliptic_prism(a[0], a[1], 0.5), a[:2], 2,
                                                                          1.0022)):
        pts = np.array(pts)
        eq = ConvexHull(pts).equations
        n, d = eq[:, :3], -eq[:, 3]
        side = np.abs(n[:, dims:]).sum(axis=1) < 1e-9  # the prism's end caps are no part of the ellipse
        support = np.sqrt(((n[side, :dims] * semi) ** 2).sum(axis=1))
        assert side.any() and np.all(d[side] >= support * (1 - 1e-12))
        # and not much larger: the vertices sit at most 1.8 % (ellipsoid) / 0.2 % (ellipse) outside the surface
        assert np.max(np.sqrt(((pts[:, :dims] / semi) ** 2).sum(axis=1))) < grow
