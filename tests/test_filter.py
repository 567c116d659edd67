"""The CBF-QP filter: feasibility, optimality against independent solvers, fallbacks.

The independent solvers are tests/_reference.py (exact active-set enumeration and
scipy.optimize), so these tests do not need cvxpy.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import c3bf
from c3bf import Obstacle, SafetyFilter
from c3bf.qp import solve_closed_form, solve_daqp, solve_least_violation

from _reference import reference_least_violation, reference_qp



def ref_qp(W, u_ref, A, b, lo=None, hi=None):
    """Independent exact solution (active-set enumeration, tests/_reference.py); None if infeasible."""
    return reference_qp(W, u_ref, A, b, lo, hi)


def ref_least_violation(A, b, lo, hi):
    """Independent minimum of ``sum max(0, b - A u)^2`` over the box (scipy.optimize, tests/_reference.py)."""
    return reference_least_violation(A, b, lo, hi)[0]


def random_problem(rng, m, k, full_w, bounds, feasible=True):
    if full_w:
        Q = rng.normal(size=(m, m))
        W = Q @ Q.T + 0.5 * np.eye(m)
    else:
        W = np.diag(rng.uniform(0.2, 3.0, m))
    u_ref = rng.normal(size=m) * 2
    A = rng.normal(size=(k, m))
    lo, hi = (-3 * np.ones(m), 3 * np.ones(m)) if bounds else (None, None)
    # a known feasible point inside the box makes the problem feasible
    u_feas = rng.uniform(-2.5, 2.5, m)
    slackness = rng.uniform(0.0, 1.0, k) if feasible else -rng.uniform(5, 10, k)
    b = A @ u_feas - slackness
    # push u_ref into violation of most constraints
    return W, u_ref, A, b, lo, hi


# ----------------------------------------------------------------- qp layer
@pytest.mark.parametrize("k", [1, 3, 6])
@pytest.mark.parametrize("full_w", [False, True])
@pytest.mark.parametrize("bounds", [False, True])
def test_daqp_is_the_minimiser(k, full_w, bounds):
    rng = np.random.default_rng(100 * k + 10 * full_w + bounds)
    for _ in range(15):
        m = int(rng.integers(2, 5))
        W, u_ref, A, b, lo, hi = random_problem(rng, m, k, full_w, bounds)
        res = solve_daqp(W, u_ref, A, b, lo, hi)
        assert res.status == "optimal"
        ref = ref_qp(W, u_ref, A, b, lo, hi)
        np.testing.assert_allclose(res.u, ref, atol=1e-6)
        assert np.all(A @ res.u - b >= -1e-7)
        if bounds:
            assert np.all(res.u >= lo) and np.all(res.u <= hi)


@pytest.mark.parametrize("bounds", [False, True])
def test_closed_form_equals_daqp_and_reference(bounds):
    rng = np.random.default_rng(7 + bounds)
    for _ in range(40):
        m = int(rng.integers(1, 5))
        W, u_ref, A, b, lo, hi = random_problem(rng, m, 1, False, bounds)
        w = np.diag(W).copy()
        cf = solve_closed_form(w, u_ref, A[0], float(b[0]), lo, hi)
        dq = solve_daqp(W, u_ref, A, b, lo, hi)
        assert cf.status == dq.status == "optimal"
        np.testing.assert_allclose(cf.u, dq.u, atol=1e-8)
        np.testing.assert_allclose(cf.u, ref_qp(W, u_ref, A, b, lo, hi), atol=1e-6)


def test_closed_form_formula_without_bounds():
    w = np.array([1.0, 4.0])
    a = np.array([1.0, 2.0])
    u_ref = np.array([0.0, 0.0])
    res = solve_closed_form(w, u_ref, a, 3.0, None, None)
    lam = 3.0 / (a @ (a / w))
    np.testing.assert_allclose(res.u, u_ref + lam * a / w)
    assert a @ res.u == pytest.approx(3.0)


def test_least_violation_matches_independent_minimisation():
    rng = np.random.default_rng(9)
    for _ in range(15):
        m, k = int(rng.integers(2, 4)), int(rng.integers(2, 5))
        W = np.eye(m)
        A = rng.normal(size=(k, m))
        lo, hi = -np.ones(m), np.ones(m)
        b = np.abs(A).sum(axis=1) + rng.uniform(0.5, 2.0, k)  # beyond what the box can give
        u_ref = rng.normal(size=m)
        assert solve_daqp(W, u_ref, A, b, lo, hi).status == "infeasible"
        res = solve_least_violation(W, u_ref, A, b, lo, hi)
        assert res.status == "infeasible"
        assert np.all(np.isfinite(res.u)) and np.all(res.u >= lo - 1e-12) and np.all(res.u <= hi + 1e-12)
        ours = float(np.sum(np.maximum(b - A @ res.u, 0) ** 2))
        best = ref_least_violation(A, b, lo, hi)
        assert ours <= best * (1 + 1e-5) + 1e-9


@settings(max_examples=60, deadline=None)
@given(
    m=st.integers(1, 4),
    seed=st.integers(0, 2**31 - 1),
    bounds=st.booleans(),
)
def test_property_single_constraint(m, seed, bounds):
    """Closed form == DAQP; optimal outputs satisfy the constraint and the box; KKT stationarity."""
    rng = np.random.default_rng(seed)
    w = rng.uniform(0.1, 10, m)
    u_ref = rng.normal(size=m) * 3
    a = rng.normal(size=m)
    lo, hi = (-rng.uniform(0.5, 3, m), rng.uniform(0.5, 3, m)) if bounds else (None, None)
    b = float(rng.normal() * 3)
    cf = solve_closed_form(w, u_ref, a, b, lo, hi)
    dq = solve_daqp(np.diag(w), u_ref, a[None, :], np.array([b]), lo, hi)
    assert np.all(np.isfinite(cf.u))
    if bounds:
        assert np.all(cf.u >= lo) and np.all(cf.u <= hi)
    if cf.status == "optimal":
        assert a @ cf.u - b >= -1e-9 * (1 + abs(b))
        assert dq.status == "optimal"
        np.testing.assert_allclose(cf.u, dq.u, atol=1e-7 * (1 + np.abs(u_ref).max()))
        if not bounds and a @ u_ref < b:
            # stationarity: W (u - u_ref) parallel to a
            g = w * (cf.u - u_ref)
            assert abs(g[0] * a[-1] - g[-1] * a[0]) <= 1e-8 * (1 + np.abs(g).max()) * (1 + np.abs(a).max())
    else:
        assert cf.status == "infeasible" and bounds
        umax = np.where(a > 0, hi, np.where(a < 0, lo, cf.u))
        assert a @ cf.u == pytest.approx(a @ umax)


# ----------------------------------------------------------------- filter level
def _approach(model_name="point2d", n_obs=1, speed=1.0, seed=0):
    rng = np.random.default_rng(seed)
    model = c3bf.make_model(model_name)
    d = model.dim
    x = np.zeros(model.n)
    if model_name.startswith("point"):
        x[d] = speed
    obstacles = []
    for j in range(n_obs):
        c = np.zeros(d)
        c[0] = rng.uniform(1.0, 2.0)
        c[1:] = rng.uniform(-0.4, 0.4, d - 1)
        obstacles.append(Obstacle(c, velocity=rng.uniform(-0.5, 0.5, d), radius=rng.uniform(0.2, 0.4)))
    return model, x, obstacles


@pytest.mark.parametrize("n_obs", [1, 2, 4])
@pytest.mark.parametrize("weights", [None, "diag", "full"])
def test_filter_output_feasible_and_optimal(n_obs, weights):
    for seed in range(8):
        model, x, obstacles = _approach(n_obs=n_obs, seed=seed)
        rng = np.random.default_rng(seed)
        W = None
        if weights == "diag":
            W = rng.uniform(0.5, 2, model.m)
        elif weights == "full":
            Q = rng.normal(size=(model.m, model.m))
            W = Q @ Q.T + np.eye(model.m)
        filt = SafetyFilter(model, "c3bf", weights=W, limits=False)
        u_ref = np.array([1.5, 0.0])
        u, info = filt(x, u_ref, obstacles)
        assert np.all(u >= model.u_min) and np.all(u <= model.u_max)
        if info.status == "optimal":
            assert np.all(info.residual >= -1e-7)
            Wm = np.eye(model.m) if W is None else (np.diag(W) if np.ndim(W) == 1 else W)
            b = -(info.Lf_h + filt.gamma * info.h)
            ref = ref_qp(Wm, u_ref, info.Lg_h, b, model.u_min, model.u_max)
            np.testing.assert_allclose(u, ref, atol=1e-6)
            np.testing.assert_allclose(info.residual, info.Lf_h + info.Lg_h @ u + info.h, atol=1e-12)
        else:
            assert info.status == "infeasible"


def test_filter_multi_obstacle_quadrotor_vs_reference():
    model = c3bf.make_model("quadrotor")
    filt = SafetyFilter(model, "c3bf")
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(10):
        x = np.zeros(12)
        x[3] = 0.8
        x[6:9] = rng.uniform(-0.2, 0.2, 3)
        obstacles = [Obstacle([rng.uniform(0.8, 1.5), rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3)], radius=0.2)
                     for _ in range(3)]
        u_ref = np.full(4, model.hover_thrust)
        u, info = filt(x, u_ref, obstacles)
        if info.status == "optimal":
            b = -(info.Lf_h + info.h)
            np.testing.assert_allclose(u, ref_qp(np.eye(4), u_ref, info.Lg_h, b, model.u_min, model.u_max), atol=1e-6)
            checked += 1
    assert checked >= 3


def test_safe_reference_comes_back_unchanged():
    model = c3bf.make_model("point2d")
    x = np.array([0.0, 0.0, -0.5, 0.0])  # moving away from the obstacle
    obs = Obstacle([2.0, 0.0], radius=0.3)
    filt = SafetyFilter(model, "c3bf", limits=False)
    u_ref = np.array([-0.3, 0.2])
    u, info = filt(x, u_ref, [obs])
    assert info.status == "optimal" and not info.modified
    np.testing.assert_array_equal(u, u_ref)
    u, info = SafetyFilter(model, "c3bf", weights=np.array([[2.0, 0.5], [0.5, 1.0]]), limits=False)(x, u_ref, [obs, obs.at(1.0)])
    np.testing.assert_array_equal(u, u_ref)
    u, info = filt(x, u_ref, [])
    assert info.solver == "none" and np.array_equal(u, u_ref)


def test_filter_modifies_unsafe_reference_and_uses_closed_form():
    model = c3bf.make_model("point2d")
    x = np.array([0.0, 0.0, 1.0, 0.0])
    obstacles = [Obstacle([2.0, 0.2], radius=0.3)]  # h < 0: heading into the cone
    filt = SafetyFilter(model, "c3bf")
    u, info = filt(x, np.array([1.0, 0.0]), obstacles)
    assert info.modified and info.solver == "closed_form" and info.status == "optimal"
    assert info.active[0] and abs(info.residual[0]) < 1e-9


def _infeasible_setup():
    model = c3bf.make_model("point2d", a_max=0.2)
    x = np.array([0.0, 0.0, 2.0, 0.0])
    obstacles = [Obstacle([0.9, 0.0], velocity=[-1.0, 0.0], radius=0.3)]
    return model, x, obstacles


def test_slack_relaxation_reports_slack():
    model, x, obstacles = _infeasible_setup()
    filt = SafetyFilter(model, "c3bf", slack_penalty=1e3)
    u, info = filt(x, np.zeros(2), obstacles)
    assert info.status == "relaxed"
    assert info.slack[0] > 1e-3
    assert np.all(u >= model.u_min) and np.all(u <= model.u_max)
    np.testing.assert_allclose(info.slack, np.maximum(-info.residual, 0))


def test_slack_unused_when_feasible():
    model, x, obstacles = _approach(seed=2)
    u, info = SafetyFilter(model, "c3bf", slack_penalty=1e6)(x, np.array([1.0, 0.0]), obstacles)
    assert info.status == "optimal" and np.all(info.slack == 0)


@pytest.mark.parametrize("n_obs", [1, 3])
def test_infeasible_returns_least_violating_within_bounds(n_obs):
    model = c3bf.make_model("point2d", a_max=0.2)
    x = np.array([0.0, 0.0, 2.0, 0.0])
    obstacles = [Obstacle([0.9, 0.1 * j], velocity=[-1.0, 0.0], radius=0.3) for j in range(n_obs)]
    filt = SafetyFilter(model, "c3bf")
    u, info = filt(x, np.array([0.1, 0.1]), obstacles)
    assert info.status == "infeasible"
    assert np.all(np.isfinite(u)) and np.all(u >= model.u_min) and np.all(u <= model.u_max)
    assert np.all(info.slack > 0) or n_obs > 1
    b = -(info.Lf_h + info.h)
    best = ref_least_violation(info.Lg_h, b, model.u_min, model.u_max)
    ours = float(np.sum(np.maximum(b - info.Lg_h @ u, 0) ** 2))
    assert ours <= best * (1 + 1e-5) + 1e-9


def test_bounds_inside_qp_not_clipped_afterwards():
    """The returned input satisfies the constraint *and* the bounds when that is possible."""
    model = c3bf.make_model("point2d", a_max=1.0)
    x = np.array([0.0, 0.0, 1.0, 0.0])
    obs = Obstacle([1.5, 0.1], radius=0.3)
    filt = SafetyFilter(model, "c3bf", limits=False)
    u, info = filt(x, np.array([1.0, 0.0]), [obs])
    assert info.status == "optimal"
    assert np.all(np.abs(u) <= 1.0) and info.residual[0] >= -1e-9
    # the unbounded minimiser leaves the box: bounds were active inside the QP
    free, _ = SafetyFilter(model, "c3bf", u_min=-np.inf, u_max=np.inf, limits=False)(x, np.array([1.0, 0.0]), [obs])
    assert np.abs(free).max() > 1.0


def test_least_violation_survives_daqp_false_infeasible():
    """Regression: DAQP called 'infeasible' this (always feasible) relaxed QP at one penalty."""
    A = np.array([[-15.64785262, -1.04967846], [-1.62796007, -0.01771928], [-14.74891015, -1.55983614]])
    b = np.array([92.48458002, -349.73189696, 37.89778838])
    u_ref = np.array([0.86808703, -1.70645764])
    lo, hi = np.array([-1.0, -6.0]), np.array([1.0, 6.0])
    res = solve_least_violation(np.eye(2), u_ref, A, b, lo, hi)
    assert res.status == "infeasible"  # the fallback answer, not "error"
    ours = float(np.sum(np.maximum(b - A @ res.u, 0) ** 2))
    assert ours <= ref_least_violation(A, b, lo, hi) * (1 + 1e-6)
