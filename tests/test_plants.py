"""Tests of the plants (c3bf.sim.plants): the ideal plant, the MuJoCo robots, contacts, the mismatch report."""

from __future__ import annotations

import numpy as np
import pytest

import c3bf
from c3bf.errors import C3BFInputError
from c3bf.geometry import Obstacle
from c3bf.scenarios import load_scenario, parse_scenario
from c3bf.sim import simulate
from c3bf.sim.integrate import hold
from c3bf.sim.metrics import check_expectations, compute_metrics
from c3bf.sim.plants import IdealPlant, available_plants, make_plant, mismatch

try:
    import mujoco  # noqa: F401

    HAVE_MUJOCO = True
except ImportError:
    HAVE_MUJOCO = False

needs_mujoco = pytest.mark.skipif(not HAVE_MUJOCO, reason="mujoco is not installed (extra 'physics')")
try:
    import pybullet  # noqa: F401

    HAVE_PYBULLET = True
except ImportError:
    HAVE_PYBULLET = False

needs_pybullet = pytest.mark.skipif(not HAVE_PYBULLET, reason="pybullet is not installed (extra 'pybullet')")


# ------------------------------------------------------------------ ideal plant
@pytest.mark.parametrize("name", ["unicycle_overtaking", "bicycle_turning", "quadrotor_sphere"])
def test_ideal_plant_is_the_rk4_zero_order_hold_bit_for_bit(name):
    """Every recorded state is hold(model.plant().dynamics, x_j, u_j, T_c, N) of the previous one, exactly.

    This is what the engine computed before plants existed (the filter and the reference are untouched),
    so the ideal plant reproduces it bit for bit.
    """
    sc = load_scenario(name)
    res = simulate(sc, duration=min(3.0, sc.duration), plant="ideal")
    tr = res.agents[0]
    dyn = c3bf.make_model(sc.agents[0].model, **sc.agents[0].params).plant().dynamics
    assert np.array_equal(tr.x[0], np.array(sc.agents[0].state))
    Tc = 1.0 / sc.control_rate
    for j in range(len(tr.t) - 1):
        x = hold(dyn, tr.x[j], tr.u[j], Tc, sc.substeps)
        assert np.array_equal(x, tr.x[j + 1]), f"row {j + 1} differs by {np.max(np.abs(x - tr.x[j + 1]))}"
    assert res.meta["plant"] == "ideal" and res.meta["contacts"] is None
    assert compute_metrics(res)["plant"] == "ideal"
    # the default is the ideal plant
    assert np.array_equal(simulate(sc, duration=min(3.0, sc.duration)).agents[0].x, tr.x)


def test_ideal_plant_interface():
    model = c3bf.make_model("point2d")
    p = make_plant("ideal", model, dt=0.01)
    assert isinstance(p, IdealPlant)
    p.reset([0.0, 0.0, 1.0, 0.0])
    p.step([0.0, 2.0], 0.1)
    np.testing.assert_allclose(p.state(), [0.1, 0.01, 1.0, 0.2], atol=1e-14)
    assert p.time == pytest.approx(0.1) and p.contacts() == []
    s = p.state()
    s[0] = 99.0
    assert p.state()[0] != 99.0  # state() returns a copy
    with pytest.raises(C3BFInputError, match="divides the control period"):
        p.step([0.0, 0.0], 0.015)


def test_plant_registry_and_bad_input():
    assert available_plants() == ["ideal", "mujoco", "pybullet"]
    model = c3bf.make_model("unicycle")
    with pytest.raises(C3BFInputError, match="unknown plant 'gazebo'"):
        make_plant("gazebo", model)
    with pytest.raises(C3BFInputError, match="expected one of"):
        simulate("unicycle_overtaking", plant="rk4")
    with pytest.raises(C3BFInputError, match="dict of plant options"):
        simulate("unicycle_overtaking", plant="ideal", plant_options=[1])
    with pytest.raises(C3BFInputError, match="expected options of IdealPlant"):
        make_plant("ideal", model, timestep=0.001)
    sc = parse_scenario({
        "name": "t", "description": "d", "duration": 1.0, "dt": 0.01, "control_rate": 20.0,
        "robot": {"model": "unicycle", "state": [0.0, 0.0, 0.0, 0.2, 0.0]},
        "reference": {"type": "velocity", "velocity": [0.2, 0.0]},
        "plant": {"engine": "ideal", "timestep": 0.001},
    }, "t.toml")
    with pytest.raises(C3BFInputError, match="expected options of IdealPlant"):
        simulate(sc)
    p = make_plant("ideal", model)
    with pytest.raises(C3BFInputError, match="2D obstacle"):
        p.reset(np.zeros(5), [Obstacle(center=[1.0, 2.0, 3.0], radius=0.1)])
    with pytest.raises(C3BFInputError, match="initial state"):
        p.reset(np.zeros(4), [])


# ---------------------------------------------------------------- mujoco plants
def _all_shapes(dim):
    if dim == 2:
        return [Obstacle(center=[1.0, 0.0], radius=0.2),
                Obstacle(center=[0.0, 2.0], axes=[0.3, 0.1], velocity=[0.1, 0.0])]
    return [
        Obstacle(center=[1.0, 0.0, 1.0], radius=0.2),
        Obstacle(center=[0.0, 2.0, 1.0], axes=[0.3, 0.1, 0.2]),
        Obstacle(center=[2.0, 2.0, 1.0], radius=0.05, axis=[1.0, 1.0, 0.0], height=2.0),
        Obstacle(center=[-2.0, 2.0, 1.0], radius=0.05, axis=[0.0, 0.0, 1.0]),
    ]


_START = {"unicycle": [0.0, 0.0, 0.0, 0.1, 0.0], "bicycle": [0.0, 0.0, 0.0, 1.0],
          "quadrotor": [0.0, 0.0, 1.0] + [0.0] * 9}
_HOLD = {"unicycle": [0.0, 0.0], "bicycle": [0.0, 0.0], "quadrotor": None}


@needs_mujoco
@pytest.mark.parametrize("model_name", ["unicycle", "bicycle", "quadrotor"])
def test_mjcf_compiles_with_every_obstacle_shape(model_name):
    model = c3bf.make_model(model_name)
    p = make_plant("mujoco", model)
    obs = _all_shapes(model.dim)
    xml = p.mjcf(obs)
    m = mujoco.MjModel.from_xml_string(xml)
    assert m.nmocap == len(obs) and m.nu == {"unicycle": 2, "bicycle": 3, "quadrotor": 4}[model_name]
    p.reset(_START[model_name], obs)
    p.step(_HOLD[model_name] or np.full(4, model.hover_thrust), 0.05)
    # the obstacles moved along their scripted paths
    for k, ob in enumerate(obs):
        np.testing.assert_allclose(p.mj_data.mocap_pos[k, : model.dim], ob.at(p.time).center, atol=1e-12)


@needs_mujoco
def test_one_call_periods_far_from_obstacles_change_nothing():
    """Far from every obstacle a TurtleBot period is a single mj_step(nstep=N): same states, same contacts."""
    model = c3bf.make_model("unicycle")
    obs = [Obstacle(center=[3.0, 0.0], radius=0.25, velocity=[-0.1, 0.0], name="oncoming")]
    runs = []
    for one_call in (False, True):
        p = make_plant("mujoco", model)
        p.robot.per_substep = not one_call  # per_substep forces the step-by-step loop
        p.reset([0.0, 0.0, 0.0, 0.2, 0.0], obs)
        xs, hits = [], 0
        for k in range(200):
            p.step([0.05, 0.3 * np.sin(k / 10)], 0.05)
            xs.append(p.state())
            hits += len(p.contacts())
        np.testing.assert_allclose(p.mj_data.mocap_pos[0, :2], obs[0].at(p.time).center, atol=1e-12)
        runs.append((np.array(xs), hits))
    assert np.array_equal(runs[0][0], runs[1][0]) and runs[0][1] == runs[1][1]


def _make_velocity_nan(engine: str, p) -> None:
    """Put a NaN into the robot's velocity inside the engine (as a diverging simulation would)."""
    if engine == "mujoco":
        p.mj_data.qvel[0] = np.nan
    else:
        import pybullet as pb

        pb.resetBaseVelocity(p.robot.body, [float("nan"), 0.0, 0.0], [0.0, 0.0, 0.0], physicsClientId=p.cid)


@pytest.mark.parametrize("engine, label", [pytest.param("mujoco", "MuJoCo", marks=needs_mujoco),
                                           pytest.param("pybullet", "PyBullet", marks=needs_pybullet)])
def test_a_diverged_simulation_reports_nan_until_reset_not_a_teleport(engine, label, tmp_path, monkeypatch):
    """The engine plants' shared rule (c3bf.sim.plants.base.EnginePlant): a diverged run reads NaN (MuJoCo
    resets a diverged simulation to the initial pose; the plant must say so, not go on), a reset clears it."""
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warning to MUJOCO_LOG.TXT in the working directory
    p = make_plant(engine, c3bf.make_model("unicycle"))
    p.reset([1.0, 2.0, 0.0, 0.2, 0.0], [])
    p.step([0.0, 0.0], 0.05)
    assert np.all(np.isfinite(p.state())) and p.diverged is None
    _make_velocity_nan(engine, p)
    p.step([0.0, 0.0], 0.05)
    assert np.all(np.isnan(p.state())) and f"{label} diverged" in p.diverged and "t = 0.0500 s" in p.diverged
    p.reset([1.0, 2.0, 0.0, 0.2, 0.0], [])  # a reset starts afresh
    assert p.diverged is None and p.state()[0] == pytest.approx(1.0)


@needs_mujoco
def test_physics_steps_per_second_runs():
    from c3bf.sim.plants.mujoco import physics_steps_per_second

    assert physics_steps_per_second("unicycle", periods=2) > 0
    with pytest.raises(C3BFInputError, match="periods"):
        physics_steps_per_second("unicycle", periods=0)


@needs_mujoco
def test_mujoco_rejects_unknown_hardware_options():
    with pytest.raises(C3BFInputError, match="hardware option"):
        make_plant("mujoco", c3bf.make_model("unicycle"), wheel_count=3)


@needs_mujoco
@pytest.mark.parametrize("model_name", ["unicycle", "bicycle", "quadrotor"])
def test_measured_state_round_trips_through_qpos_qvel(model_name, tools):
    """reset(x) then state() gives x back: the qpos/qvel <-> model-state map is consistent."""
    model = c3bf.make_model(model_name)
    p = make_plant("mujoco", model)
    rng = np.random.default_rng(3)
    for _ in range(10):
        x = tools.random_state(model_name, model, rng)
        if model_name == "unicycle":
            x[3] = abs(x[3]) * 0.3
        p.reset(x, [])
        got = p.state()
        if model_name != "quadrotor":
            np.testing.assert_allclose(got, x, atol=1e-9)
        else:
            np.testing.assert_allclose(got[[0, 1, 2, 3, 4, 5, 6, 7, 9, 10, 11]], x[[0, 1, 2, 3, 4, 5, 6, 7, 9, 10, 11]],
                                       atol=1e-9)
            assert np.cos(got[8] - x[8]) == pytest.approx(1.0, abs=1e-12)


@needs_mujoco
def test_turtlebot_drives_straight_and_turns_with_the_expected_sign():
    model = c3bf.make_model("unicycle")
    p = make_plant("mujoco", model)
    # straight at 0.1 m/s for 2 s
    p.reset([0.0, 0.0, 0.0, 0.1, 0.0], [])
    for _ in range(40):
        p.step([0.0, 0.0], 0.05)
    x = p.state()
    assert x[0] == pytest.approx(0.2, abs=0.005)
    assert abs(x[1]) < 1e-6 and abs(x[2]) < 1e-6
    assert x[3] == pytest.approx(0.1, abs=0.002)
    # alpha > 0 turns left (theta grows), alpha < 0 right
    for sign in (1.0, -1.0):
        p.reset([0.0, 0.0, 0.0, 0.1, 0.0], [])
        for _ in range(10):
            p.step([0.0, sign * 2.0], 0.05)
        x = p.state()
        assert sign * x[4] == pytest.approx(1.0, abs=0.1)  # omega_cmd = 2 rad/s^2 * 0.5 s
        assert sign * x[2] > 0.15 and sign * x[1] > 0.0
    # the commanded speed is integrated and clipped at the firmware's 0.22 m/s
    p.reset([0.0, 0.0, 0.0, 0.0, 0.0], [])
    for _ in range(40):
        p.step([1.0, 0.0], 0.05)
    assert p.state()[3] == pytest.approx(model.params.v_max, abs=0.005)


@needs_mujoco
def test_crazyflie_hovers_at_hover_thrust_for_one_second():
    model = c3bf.make_model("quadrotor")
    p = make_plant("mujoco", model)
    x0 = np.r_[0.3, -0.2, 1.0, np.zeros(9)]
    p.reset(x0, [])
    for _ in range(100):
        p.step(np.full(4, model.hover_thrust), 0.01)
    x = p.state()
    assert p.time == pytest.approx(1.0)
    np.testing.assert_allclose(x[0:3], x0[0:3], atol=1e-3)
    np.testing.assert_allclose(x[3:], 0.0, atol=1e-3)
    # 10 % more thrust climbs (the rotors push along +z)
    p.reset(x0, [])
    for _ in range(50):
        p.step(np.full(4, 1.1 * model.hover_thrust), 0.01)
    assert p.state()[2] > x0[2] + 0.05


@needs_mujoco
def test_car_drives_straight_turns_with_the_expected_sign_and_rate_limits_its_steering():
    model = c3bf.make_model("bicycle")
    p = make_plant("mujoco", model)
    p.reset([0.0, 0.0, 0.0, 2.0], [])
    for _ in range(50):
        p.step([0.0, 0.0], 0.02)
    x = p.state()
    assert x[0] == pytest.approx(2.0, abs=0.02) and abs(x[1]) < 1e-4 and x[3] == pytest.approx(2.0, abs=0.02)
    rate = p.robot.hw.steer_rate
    for sign in (1.0, -1.0):
        p.reset([0.0, 0.0, 0.0, 2.0], [])
        p.step([0.0, sign * 0.1], 0.02)
        # the servo moves at most steer_rate * T_c towards the commanded steering angle
        assert sign * p.robot.delta == pytest.approx(min(rate * 0.02, model.slip_to_steering(0.1)), abs=1e-9)
        for _ in range(49):
            p.step([0.0, sign * 0.1], 0.02)
        x = p.state()
        # beta > 0 turns left; the kinematic yaw rate is v sin(beta) / l_r = 1 rad/s
        assert sign * x[2] == pytest.approx(1.0, abs=0.15) and sign * x[1] > 0.5


@needs_mujoco
def test_steered_car_measures_its_steering_angle_and_follows_the_commanded_rate():
    model = c3bf.make_model("bicycle-steer")
    p = make_plant("mujoco", model)
    for x0 in ([0.0, 0.0, 0.3, 1.0, 0.2], [1.0, -1.0, -2.0, 1.5, -0.35]):
        p.reset(x0, [])
        np.testing.assert_allclose(p.state(), x0, atol=1e-9)  # qpos/qvel <-> [x, y, theta, v, delta]
        # the state's own motion: along theta + beta(delta), yawing at v sin(beta) / l_r
        np.testing.assert_allclose(model.point_velocity(p.state()), model.f(np.array(x0))[0:2], atol=1e-9)
    p.reset([0.0, 0.0, 0.0, 2.0, 0.0], [])
    for _ in range(2):
        p.step([0.0, 1.0], 0.05)  # 1 rad/s for 0.1 s
    assert p.robot.delta == pytest.approx(0.1, abs=1e-9)  # the servo set-point moved at the commanded rate
    assert p.state()[4] == pytest.approx(0.1, abs=0.02)  # the wheels follow it with the servo's lag
    for _ in range(10):
        p.step([0.0, 1.0], 0.05)  # the set-point stops at delta_max = 0.4 rad
    assert p.state()[4] == pytest.approx(model.params.delta_max, abs=0.01) and p.state()[2] > 0.3


@needs_mujoco
def test_bicycle_steer_overtake_on_mujoco_does_not_collide():
    m = compute_metrics(simulate("bicycle_steer_overtake", plant="mujoco"))
    assert not m["collided"] and m["min_clearance_m"] > 0.0 and m["contacts"]["robot"]["count"] == 0


@needs_mujoco
def test_bicycle_turning_on_mujoco_does_not_collide():
    res = simulate("bicycle_turning", plant="mujoco")
    m = compute_metrics(res)
    assert not m["collided"] and m["contacts"]["robot"]["count"] == 0 and m["reached_goal"]


@needs_mujoco
def test_quadrotor_sphere_on_mujoco_does_not_collide_and_arrives():
    res = simulate("quadrotor_sphere", plant="mujoco")
    m = compute_metrics(res)
    assert res.aborted is None and not m["collided"] and m["contacts"]["robot"]["count"] == 0
    assert m["reached_goal"] and m["min_clearance_m"] > 0.0


@needs_mujoco
def test_unicycle_overtaking_on_mujoco_does_not_collide():
    res = simulate("unicycle_overtaking", plant="mujoco")
    m = compute_metrics(res)
    print(f"unicycle_overtaking on MuJoCo: min clearance {m['min_clearance_m']:.4f} m")
    assert m["plant"] == "mujoco" and res.aborted is None
    assert not m["collided"] and m["min_clearance_m"] > 0.0
    c = m["contacts"]["robot"]
    assert c["count"] == 0 and c["agree"]
    checks = check_expectations(m, res.meta["expect"])
    assert checks and all(ok for ok, _ in checks.values()), checks


@needs_mujoco
def test_contacts_report_an_unfiltered_collision_and_agree_with_the_distance():
    res = simulate("unicycle_overtaking", barrier="none", plant="mujoco", duration=15.0)
    m = compute_metrics(res)
    c = m["contacts"]["robot"]
    assert m["collided"] and c["collided_by_distance"]
    assert c["collided_by_contact"] and c["count"] > 0 and c["obstacles"] == ["slow"] and c["agree"]
    # the first contact is within one control period of the first negative sampled clearance
    tr = res.agents[0]
    first_neg = tr.t[np.argmax(tr.clearance[:, 0] < 0)]
    assert abs(c["first_contact_s"] - first_neg) <= res.control_dt + 1e-9


@needs_mujoco
def test_plant_table_of_the_scenario_selects_the_plant():
    sc = load_scenario("unicycle_fast_oncoming")
    data = {
        "name": "t", "description": "d", "duration": 1.0, "dt": 0.01, "control_rate": 20.0,
        "robot": {"model": "unicycle", "state": [0.0, 0.0, 0.0, 0.2, 0.0]},
        "reference": {"type": "velocity", "velocity": [0.2, 0.0]},
        "plant": {"engine": "mujoco", "timestep": 0.001, "options": {"kv": 0.1}},
    }
    s = parse_scenario(data, "t.toml")
    assert s.plant == {"engine": "mujoco", "timestep": 0.001, "kv": 0.1}
    res = simulate(s)
    assert res.meta["plant"] == "mujoco"
    assert simulate(s, plant="ideal").meta["plant"] == "ideal"
    with pytest.raises(c3bf.errors.C3BFInputError, match="plant.engine"):
        parse_scenario({**data, "plant": {"engine": "gazebo"}}, "t.toml")
    assert sc.plant == {}


@needs_mujoco
def test_mismatch_is_small_for_a_slow_straight_drive():
    states = np.array([[0.0, 0.0, th, 0.05, 0.0] for th in np.linspace(-3, 3, 7)])
    rep = mismatch("unicycle", "mujoco", states=states, inputs=np.zeros((7, 2)), period=0.05, print_table=False)
    assert rep.samples == 7
    assert np.all(np.isfinite(rep.position_errors)) and np.all(np.isfinite(rep.velocity_errors))
    assert rep.position["max"] < 0.01  # < 1 cm over one 50 ms period
    assert rep.velocity["max"] < 0.01


@needs_mujoco
@pytest.mark.parametrize("model_name", ["unicycle", "bicycle", "quadrotor"])
def test_mismatch_report_runs_on_random_samples(model_name, capsys):
    rep = mismatch(model_name, "mujoco", samples=20, seed=1)
    out = capsys.readouterr().out
    assert "position [mm]" in out and "velocity [mm/s]" in out
    for st in (rep.position, rep.velocity):
        assert all(np.isfinite(v) for v in st.values()) and st["median"] <= st["p95"] <= st["max"]
    assert rep.position["max"] < 0.05
    # the ideal plant has (almost) no mismatch: only the nominal prediction's finer RK4 step
    ideal = mismatch(model_name, "ideal", samples=20, seed=1, print_table=False, dt=1e-3)
    assert ideal.position["max"] < 1e-9
