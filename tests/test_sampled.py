"""Sampled-data safety (issue 9 item 4), the quadrotor's tilt limit (item 1) and clearance along the holds."""

from __future__ import annotations

import math
import tomllib
import warnings

import numpy as np
import pytest

import c3bf
from c3bf import SafetyFilter
from c3bf.errors import C3BFInputError
from c3bf.filter.config import SAMPLED_MARGIN_FACTOR, FilterConfig, sampled_margin
from c3bf.models.quadrotor import QuadrotorParams
from c3bf.scenarios import list_scenarios
from c3bf.scenarios.loader import builtin_dir, parse_scenario
from c3bf.sim import simulate
from c3bf.sim.batch import BatchSimulator
from c3bf.sim.clearance import point_rate, segment_min_distance
from c3bf.sim.metrics import compute_metrics

MODELS = ["unicycle", "bicycle", "bicycle-steer", "point2d", "point3d", "quadrotor"]


# ----------------------------------------------------------------- the margin
def test_sampled_margin_is_kappa_times_the_hold_deviation_bound():
    """``delta = 2 (w T + a T^2 / 2)`` with the unicycle's ``a`` written out from its parameters."""
    uni = c3bf.make_model("unicycle")
    p = uni.params
    a = math.hypot(p.a_max + p.l * p.omega_max ** 2, p.v_max * p.omega_max + p.l * p.alpha_max)
    assert uni.hold_bounds() == (0.0, pytest.approx(a, rel=1e-15))
    T = 0.05
    assert sampled_margin(uni, T) == pytest.approx(SAMPLED_MARGIN_FACTOR * 0.5 * a * T * T, rel=1e-15)
    filt = SafetyFilter(uni, sample_period=T, margin=0.01)
    assert filt.margin == pytest.approx(0.01 + sampled_margin(uni, T), rel=1e-15)
    assert filt.config.user_margin == 0.01 and filt.config.sample_period == T
    filt.gamma = 2.0  # rebuilding the config keeps the user's margin and the period, not their sum
    assert filt.margin == pytest.approx(0.01 + sampled_margin(uni, T), rel=1e-15)
    assert SafetyFilter(uni).margin == 0.0  # the library default: the paper's continuous-time filter
    # the paper's bicycle: the slip term moves the car off its heading velocity, first order in T
    bic = c3bf.make_model("bicycle")
    w, _ = bic.hold_bounds()
    assert w == pytest.approx(bic.params.v_max * bic.u_max[1])
    assert sampled_margin(bic, T) > SAMPLED_MARGIN_FACTOR * w * T


def test_sampled_margin_bad_input():
    uni = c3bf.make_model("unicycle")
    for bad in (0.0, -0.05, math.nan, "0.05", True):
        with pytest.raises(C3BFInputError, match="sample_period"):
            SafetyFilter(uni, sample_period=bad)
    with pytest.raises(C3BFInputError, match="cannot bound"):
        SafetyFilter(c3bf.make_model("point2d"), u_min=-np.inf, u_max=np.inf, sample_period=0.05)


@pytest.mark.parametrize("name", MODELS)
def test_hold_bounds_bound_the_motion_of_the_reference_point(name):
    """``|dv_v/dt| <= a`` and ``|dp_v/dt - v_v| <= w`` at random states within the limits, box inputs."""
    model = c3bf.make_model(name)
    q = model.limit_values()
    w_bound, a_bound = model.hold_bounds()
    plant = model.plant()
    rng = np.random.default_rng(7)
    worst_a = worst_w = 0.0
    for _ in range(400):
        x = _state_within_limits(rng, model, q)
        u = np.where(rng.random(model.m) < 0.5, model.u_min, model.u_max)  # box corners are the worst
        pk = model.point(x)
        acc = pk.accel_drift + pk.accel_input @ u
        _, true_v = point_rate(plant, plant.dynamics, x, u)
        worst_a = max(worst_a, float(np.linalg.norm(acc)))
        worst_w = max(worst_w, float(np.linalg.norm(true_v - pk.velocity)))
    assert worst_a <= a_bound * (1 + 1e-12)
    assert worst_w <= w_bound * (1 + 1e-9) + 1e-9
    assert worst_a >= 0.3 * a_bound  # the bound is not vacuous


def _state_within_limits(rng, model, q):
    x = rng.normal(size=model.n)
    k = model.name
    if k == "unicycle":
        x[3] = rng.uniform(-q["v_rev"], q["v_max"])
        x[4] = rng.uniform(-q["omega_max"], q["omega_max"])
    elif k in ("bicycle", "bicycle-steer"):
        x[3] = rng.uniform(q["v_min"], q["v_max"])
        if k == "bicycle-steer":
            x[4] = rng.uniform(-q["delta_max"], q["delta_max"])
    elif k.startswith("point"):
        v = rng.normal(size=model.dim)
        x[model.dim:] = v / np.linalg.norm(v) * rng.uniform(0, q["v_max"])
    else:  # quadrotor: |omega_xy| <= v_max / l (speed barrier), |omega_z| <= yaw_rate_max
        x[6:9] = rng.uniform(-q["tilt_max"], q["tilt_max"], 3)
        wxy = rng.normal(size=2)
        x[9:11] = wxy / np.linalg.norm(wxy) * rng.uniform(0, q["v_max"] / model.params.l)
        x[11] = rng.uniform(-q["yaw_rate_max"], q["yaw_rate_max"])
    return x


# ------------------------------------------------- the study's random encounters
#: encounters of c3bf.study.generators (unicycle, seed 0) found by searching samples 0-299: the paper's
#: bare filter overlaps the obstacle in each although every QP is feasible
OVERLAP_SAMPLES = (109, 172, 224, 247)


def test_study_encounters_that_overlap_with_every_qp_feasible_do_not_with_the_margin():
    warnings.simplefilter("ignore")
    from c3bf.study.compare import simulate_samples
    from c3bf.study.generators import generate_sample

    samples = [generate_sample("unicycle", 0, i) for i in OVERLAP_SAMPLES]
    bare = simulate_samples("unicycle", "c3bf", samples, bare=True, backend="numpy")
    assert np.all(bare.infeasible_steps == 0) and np.all(bare.collided)
    assert bare.min_clearance.max() < 0.0
    new = simulate_samples("unicycle", "c3bf", samples, backend="numpy")  # the study's default
    assert np.all(new.infeasible_steps == 0)
    assert not new.collided.any() and new.min_clearance.min() > 0.0
    # the margin alone (no limit rows) removes the overlaps of the start-safe encounter (172) and of
    # the grazes; the guarantee needs h >= 0 at the start
    from c3bf.study.compare import CONTROL_DT, effective_margin

    assert effective_margin("unicycle") == pytest.approx(sampled_margin(c3bf.make_model("unicycle"), CONTROL_DT))
    assert effective_margin("unicycle", 0.01, bare=True) == 0.01


def test_compare_rows_say_whether_the_run_was_bare():
    warnings.simplefilter("ignore")
    from c3bf.study.compare import run_chunk

    bare = run_chunk("unicycle", ("c3bf",), 0, [172], bare=True)[0]
    new = run_chunk("unicycle", ("c3bf",), 0, [172])[0]
    assert bare["collided"] and bare["infeasible_steps"] == 0
    assert not new["collided"] and new["min_clearance_m"] > 0.0
    assert new["max_speed_mps"] <= 0.22 + c3bf.make_model("unicycle").params.l * 2.84 + 1e-9


# ---------------------------------------------------------- clearance along holds
def _fast_pass(dt_ctrl: float = 0.05, substeps: int = 2):
    """A point mass at 5 m/s past a 1 cm disc whose closest approach falls between two RK4 steps."""
    v, h = 5.0, dt_ctrl / substeps
    x_ob = 1.0 + 0.5 * v * h  # half-way between the RK4 steps at x = 1.0 and 1.0 + v h
    lateral = 0.1 + 0.01 - 0.001  # 1 mm overlap at closest approach
    return v, h, x_ob, lateral


def test_engine_checks_the_clearance_between_rk4_steps():
    v, h, x_ob, lateral = _fast_pass(0.02, 2)
    sc = parse_scenario({
        "name": "fast_pass", "description": "a fast point mass grazing a small disc between two RK4 steps",
        "duration": 0.4, "dt": h, "control_rate": 50.0,
        "robot": {"model": "point2d", "state": [0.0, 0.0, v, 0.0]},
        "reference": {"type": "velocity", "velocity": [v, 0.0]},
        "filter": {"barrier": "c3bf", "limits": False},
        "obstacles": [{"shape": "circle", "center": [x_ob, lateral], "radius": 0.01}],
    })
    m = compute_metrics(simulate(sc, "none"))
    assert m["min_clearance_at_instants_m"] > 1e-3  # every control instant and RK4 step is clear
    assert m["collided"] and m["min_clearance_m"] == pytest.approx(-1e-3, abs=2e-6)


def test_batch_simulator_checks_the_clearance_between_rk4_steps():
    v, h, x_ob, lateral = _fast_pass(0.05, 2)
    sim = BatchSimulator("point2d", None, control_dt=0.05, substeps=2, duration=0.4, backend="numpy",
                         u_min=0.0, u_max=0.0)
    res = sim.run(np.array([[0.0, 0.0, v, 0.0]]), np.array([[100.0, 0.0]]), np.array([[[x_ob, lateral]]]),
                  radii=np.array([[0.01]]))
    assert res.collided[0] and res.min_clearance[0] == pytest.approx(-1e-3, abs=2e-6)


def test_segment_min_is_exact_for_quadratic_relative_motion():
    rng = np.random.default_rng(3)
    q0, v0, a = rng.normal(size=(3, 2))
    h = 0.1
    q1, v1 = q0 + v0 * h + 0.5 * a * h * h, v0 + a * h
    tau = np.linspace(0, 1, 9)[:, None]
    exact = np.linalg.norm(q0 + v0 * tau * h + 0.5 * a * (tau * h) ** 2, axis=1).min()
    assert segment_min_distance(q0, v0, q1, v1, h) == pytest.approx(exact, rel=1e-13)


# ----------------------------------------------------------- scenarios: the key
def test_scenarios_use_the_sampled_margin_unless_told_not_to():
    base = tomllib.loads((builtin_dir() / "unicycle_crossing.toml").read_text())
    base.pop("expect", None)
    on = simulate(parse_scenario(dict(base, duration=0.5)))
    off = simulate(parse_scenario(dict(base, duration=0.5, filter=dict(base["filter"], sampled_margin=False))))
    uni = c3bf.make_model("unicycle")
    assert on.agents[0].sampled_margin == pytest.approx(sampled_margin(uni, on.control_dt))
    assert off.agents[0].sampled_margin == 0.0
    np.testing.assert_allclose(on.agents[0].r - off.agents[0].r, on.agents[0].sampled_margin)
    assert compute_metrics(on)["sampled_margin_m"] == on.agents[0].sampled_margin
    with pytest.raises(c3bf.errors.ScenarioError, match="sampled_margin"):
        parse_scenario(dict(base, filter=dict(base["filter"], sampled_margin="yes")))


# ------------------------------------------------------------- quadrotor tilt
def _tilt_rates(x):
    phi, th, w = x[6], x[7], x[9:12]
    return np.array([w[0] + math.sin(phi) * math.tan(th) * w[1] + math.cos(phi) * math.tan(th) * w[2],
                     math.cos(phi) * w[1] - math.sin(phi) * w[2]])


def test_quadrotor_tilt_rows_are_the_hocbf_conditions():
    """Rows ``roll/pitch_max/min`` equal ``h_ddot + 2 k h_dot + k^2 h`` of ``h = tilt_max -+ s`` (finite differences)."""
    quad = c3bf.make_model("quadrotor")
    q = quad.limit_values()
    k, smax = q["tilt_gain"], q["tilt_max"]
    rng = np.random.default_rng(11)
    for _ in range(10):
        x = rng.normal(size=12)
        x[6:8] = rng.uniform(-0.5, 0.5, 2)
        u = rng.uniform(quad.u_min, quad.u_max)
        A, b, names = quad.limit_rows(x)
        xd = quad.dynamics(x, u)
        eps = 1e-6
        s_ddot = (_tilt_rates(x + eps * xd) - _tilt_rates(x - eps * xd)) / (2 * eps)
        s_dot = _tilt_rates(x)
        np.testing.assert_allclose(s_dot, xd[6:8], rtol=1e-12, atol=1e-12)
        for j, ang in enumerate(("roll", "pitch")):
            s = x[6 + j]
            upper = -s_ddot[j] - 2 * k * s_dot[j] + k * k * (smax - s)
            lower = s_ddot[j] + 2 * k * s_dot[j] + k * k * (smax + s)
            res = A @ u - b
            assert res[names.index(f"{ang}_max")] == pytest.approx(upper, rel=1e-6, abs=1e-5)
            assert res[names.index(f"{ang}_min")] == pytest.approx(lower, rel=1e-6, abs=1e-5)
        # the relative degree is two: the tilt barrier's first derivative has no input
        g = quad.g(x)
        assert np.allclose(g[6:8], 0.0)


def test_quadrotor_tilt_limit_holds_in_flight():
    """A Crazyflie told to fly at 2.1x its speed: roll and pitch stay within ``tilt_max`` with the limits on."""
    warnings.simplefilter("ignore")
    base = tomllib.loads((builtin_dir() / "quadrotor_oncoming.toml").read_text())
    base.pop("expect")
    tilt = {}
    for lim in (True, {"tilt_max": 0.25}):
        d = dict(base, duration=3.0, filter=dict(base["filter"], limits=lim),
                 reference=dict(base["reference"], velocity=[2.1, 0.0, 0.0]))
        r = simulate(parse_scenario(d))
        assert not compute_metrics(r)["collided"]
        tilt[str(lim)] = float(np.abs(r.agents[0].x[:, 6:8]).max())
    assert tilt["True"] <= QuadrotorParams().tilt_max
    assert tilt[str({"tilt_max": 0.25})] <= 0.25 * 1.02
    assert tilt["True"] > 0.25 * 1.02  # the tighter limit changed the flight


def test_quadrotor_limit_defaults_include_tilt_and_yaw_rate():
    quad = c3bf.make_model("quadrotor", tilt_max=0.4, yaw_rate_max=3.0)
    q = quad.limit_values()
    assert q["tilt_max"] == 0.4 and q["yaw_rate_max"] == 3.0
    names = quad.limit_rows(np.zeros(12)).names
    assert names == ("v_max", "roll_max", "roll_min", "pitch_max", "pitch_min", "yaw_rate_max", "yaw_rate_min")
    for bad in ({"tilt_max": 0.0}, {"tilt_max": 2.0}, {"yaw_rate_max": -1.0}):
        with pytest.raises(C3BFInputError):
            c3bf.make_model("quadrotor", **bad)


# --------------------------------------------------------------- issue 9, "done when"
#: the zero-order hold lets a limit be passed by a little between the rows' samples (docs/validity.md)
ZOH_TOL = 0.02


@pytest.mark.slow
@pytest.mark.parametrize("name", [s.name for s in list_scenarios()])
def test_done_when_every_builtin_scenario(name):
    """Issue 9 "done when", per built-in scenario with the defaults (limits and sampled-data margin on):
    no robot beyond its speed limit (+ the ZOH tolerance), and no overlap at any depth along the holds
    when every QP was feasible; and no frozen robot: every robot reaches a quarter of its speed limit and
    travels at least 0.1 m (the rest-start cases from rest on a free line are tests/test_rest_start.py)."""
    warnings.simplefilter("ignore")
    res = simulate(name)
    m = compute_metrics(res)
    for a, tr in zip(m["agents"], res.agents):
        assert a["limits"] is True and a["sampled_margin_m"] > 0.0
        assert a["peak_speed"] <= a["speed_limit"] * (1 + ZOH_TOL), (a["name"], a["peak_speed"], a["speed_limit"])
        assert tr.hold_clearance is not None and np.isfinite(tr.hold_clearance[:-1]).all()  # the holds were checked
        travelled = float(np.linalg.norm(np.diff(np.asarray(tr.position), axis=0), axis=1).sum())
        assert a["peak_speed"] >= 0.25 * a["speed_limit"] and travelled >= 0.1, (a["name"], a["peak_speed"], travelled)
        if a["infeasible_steps"] == 0:
            assert not a["collided"] and a["min_clearance_m"] >= 0.0, (a["name"], a["min_clearance_m"])


# ------------------------------------------------------------- c3bf-horizon tau
def test_horizon_for_scene_covers_braking_and_getting_out_of_the_way():
    """``tau = max(1 s, (v_max + v_obs) / a_max + 4 r_max / v_max)``, fixed (what the kernels take)."""
    from c3bf.barriers.horizon import TAU_FACTOR, TAU_MIN, HorizonC3BF

    uni = c3bf.make_model("unicycle")
    bar = HorizonC3BF.for_scene(uni, obstacle_speed=0.44, radius=0.46)
    assert bar.tau == pytest.approx((0.22 + 0.44) / 1.0 + TAU_FACTOR * 0.46 / 0.22, rel=1e-15)
    assert bar.horizon(0.1) == bar.tau  # one horizon for every obstacle
    fast = HorizonC3BF.for_scene(c3bf.make_model("point2d"), obstacle_speed=4.0, radius=0.5)
    assert fast.tau == pytest.approx((1.0 + 4.0) / 2.0 + TAU_FACTOR * 0.5 / 1.0)
    assert HorizonC3BF.for_scene(c3bf.make_model("point2d", v_max=100.0, a_max=1e6), 0.0, 0.01).tau == TAU_MIN
    with pytest.raises(C3BFInputError):
        HorizonC3BF.for_scene(uni, obstacle_speed=-1.0, radius=0.4)
    # the study's horizon: the generator's fastest obstacle (2 v_r) and largest enclosing radius
    from c3bf.study.compare import study_barrier

    sb = study_barrier("unicycle", "c3bf-horizon")
    r_max = 0.35 + uni.default_radius + sampled_margin(uni, 0.05)
    assert sb.tau == pytest.approx((0.22 + 0.44) / 1.0 + TAU_FACTOR * r_max / 0.22, rel=1e-12)
    assert study_barrier("unicycle", "c3bf") == "c3bf"


def test_scenarios_give_c3bf_horizon_the_scene_horizon():
    base = tomllib.loads((builtin_dir() / "unicycle_drifting_field.toml").read_text())
    base.pop("expect", None)
    filt = dict(base["filter"])
    filt.pop("options")  # no tau, no v_max: the scene's horizon
    res = simulate(parse_scenario(dict(base, duration=0.2, filter=filt)))
    tr = res.agents[0]
    from c3bf.barriers.horizon import TAU_FACTOR

    q = c3bf.make_model("unicycle").limit_values()
    v_obs = max(float(np.linalg.norm(ob.velocity)) for ob in res.obstacles)
    tau = max(1.0, (q["v_max"] + max(v_obs, q["v_max"])) / 1.0 + TAU_FACTOR * float(tr.r.max()) / q["v_max"])
    # h at t = 0 for the widest obstacle, recomputed with that fixed horizon
    from c3bf.barriers.horizon import HorizonC3BF

    j = int(np.argmax(tr.r[0]))
    h, *_ = HorizonC3BF(tau=tau).value_and_grad(tr.rel_p[0, j][None], tr.rel_v[0, j][None],
                                                np.array([tr.r[0, j]]), None)
    assert float(tr.h[0, j]) == pytest.approx(float(np.asarray(h).ravel()[0]), rel=1e-9, abs=1e-12)
