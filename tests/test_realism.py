"""Tests of the realism knobs (c3bf.sim.realism) and their hook in the simulation loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

import c3bf
from c3bf.errors import C3BFInputError, ScenarioError
from c3bf.geometry import Obstacle
from c3bf.scenarios import load_scenario, parse_scenario
from c3bf.sim import simulate
from c3bf.sim.integrate import hold
from c3bf.sim.metrics import compute_metrics
from c3bf.sim.realism import REALISM_KEYS, Realism, RealismRun, make_realism

try:
    import mujoco  # noqa: F401

    HAVE_MUJOCO = True
except ImportError:
    HAVE_MUJOCO = False

needs_mujoco = pytest.mark.skipif(not HAVE_MUJOCO, reason="mujoco is not installed (extra 'physics')")


def _point2d(**extra) -> dict:
    """A short point-mass scenario (double integrator: velocity increments show the applied input)."""
    d = {
        "name": "p2", "description": "test", "duration": 2.0, "dt": 0.025, "control_rate": 20.0,
        "robot": {"model": "point2d", "state": [0.0, 0.0, 0.5, 0.0]},
        "reference": {"type": "goal", "goal": [3.0, 0.0]},
        "filter": {"barrier": "c3bf"},
        "obstacles": [{"shape": "circle", "center": [1.5, 0.05], "radius": 0.3}],
    }
    d.update(extra)
    return d


def _arrays(res) -> list[np.ndarray]:
    tr = res.agents[0]
    return [tr.x, tr.u, tr.u_ref, tr.position, tr.h, tr.clearance]


# ----------------------------------------------------------------- defaults
def test_defaults_are_the_ideal_run_bit_for_bit():
    """No knob set: the same arrays as without realism (seed alone changes nothing), recorded in the metrics."""
    sc = load_scenario("unicycle_crossing")
    base = simulate(sc, duration=4.0)
    for rl in (Realism(), {"seed": 7}, {"position_noise": 0.0, "latency": 0}):
        other = simulate(sc, duration=4.0, realism=rl)
        for a, b in zip(_arrays(base), _arrays(other)):
            assert np.array_equal(a, b)
    m = compute_metrics(base)
    assert m["realism"] == Realism().to_dict() and base.meta["control_rate"] == sc.control_rate
    assert Realism(seed=3).is_null and not Realism(latency=1).is_null


def test_ideal_sensor_and_actuator_pass_their_inputs_through():
    model = c3bf.make_model("unicycle")
    run = RealismRun(Realism(), model, "ideal")
    x = np.arange(5.0)
    obs = [Obstacle([1.0, 0.0], [0.0, 0.1], radius=0.2)]
    xm, seen = run.measure(x, obs, 0.05)
    assert xm is x and seen is obs
    u = np.array([0.1, 0.2])
    assert run.actuate(u, 0.05) is u


# -------------------------------------------------------------- state noise
@pytest.mark.parametrize("model,knob,idx", [
    ("unicycle", "position_noise", [0, 1]), ("unicycle", "heading_noise", [2]), ("unicycle", "velocity_noise", [3]),
    ("point2d", "velocity_noise", [2, 3]), ("quadrotor", "position_noise", [0, 1, 2]),
    ("quadrotor", "heading_noise", [8]), ("bicycle", "heading_noise", [2]),
])
def test_state_noise_has_its_sigma_on_its_coordinates_only(model, knob, idx):
    mdl = c3bf.make_model(model)
    run = RealismRun(Realism(**{knob: 0.02}), mdl, "ideal")
    x = np.ones(mdl.n)
    e = np.array([run.measure(x, [], 0.05)[0] - x for _ in range(3000)])
    other = [i for i in range(mdl.n) if i not in idx]
    assert np.all(e[:, other] == 0.0)
    np.testing.assert_allclose(e[:, idx].std(axis=0), 0.02, rtol=0.08)
    np.testing.assert_allclose(e[:, idx].mean(axis=0), 0.0, atol=0.002)


def test_noise_reaches_the_filter_and_is_seeded():
    sc = load_scenario("unicycle_crossing")
    ideal = simulate(sc, duration=4.0)
    a = simulate(sc, duration=4.0, realism={"position_noise": 0.01, "seed": 1})
    b = simulate(sc, duration=4.0, realism={"position_noise": 0.01, "seed": 1})
    c = simulate(sc, duration=4.0, realism={"position_noise": 0.01, "seed": 2})
    assert np.array_equal(a.agents[0].x, b.agents[0].x)
    assert not np.array_equal(a.agents[0].u, ideal.agents[0].u)
    assert not np.array_equal(a.agents[0].u, c.agents[0].u)
    # the recorded clearance is the true one: recomputed from the true state and obstacles
    tr = a.agents[0]
    for j in (0, len(tr.t) // 2, len(tr.t) - 1):
        ob = sc.obstacles[0].at(tr.t[j])
        assert tr.clearance[j, 0] == pytest.approx(ob.clearance(tr.position[j], tr.robot_radius), abs=1e-12)


# ------------------------------------------------------ obstacle estimation
def test_obstacle_position_noise_and_velocity_noise():
    run = RealismRun(Realism(obstacle_position_noise=0.03, obstacle_velocity_noise=0.05), c3bf.make_model("point2d"),
                     "ideal")
    ob = Obstacle([1.0, 2.0], [0.1, -0.2], radius=0.3)
    seen = [run.measure(np.zeros(4), [ob], 0.05)[1][0] for _ in range(3000)]
    c = np.array([s.center for s in seen])
    v = np.array([s.velocity for s in seen])
    np.testing.assert_allclose(c.std(axis=0), 0.03, rtol=0.08)
    np.testing.assert_allclose(c.mean(axis=0), [1.0, 2.0], atol=0.003)
    np.testing.assert_allclose(v.std(axis=0), 0.05, rtol=0.08)
    np.testing.assert_allclose(v.mean(axis=0), [0.1, -0.2], atol=0.005)
    assert seen[0].radius == ob.radius and np.array_equal(ob.center, [1.0, 2.0])  # the truth is untouched


def test_obstacle_velocity_by_finite_differences():
    T = 0.05
    ob = Obstacle([1.0, 2.0], [0.1, -0.2], radius=0.3)
    exact = RealismRun(Realism(obstacle_velocity="difference"), c3bf.make_model("point2d"), "ideal")
    vs = [exact.measure(np.zeros(4), [ob.at(j * T)], T)[1][0].velocity for j in range(4)]
    assert np.array_equal(vs[0], [0.0, 0.0])  # no earlier measurement at t_0
    for v in vs[1:]:
        np.testing.assert_allclose(v, [0.1, -0.2], atol=1e-12)
    noisy = RealismRun(Realism(obstacle_velocity="difference", obstacle_position_noise=0.01),
                       c3bf.make_model("point2d"), "ideal")
    v = np.array([noisy.measure(np.zeros(4), [ob.at(j * T)], T)[1][0].velocity for j in range(3001)])[1:]
    # differences of two independent noises: sigma sqrt(2) / T
    np.testing.assert_allclose(v.std(axis=0), math.sqrt(2) * 0.01 / T, rtol=0.1)


# ---------------------------------------------------------------- latency
@pytest.mark.parametrize("k", [1, 3])
def test_latency_feeds_the_filter_the_measurement_of_k_periods_ago(k):
    sc = parse_scenario(_point2d())
    res = simulate(sc, realism={"latency": k})
    tr = res.agents[0]
    # rel_p is what the filter saw: the obstacle centre minus the robot's point, both from t_{j-k}
    seen = lambda i: sc.obstacles[0].at(tr.t[i]).center - tr.position[i]  # noqa: E731
    ideal = simulate(sc).agents[0]
    np.testing.assert_allclose(ideal.rel_p[5, 0], sc.obstacles[0].at(ideal.t[5]).center - ideal.position[5],
                               atol=1e-12)  # the sign convention used below
    for j in range(k, len(tr.t)):
        np.testing.assert_allclose(tr.rel_p[j, 0], seen(j - k), atol=1e-12)
    for j in range(k):
        np.testing.assert_allclose(tr.rel_p[j, 0], seen(0), atol=1e-12)


# ----------------------------------------------------------- control rate
def test_control_rate_replaces_the_scenarios():
    sc = parse_scenario(_point2d())
    res = simulate(sc, realism={"control_rate": 8.0})  # 0.125 s does not divide by dt = 0.025 s? it does: 5 steps
    assert res.control_dt == pytest.approx(0.125) and res.meta["control_rate"] == 8.0
    np.testing.assert_allclose(np.diff(res.t), 0.125)
    odd = simulate(sc, realism={"control_rate": 15.0})  # 1/15 s: the RK4 step is shortened to divide it
    np.testing.assert_allclose(np.diff(odd.t), 1 / 15.0)
    assert odd.dt <= sc.dt and round(odd.control_dt / odd.dt) * odd.dt == pytest.approx(odd.control_dt)


# ----------------------------------------------------------- actuator lag
def test_actuator_lag_formula():
    run = RealismRun(Realism(actuator_tau=0.1), c3bf.make_model("point2d"), "ideal")
    T = 0.05
    assert np.array_equal(run.actuate(np.array([0.0, 0.0]), T), [0.0, 0.0])  # starts settled at the first command
    a = run.actuate(np.array([1.0, -2.0]), T)
    mean = 1.0 - 0.1 / T * (1 - math.exp(-T / 0.1))
    np.testing.assert_allclose(a, [mean, -2 * mean], rtol=1e-12)
    for _ in range(200):
        a = run.actuate(np.array([1.0, -2.0]), T)
    np.testing.assert_allclose(a, [1.0, -2.0], atol=1e-9)


def test_actuator_lag_and_mass_mismatch_act_on_the_ideal_plant():
    """Point mass: v_{j+1} - v_j = T_c * (applied input); the applied input is the lagged, scaled command."""
    sc = parse_scenario(_point2d())
    T = 1.0 / sc.control_rate
    for rl in ({"actuator_tau": 0.2}, {"mass_ratio": 2.0}, {"actuator_tau": 0.2, "mass_ratio": 0.5}):
        res = simulate(sc, realism=rl)
        tr = res.agents[0]
        ref = RealismRun(Realism(**rl), c3bf.make_model("point2d"), "ideal")
        for j in range(len(tr.t) - 1):
            applied = ref.actuate(tr.u[j], T)
            np.testing.assert_allclose(tr.x[j + 1, 2:] - tr.x[j, 2:], T * applied, atol=1e-12)
        lagged_or_scaled = np.abs(tr.x[1:, 2:] - tr.x[:-1, 2:] - T * tr.u[:-1]).max()
        assert lagged_or_scaled > 1e-4  # the command alone does not explain the motion


# ----------------------------------------------------- parameter mismatch
def test_offset_mismatch_moves_the_true_disc():
    sc = load_scenario("unicycle_crossing")
    res = simulate(sc, duration=3.0, realism={"l_ratio": 3.0})
    tr = res.agents[0]
    l_true = 3.0 * c3bf.make_model("unicycle").params.l
    expect = tr.x[:, :2] + l_true * np.c_[np.cos(tr.x[:, 2]), np.sin(tr.x[:, 2])]
    np.testing.assert_allclose(tr.position, expect, atol=1e-12)
    # the filter still uses its own l: what it saw (rel_p) is measured from the model's point
    l = c3bf.make_model("unicycle").params.l
    model_pt = tr.x[:, :2] + l * np.c_[np.cos(tr.x[:, 2]), np.sin(tr.x[:, 2])]
    c = np.array([sc.obstacles[0].at(t).center for t in tr.t])
    np.testing.assert_allclose(tr.rel_p[:, 0], c - model_pt, atol=1e-12)


def test_wheelbase_mismatch_is_the_plants_dynamics():
    sc = load_scenario("bicycle_turning")
    res = simulate(sc, duration=2.0, realism={"wheelbase_ratio": 1.5})
    tr = res.agents[0]
    p = c3bf.make_model("bicycle").params
    dyn = c3bf.make_model("bicycle", l_f=1.5 * p.l_f, l_r=1.5 * p.l_r).plant().dynamics
    Tc = 1.0 / sc.control_rate
    for j in range(len(tr.t) - 1):
        np.testing.assert_allclose(hold(dyn, tr.x[j], tr.u[j], Tc, sc.substeps), tr.x[j + 1], atol=1e-12)
    assert not np.array_equal(tr.x, simulate(sc, duration=2.0).agents[0].x)


def test_mass_mismatch_of_the_quadrotor_is_its_mass():
    rl = Realism(mass_ratio=1.2)
    model = c3bf.make_model("quadrotor")
    pm = rl.plant_model(model)
    assert pm.params.mass == pytest.approx(1.2 * model.params.mass) and pm.params.l == model.params.l
    assert rl.input_gain(model, "ideal") is None
    sc = load_scenario("quadrotor_pole")
    a = simulate(sc, duration=1.0, realism={"mass_ratio": 1.2}).agents[0]
    b = simulate(sc, duration=1.0).agents[0]
    assert a.x[-1, 2] < b.x[-1, 2] - 1e-3  # heavier: it sinks below the nominal run


def test_mass_mismatch_on_mujoco_scales_the_chassis():
    rl = Realism(mass_ratio=2.0)
    from c3bf.sim.plants.scenes import Car1_10, TurtleBot3Burger

    uni, bic = c3bf.make_model("unicycle"), c3bf.make_model("bicycle")
    assert rl.plant_options(uni, "mujoco", {})["chassis_mass"] == pytest.approx(2 * TurtleBot3Burger.chassis_mass)
    assert rl.plant_options(bic, "mujoco", {"chassis_mass": 1.0})["chassis_mass"] == pytest.approx(2.0)
    assert rl.input_gain(uni, "mujoco") is None and rl.plant_options(uni, "ideal", {}) == {}
    np.testing.assert_allclose(rl.input_gain(uni, "ideal"), [0.5, 0.5])
    np.testing.assert_allclose(rl.input_gain(bic, "ideal"), [0.5, 1.0])


@needs_mujoco
def test_knobs_on_the_mujoco_plant():
    sc = load_scenario("unicycle_crossing")
    base = simulate(sc, duration=2.0, plant="mujoco")
    heavy = simulate(sc, duration=2.0, plant="mujoco", realism={"mass_ratio": 3.0, "position_noise": 0.01})
    assert heavy.meta["realism"]["mass_ratio"] == 3.0 and heavy.meta["plant"] == "mujoco"
    assert not np.array_equal(base.agents[0].x, heavy.agents[0].x)


def test_mismatch_that_does_not_apply_is_an_error():
    with pytest.raises(C3BFInputError, match="l_ratio.*bicycle"):
        simulate("bicycle_turning", duration=1.0, realism={"l_ratio": 1.1})
    with pytest.raises(C3BFInputError, match="wheelbase_ratio.*unicycle"):
        simulate("unicycle_crossing", duration=1.0, realism={"wheelbase_ratio": 1.1})


# ---------------------------------------------------------- input checks
@pytest.mark.parametrize("bad,match", [
    ({"position_noise": -0.1}, "position_noise.*>= 0"), ({"latency": 1.5}, "latency.*integer"),
    ({"mass_ratio": 0.0}, "mass_ratio.*> 0"), ({"obstacle_velocity": "kalman"}, "obstacle_velocity"),
    ({"noise": 0.1}, "expected keys among"), ({"seed": -1}, "seed"),
])
def test_bad_settings_raise(bad, match):
    with pytest.raises(C3BFInputError, match=match):
        make_realism(bad)
    with pytest.raises(C3BFInputError, match="expected a Realism"):
        make_realism([1, 2])


def test_toml_realism_table():
    sc = parse_scenario(_point2d(realism={"position_noise": 0.01, "latency": 2, "obstacle_velocity": "difference"}))
    assert sc.realism == {"position_noise": 0.01, "latency": 2, "obstacle_velocity": "difference"}
    res = simulate(sc)
    assert res.meta["realism"]["latency"] == 2 and compute_metrics(res)["realism"]["position_noise"] == 0.01
    # an argument replaces the table
    assert simulate(sc, realism={}).meta["realism"] == Realism().to_dict()
    assert set(REALISM_KEYS) == {f for f in Realism().to_dict()}


@pytest.mark.parametrize("table,match", [
    ({"noise": 1.0}, r"realism\.noise: expected no such key"),
    ({"latency": 0.5}, r"realism\.latency: expected an integer >= 0"),
    ({"position_noise": "1cm"}, r"realism\.position_noise: expected a finite number >= 0"),
    ({"mass_ratio": -1.0}, r"realism\.mass_ratio: expected a finite number > 0"),
    ({"obstacle_velocity": "kf"}, r"realism\.obstacle_velocity: expected one of"),
    ({"wheelbase_ratio": 1.2}, r"realism\.wheelbase_ratio: expected a bicycle model"),
])
def test_toml_realism_errors_name_the_key(table, match):
    with pytest.raises(ScenarioError, match=match) as exc:
        parse_scenario(_point2d(realism=table), source="s.toml")
    assert "\n" not in str(exc.value) and str(exc.value).startswith("s.toml: ")
