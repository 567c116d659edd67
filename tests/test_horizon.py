"""The time-horizon C3BF (``c3bf-horizon``, issue 9 item 3).

Its Lie derivatives are checked with every other barrier in tests/test_derivatives.py
(finite differences along RK4 with the obstacle moving, and sympy, for every model,
with ``tau`` drawn so that both branches are exercised).  Here:

* the sign of ``h`` against an independent closest-approach computation: ``h >= 0``
  iff the straight relative motion stays out of the disc/sphere for ``t`` in ``[0, tau]``;
  ``h = h_c3bf`` where the closest approach is within ``tau``; ``h >= h_c3bf`` always;
* the regularisation is conservative (never above the exact value), C1 at ``v = 0``,
  never NaN; the float twin equals the vectorised one;
* ``tau`` is validated and defaults to ``max(1 s, 4 r / v_max)``;
* the drifting-field scene of issue 9 (built-in ``unicycle_drifting_field``): the C3BF
  QP is infeasible (confirmed by an LP), the horizon QP is feasible, and the run is
  collision-free and reaches the goal.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy.optimize import linprog

import c3bf
from c3bf.barriers import base as base_module
from c3bf.barriers.base import stack_obstacles
from c3bf.barriers.horizon import TAU_FACTOR, TAU_MIN, HorizonC3BF
from c3bf.errors import C3BFInputError
from c3bf.scenarios import load_scenario
from c3bf.sim import simulate
from c3bf.sim.metrics import compute_metrics

SCENE = "unicycle_drifting_field"


def _one(barrier, p, v, r):
    h, hp, hv, flags = barrier.value_and_grad(np.atleast_2d(p), np.atleast_2d(v), np.atleast_1d(float(r)), None)
    return float(h[0]), hp[0], hv[0], int(flags[0])


def _samples(rng, n, d=None):
    """Relative states outside the inflated obstacle, many near the horizon's boundary."""
    for _ in range(n):
        dim = d or int(rng.choice([2, 3]))
        r = rng.uniform(0.2, 0.8)
        p = rng.normal(size=dim)
        p *= rng.uniform(1.05 * r, 4.0) / np.linalg.norm(p)
        v = rng.normal(size=dim)
        speed = rng.uniform(0.02, 2.0)
        if rng.uniform() < 0.5:  # roughly at the vehicle, closest approach near tau = 2 s
            v = -p / np.linalg.norm(p) + 0.3 * rng.normal(size=dim)
            speed = rng.uniform(0.5, 1.5) * np.linalg.norm(p) / 2.0
        v *= speed / np.linalg.norm(v)
        yield p, v, r


def _closest_within(p, v, tau):
    """Exact closest approach of ``p + v t`` over ``t`` in ``[0, tau]``: (distance, unclipped t_c)."""
    t_c = -float(p @ v) / float(v @ v)
    t = min(max(t_c, 0.0), tau)
    return float(np.linalg.norm(p + v * t)), t_c


def test_sign_is_no_collision_within_tau():
    rng = np.random.default_rng(90)
    hz, cone = c3bf.make_barrier("c3bf-horizon", tau=2.0), c3bf.make_barrier("c3bf")
    counts = {"beyond_safe": 0, "beyond_unsafe": 0, "within_unsafe": 0}
    for p, v, r in _samples(rng, 4000):
        h, *_ = _one(hz, p, v, r)
        hc, *_ = _one(cone, p, v, r)
        dist, t_c = _closest_within(p, v, 2.0)
        assert h >= hc - 1e-12  # a relaxation of the paper's constraint, never a tightening
        if abs(dist - r) < 1e-3 * r:
            continue  # the regularisation may flip the sign on the boundary itself
        assert (h >= 0) == (dist >= r), (p, v, r, h, dist)
        if t_c <= 2.0:
            assert h == pytest.approx(hc, abs=1e-12)  # the paper's barrier where the closest approach is within tau
            counts["within_unsafe"] += dist < r
        else:
            counts["beyond_unsafe" if dist < r else "beyond_safe"] += 1
            if dist < r:  # collision within tau, closest approach later: h between h_c3bf and 0
                assert hc <= h < 0
    assert min(counts.values()) > 100, counts


def _exact(p, v, r, tau):
    """The unregularised ``h_tau`` written from its definition: ``|v|^2 (d_tau^2 - r^2) / (|v| s - <p, v>)``."""
    s = math.sqrt(p @ p - r * r)
    speed = float(np.linalg.norm(v))
    pv = float(p @ v)
    t_c = -pv / speed**2
    if t_c <= tau:
        return pv + speed * s
    return speed**2 * (float(np.linalg.norm(p + tau * v)) ** 2 - r * r) / (speed * s - pv)


def test_regularisation_is_conservative_and_small():
    rng = np.random.default_rng(91)
    hz = c3bf.make_barrier("c3bf-horizon", tau=1.5)
    eps = base_module.SPEED_EPS
    for p, v, r in _samples(rng, 2000):
        if rng.uniform() < 0.3:
            v = v * rng.uniform(1e-5, 1e-3) / np.linalg.norm(v)  # the low-speed regime
        h, *_ = _one(hz, p, v, r)
        exact = _exact(p, v, r, 1.5)
        s = math.sqrt(p @ p - r * r)
        assert h <= exact + 1e-12
        assert exact - h <= eps * (s + r) + 1e-12


def test_c1_at_zero_relative_velocity_and_never_nan():
    hz = c3bf.make_barrier("c3bf-horizon", tau=3.0)
    p, r = np.array([1.5, 0.4]), 0.5
    h0, hp0, hv0, _ = _one(hz, p, np.zeros(2), r)
    assert h0 == 0.0 and np.all(np.isfinite(hp0)) and np.all(np.isfinite(hv0))
    # the gradient is continuous through v = 0 from every direction (no kink as for max(<p,v>, 0))
    for ang in np.linspace(0, 2 * np.pi, 13):
        e = np.array([np.cos(ang), np.sin(ang)])
        for step, tol in ((1e-9, 1e-3), (1e-10, 1e-4), (1e-11, 1e-5)):  # -> hv0 (C1: no jump, whatever the direction)
            _, _, hv, _ = _one(hz, p, step * e, r)
            np.testing.assert_allclose(hv, hv0, rtol=0, atol=tol)
        fd = (_one(hz, p, 1e-9 * e, r)[0] - _one(hz, p, -1e-9 * e, r)[0]) / 2e-9
        assert fd == pytest.approx(hv0 @ e, abs=1e-3)
    # degenerate inputs: at the centre, on the boundary, inside, at rest
    for q in ([0.0, 0.0], [0.5, 0.0], [0.3, 0.1], [0.5 + 1e-12, 0.0]):
        for vel in ([0.0, 0.0], [-1.0, 0.0], [1e-9, 0.0], [0.0, 2.0]):
            h, hp, hv, flags = _one(hz, np.array(q), np.array(vel), r)
            assert np.isfinite(h) and np.all(np.isfinite(hp)) and np.all(np.isfinite(hv))
    inside = _one(hz, np.array([0.3, 0.0]), np.array([-0.2, 0.0]), r)
    assert inside[0] < 0 and inside[3] & c3bf.barriers.FLAG_INSIDE


def test_float_twin_equals_vectorised():
    rng = np.random.default_rng(92)
    for hz in (c3bf.make_barrier("c3bf-horizon", tau=0.7), c3bf.make_barrier("c3bf-horizon")):
        assert hz.fast_kernel() is not None
        for p, v, r in _samples(rng, 300):
            if rng.uniform() < 0.2:
                p = p * rng.uniform(0.5, 1.01) * r / np.linalg.norm(p)  # band and inside
            h, hp, hv, flags = _one(hz, p, v, r)
            hs, hps, hvs, fs = hz.scalar_value_and_grad(list(p), list(v), float(r), None)
            assert hs == pytest.approx(h, rel=1e-12, abs=1e-14)
            np.testing.assert_allclose(hps, hp, rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(hvs, hv, rtol=1e-12, atol=1e-14)
            assert fs == flags


def test_tau_default_and_validation():
    uni = c3bf.make_model("unicycle")
    b = HorizonC3BF.for_model(uni)
    assert b.v_max == uni.params.v_max
    assert b.horizon(0.355) == pytest.approx(TAU_FACTOR * 0.355 / 0.22)
    assert b.horizon(0.01) == TAU_MIN
    np.testing.assert_allclose(b.horizon(np.array([0.01, 0.355])), [TAU_MIN, TAU_FACTOR * 0.355 / 0.22])
    assert c3bf.make_barrier("c3bf-horizon").horizon(0.5) == pytest.approx(max(TAU_MIN, TAU_FACTOR * 0.5))
    assert c3bf.make_barrier("c3bf-horizon", tau=2.5).horizon(0.1) == 2.5
    assert "c3bf-horizon" in c3bf.available_barriers()
    for bad in (0.0, -1.0, math.inf, math.nan, True, "2"):
        with pytest.raises(C3BFInputError, match="c3bf-horizon tau: expected a finite number > 0 \\(s\\)"):
            c3bf.make_barrier("c3bf-horizon", tau=bad)
    with pytest.raises(C3BFInputError, match="c3bf-horizon v_max: expected a finite number > 0 \\(m/s\\)"):
        c3bf.make_barrier("c3bf-horizon", v_max=0.0)


# ---------------------------------------------------------------------------- the scene of issue 9
def _filter_at_start(barrier_name):
    sc = load_scenario(SCENE)
    agent = sc.agents[0]
    model = c3bf.make_model(agent.model, **agent.params)
    opts = agent.filter.options if barrier_name == agent.filter.barrier else {}
    filt = c3bf.SafetyFilter(model, c3bf.make_barrier(barrier_name, **opts), gamma=agent.filter.gamma,
                             weights=agent.filter.weights, u_min=-np.inf, u_max=np.inf, margin=agent.filter.margin)
    return sc, model, filt, np.array(agent.state)


def _lp_feasible(Lf, Lg, h, gamma):
    """Is ``{u : Lf + Lg u + gamma h >= 0 for every obstacle}`` non-empty?  (an LP, unbounded u)."""
    m = Lg.shape[1]
    res = linprog(np.zeros(m), A_ub=-Lg, b_ub=Lf + gamma * h, bounds=[(None, None)] * m, method="highs")
    assert res.status in (0, 2), res.message
    return res.status == 0


def test_scene_has_twenty_drifting_obstacles_three_in_conflict():
    sc = load_scenario(SCENE)
    assert len(sc.obstacles) == 20 and all(ob.velocity.any() for ob in sc.obstacles)
    assert all(np.linalg.norm(ob.velocity) <= 0.1 + 1e-5 for ob in sc.obstacles)  # slowly drifting (<= 0.1 m/s)
    x0 = np.array(sc.agents[0].state)
    assert np.all(x0[3:] == 0)  # at rest
    pv = c3bf.make_model("unicycle").position(x0)
    dist = sorted(float(np.linalg.norm(ob.center - pv)) for ob in sc.obstacles)
    np.testing.assert_allclose(dist[:3], [2.3, 4.3, 4.8], atol=0.01)


def test_scene_c3bf_infeasible_horizon_feasible_at_start():
    for name, feasible in (("c3bf", False), ("c3bf-horizon", True)):
        sc, model, filt, x0 = _filter_at_start(name)
        obstacles = list(sc.obstacles)
        u, info = filt(x0, np.zeros(model.m), obstacles)
        arr = stack_obstacles(obstacles, model.dim, model.default_radius, sc.agents[0].filter.margin, filt.barrier)
        lie = filt.barrier.lie_batch(model, x0, arr)
        assert _lp_feasible(lie.Lf_h, lie.Lg_h, lie.h, filt.gamma) is feasible, name
        assert (info.status == "optimal") is feasible, (name, info.status)
        if not feasible:  # the three conflicting obstacles alone already make it infeasible
            near = np.argsort(np.linalg.norm(lie.p, axis=1))[:3]
            assert not _lp_feasible(lie.Lf_h[near], lie.Lg_h[near], lie.h[near], filt.gamma)
            assert np.all(lie.h[near] < 0)


def test_scene_run_horizon_safe_and_reaches_goal_c3bf_stuck_infeasible():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        hz = compute_metrics(simulate(SCENE))
        cone = compute_metrics(simulate(SCENE, "c3bf"))
    assert hz["barrier"] == "c3bf-horizon"
    assert hz["infeasible_steps"] == 0 and not hz["collided"] and hz["min_clearance_m"] > 0
    assert hz["reached_goal"]
    assert cone["infeasible_steps"] > 20 and not cone["reached_goal"]


def _head_on_critical(tau, r=0.5, rho=1.2):
    """Point mass approaching head-on at the speed where ``dh/dv = 0`` (docstring: the one such state).

    ``z = rho - tau a = (rho + sqrt(rho^2 + 3 r^2)) / 3`` is the distance at the horizon there.
    """
    z = (rho + math.sqrt(rho**2 + 3 * r * r)) / 3.0
    a = (rho - z) / tau
    model = c3bf.make_model("point2d", radius=0.0)
    x = np.array([0.0, 0.0, a, 0.0])  # vehicle moving at +x toward a static obstacle at (rho, 0)
    return model, x, c3bf.Obstacle([rho, 0.0], radius=r)


@pytest.mark.parametrize("gamma_tau,holds", [(1.0, True), (2.0, True), (0.5, False)])
def test_relative_degree_two_point_needs_gamma_tau_at_least_one(gamma_tau, holds):
    """Where ``L_g h = 0`` (head-on, one speed) the condition ``L_f h + gamma h >= 0`` holds iff ``gamma tau`` is
    large enough; ``gamma tau >= 1`` suffices (the default ``tau >= 1 s`` with the paper's ``gamma = 1``)."""
    tau = 1.0
    model, x, obs = _head_on_critical(tau)
    lie = c3bf.make_barrier("c3bf-horizon", tau=tau).lie(model, x, obs, robot_radius=0.0)
    assert lie.h > 0
    assert np.abs(lie.Lg_h).max() < 1e-3 * np.abs(lie.dh_dp).sum()  # (regularisation: not exactly 0)
    assert (lie.Lf_h + gamma_tau / tau * lie.h >= 0) is holds


def test_batch_filter_rows_equal_single_filter():
    """The batched filter (numpy backend: no compiled kernel for this barrier) gives the single filter's u."""
    from c3bf.batch import BatchSafetyFilter

    sc = load_scenario(SCENE)
    model = c3bf.make_model("unicycle")
    barrier = HorizonC3BF.for_model(model)
    rng = np.random.default_rng(93)
    X = np.tile(np.array(sc.agents[0].state), (6, 1))
    X[:, 0] += rng.uniform(-0.5, 0.5, 6)
    X[:, 2] = rng.uniform(-1, 1, 6)
    X[:, 3] = rng.uniform(0, 0.22, 6)
    U_ref = rng.uniform(-1, 1, (6, 2))
    obs = list(sc.obstacles)
    C = np.array([o.center for o in obs])
    V = np.array([o.velocity for o in obs])
    R = np.array([o.radius for o in obs])
    U = BatchSafetyFilter(model, barrier, margin=0.02)(X, U_ref, C, V, R)[0]
    single = c3bf.SafetyFilter(model, barrier, margin=0.02, limits=False)
    for i in range(6):
        np.testing.assert_allclose(U[i], single(X[i], U_ref[i], obs)[0], rtol=0, atol=1e-9)
