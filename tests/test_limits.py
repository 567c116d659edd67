"""Speed and state limits in the QP (issue 9 item 1): the model's limit barriers, hard, on by default."""

from __future__ import annotations

import tomllib
import warnings

import numpy as np
import pytest

import c3bf
from c3bf import SafetyFilter
from c3bf.batch import BatchSafetyFilter
from c3bf.errors import C3BFInputError
from c3bf.geometry import Obstacle
from c3bf.scenarios.loader import ScenarioError, builtin_dir, parse_scenario
from c3bf.sim import simulate
from c3bf.sim.integrate import rk4_step
from c3bf.sim.metrics import compute_metrics

MODELS = ["unicycle", "bicycle", "bicycle-steer", "point2d", "point3d", "quadrotor"]
#: the zero-order hold lets a limit be passed by a little between the rows' samples (docs/validity.md)
ZOH_TOL = 0.02


def _random_state(rng, model):
    x = rng.normal(size=model.n)
    if model.name == "quadrotor":
        x[6:9] *= 0.3
    return x


def _limit_barriers(model, x, q):
    """The limit barriers ``h_l(x)`` written out independently of the rows (for the Lie-derivative check)."""
    k = model.name
    if k == "unicycle":
        v, w = x[3], x[4]
        return np.array([q["v_max"] - v, v + q["v_rev"], q["omega_max"] - w, q["omega_max"] + w])
    if k in ("bicycle", "bicycle-steer"):
        v = x[3]
        out = [q["v_max"] - v, v - q["v_min"]]
        if k == "bicycle-steer":
            out += [q["delta_max"] - x[4], q["delta_max"] + x[4]]
        return np.array(out)
    if k.startswith("point"):
        v = x[model.dim:]
        return np.array([(q["v_max"] ** 2 - v @ v) / (2 * q["v_max"])])
    from c3bf.models.quadrotor import LIMIT_EPS_V, LIMIT_EPS_W
    vv = model.point(x).velocity
    return np.array([q["v_max"] - np.sqrt(vv @ vv + LIMIT_EPS_V ** 2)
                     - model.params.l * np.sqrt(x[9:11] @ x[9:11] + LIMIT_EPS_W ** 2),
                     q["yaw_rate_max"] - x[11], q["yaw_rate_max"] + x[11]])


#: limit rows of relative degree two (HOCBF rows, checked in tests/test_sampled.py)
_DEGREE_TWO = ("roll_max", "roll_min", "pitch_max", "pitch_min")


@pytest.mark.parametrize("name", MODELS)
def test_limit_rows_are_the_cbf_conditions_of_the_limit_barriers(name):
    """Row l is ``L_g h_l u >= -(L_f h_l + k h_l)``: checked by central differences of ``h_l`` along the dynamics."""
    model = c3bf.make_model(name)
    q = model.limit_values()
    rng = np.random.default_rng(len(name))
    for _ in range(5):
        x = _random_state(rng, model)
        u = rng.uniform(model.u_min, model.u_max)
        A, b, names = model.limit_rows(x)
        assert A.shape == (len(names), model.m) and b.shape == (len(names),)
        eps = 1e-6
        xd = model.dynamics(x, u)
        hdot = (_limit_barriers(model, x + eps * xd, q) - _limit_barriers(model, x - eps * xd, q)) / (2 * eps)
        # A u - b = h_dot + k h (the relative-degree-one rows)
        one = [i for i, nm in enumerate(names) if nm not in _DEGREE_TWO]
        np.testing.assert_allclose((A @ u - b)[one], hdot + q["gain"] * _limit_barriers(model, x, q),
                                   rtol=1e-5, atol=1e-6)
        # over batch axes: row i equals the single state
        X = np.stack([x, 2 * x])
        Ab, bb, _ = model.limit_rows(X)
        np.testing.assert_allclose(Ab[0], A, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(bb[0], b, rtol=1e-13, atol=1e-15)


def _head_on_turtlebot(limits, pair=False):
    """A TurtleBot3 at 0.22 m/s, an obstacle head-on at 3x its speed (issue 9): min and max of v, infos.

    ``pair``: a full weight ``W`` (the general QP instead of the closed form)."""
    model = c3bf.make_model("unicycle")
    f = SafetyFilter(model, "c3bf", limits=limits, weights=[[1.0, 0.1], [0.1, 1.0]] if pair else None)
    x = np.array([0.0, 0.0, 0.0, 0.22, 0.0])
    c, cv, dt = np.array([3.0, 0.0]), np.array([-0.66, 0.0]), 0.05
    vs, infos = [], []
    for _ in range(int(20.0 / dt)):
        u, info = f(x, np.zeros(2), [Obstacle(center=c, velocity=cv, radius=0.2)])
        infos.append(info)
        for _ in range(5):
            x = rk4_step(model.dynamics, x, u, dt / 5)
            vs.append(x[3])
        c = c + dt * cv
    return min(vs), max(vs), infos


def test_head_on_turtlebot_keeps_its_speed_limits():
    """Limits on by default: never beyond 0.22 m/s forward or the 0.22 m/s reverse limit (main: -0.61 m/s)."""
    vmin, vmax, infos = _head_on_turtlebot(True)
    assert vmax <= 0.22 + 1e-9 and vmin >= -0.22 - 1e-9
    free_min, _, _ = _head_on_turtlebot(False)
    assert free_min < -0.5  # the escape the limits forbid


@pytest.mark.parametrize("weights", [None, [[1.0, 0.1], [0.1, 1.0]], "two obstacles"])
def test_limits_stay_hard_in_a_conflict(weights):
    """At the reverse limit with an obstacle closing fast head-on, every path (closed form, general QP
    with a full W, two obstacles) keeps ``a >= 0``, reports 'infeasible' and names ``v_rev``."""
    model = c3bf.make_model("unicycle")
    W = None if weights == "two obstacles" else weights
    f = SafetyFilter(model, "c3bf", weights=W)
    x = np.array([0.0, 0.0, 0.0, -0.22, 0.0])
    obs = [Obstacle(center=[0.8, 0.0], velocity=[-0.66, 0.0], radius=0.2)]
    if weights == "two obstacles":
        obs.append(Obstacle(center=[0.8, 0.05], velocity=[-0.66, 0.0], radius=0.2))
    for call in (f, f.call_reference):
        u, info = call(x, np.zeros(2), obs)
        assert info.status == "infeasible" and "v_rev" in info.limits_active
        assert u[0] >= -1e-9  # a >= -k (v + v_rev) = 0: no more reverse acceleration
        assert info.slack.max() > 0  # the safety row gave
        assert (info.solver == "closed_form") == (weights is None)


def test_safety_gives_way_to_the_limits_and_says_so():
    """Obstacle faster than the robot can reverse: the limits stay hard, the step is 'infeasible' and
    ``info.limits_active`` names the binding limit."""
    vmin, _, infos = _head_on_turtlebot(True)
    conflicted = [i for i in infos if i.status == "infeasible"]
    assert conflicted, "the scene must make safety and limits conflict"
    assert any("v_rev" in i.limits_active for i in conflicted)
    assert vmin >= -0.22 - 1e-9
    assert any(i.slack.max() > 0 for i in conflicted)  # the safety row is what gave


def test_quadrotor_reference_above_its_speed_limit():
    """A Crazyflie told to fly at 2.1 m/s (2.1x its limit) with an oncoming ball: |p_dot| <= v_max."""
    warnings.simplefilter("ignore")
    base = tomllib.loads((builtin_dir() / "quadrotor_oncoming.toml").read_text())
    peaks = {}
    for lim in (True, False):
        d = dict(base, duration=5.0)
        d.pop("expect")
        d["filter"] = dict(base["filter"], limits=lim)
        d["reference"] = dict(base["reference"], velocity=[2.1, 0.0, 0.0])
        m = compute_metrics(simulate(parse_scenario(d)))
        assert not m["collided"]
        peaks[lim] = (m["peak_speed"], m["speed_limit"])
    assert peaks[True][1] == 1.0 and peaks[True][0] <= 1.0 * (1 + ZOH_TOL)
    assert peaks[False][0] > 2.0


@pytest.mark.parametrize("name", MODELS)
def test_fast_path_equals_reference_path_with_limits(name):
    model = c3bf.make_model(name)
    rng = np.random.default_rng(7 + len(name))
    f = SafetyFilter(model, "c3bf")
    seen = set()
    for k in range(30):
        x = _random_state(rng, model)
        obs = [Obstacle(center=model.position(x) + rng.normal(size=model.dim), velocity=rng.normal(size=model.dim) * 0.3,
                        radius=0.2) for _ in range(k % 3)]
        u_ref = rng.uniform(model.u_min, model.u_max)
        u1, i1 = f(x, u_ref, obs)
        u2, i2 = f.call_reference(x, u_ref, obs)
        np.testing.assert_allclose(u1, u2, rtol=0, atol=1e-9)
        assert i1.status == i2.status and i1.limits_active == i2.limits_active
        assert np.all(u1 >= model.u_min - 1e-12) and np.all(u1 <= model.u_max + 1e-12)
        if i1.status == "optimal":  # every limit row holds
            A, b, _ = model.limit_rows(x)
            assert np.all(A @ u1 - b >= -1e-7 * (1 + np.abs(b)))
        seen.add(i1.status)
    assert "optimal" in seen


@pytest.mark.parametrize("name", MODELS)
def test_batch_filter_with_limits_equals_single_filter(name):
    model = c3bf.make_model(name)
    rng = np.random.default_rng(11)
    X = np.stack([_random_state(rng, model) for _ in range(5)])
    U = rng.uniform(model.u_min, model.u_max, size=(5, model.m))
    C = rng.normal(size=(3, model.dim)) * 1.5
    R = np.full(3, 0.25)
    ub, info = BatchSafetyFilter(model, "c3bf", limits=True)(X, U, C, None, R)
    single = SafetyFilter(model, "c3bf")
    for i in range(5):
        us, si = single(X[i], U[i], [Obstacle(center=C[j], radius=0.25) for j in range(3)])
        np.testing.assert_allclose(ub[i], us, rtol=0, atol=1e-9)
        assert info.status[i] == si.status


def test_limits_option_overrides_and_validation():
    model = c3bf.make_model("unicycle")
    f = SafetyFilter(model, limits={"v_max": 0.1})
    assert f.limits["v_max"] == 0.1 and f.limits["v_rev"] == 0.22
    u, info = f(np.array([0.0, 0.0, 0.0, 0.1, 0.0]), [1.0, 0.0])
    assert u[0] <= 1e-12 and "v_max" in info.limits_active
    assert SafetyFilter(model, limits=False).limits is None
    assert SafetyFilter(model).limits == model.limit_values()
    f.limits = False  # the option is rebuilt and re-validated like the others
    assert f(np.array([0.0, 0.0, 0.0, 0.1, 0.0]), [1.0, 0.0])[0][0] == 1.0
    with pytest.raises(C3BFInputError, match="unknown limit"):
        SafetyFilter(model, limits={"speed": 1.0})
    with pytest.raises(C3BFInputError, match="v_max"):
        SafetyFilter(model, limits={"v_max": -1.0})
    with pytest.raises(C3BFInputError, match="limits"):
        SafetyFilter(model, limits="yes")


def test_scenario_limits_key():
    base = tomllib.loads((builtin_dir() / "unicycle_turning.toml").read_text())
    base["robot"]["state"][3] = 0.05  # start below the overridden limit
    d = dict(base, filter=dict(base.get("filter", {}), limits={"v_max": 0.1, "v_rev": 0.1}))
    sc = parse_scenario(d)
    assert sc.agents[0].filter.limits == {"v_max": 0.1, "v_rev": 0.1}
    m = compute_metrics(simulate(sc, duration=3.0))
    assert m["speed_limit"] == 0.1 and m["limits"] is True
    assert 0.09 < m["peak_speed"] <= 0.1 + 1e-9  # the reference cruises at 0.15 m/s
    off = compute_metrics(simulate(parse_scenario(dict(base, filter=dict(base.get("filter", {}), limits=False))),
                                   duration=3.0))
    assert off["limits"] is False and off["peak_speed"] > 0.14 and off["speed_limit"] == 0.22
    d = dict(base, filter=dict(base.get("filter", {}), limits="on"))
    with pytest.raises(ScenarioError, match="limits"):
        parse_scenario(d)
    d = dict(base, filter=dict(base.get("filter", {}), limits={"delta_max": 0.3}))  # a car's limit
    with pytest.raises(ScenarioError, match="filter.limits.*unknown limit"):
        parse_scenario(d)


# every built-in scenario's speed limit: tests/test_sampled.py::test_done_when_every_builtin_scenario (issue 9)
