"""The steered bicycle (``bicycle-steer``, issue 9 item 5): exact kinematics, exact Lie derivatives, no overlap.

1. The model: ``beta(delta)`` is the paper's eq. (3); ``point()`` is the time
   derivative of the CoM along the dynamics (``B_p = 0``, finite differences)
   and matches a sympy differentiation of ``v (cos(th+beta), sin(th+beta))``;
   batch axes give the single-state rows.
2. Lie derivatives of every barrier: against finite differences of ``h`` along
   an RK4 trajectory with a moving obstacle, and against sympy (the helpers of
   ``tests/test_derivatives.py``).
3. The reference controller: the Stanley angle and speed law of ``BicycleStanley``
   with a first-order steering loop; vectorised.
4. The overtaking scene of issue 9 (scenario ``bicycle_steer_overtake``), clearance
   checked along the integration every 0.5 ms: with ``bicycle`` (cone on the
   heading velocity) the car overlaps the obstacle although every QP is
   feasible and ``h > 0``, more as the control period shrinks; with
   ``bicycle-steer`` it does not, at 0.05, 0.01 and 0.005 s.
"""

from __future__ import annotations

import math
import zlib

import numpy as np
import pytest
import sympy as sp
from test_derivatives import FD_TOL, SYM_TOL, TRIALS, SymBarrier, _dt, _fd_rate, _rel_err, _sample, sym_lie

import c3bf
from c3bf.barriers import cone as cone_module
from c3bf.control import BicycleStanley, BicycleSteerStanley, make_reference
from c3bf.errors import C3BFInputError
from c3bf.filter import SafetyFilter
from c3bf.models import BicycleSteer, steering_to_slip
from c3bf.scenarios import load_scenario, parse_scenario
from c3bf.sim import simulate
from c3bf.sim.integrate import hold
from c3bf.sim.metrics import check_expectations, compute_metrics

NAME = "bicycle-steer"
BARRIERS = ("c3bf", "hocbf", "ho-sqrt", "ellipse")


class SymBicycleSteer:
    """``p_v``, ``v_v``, their Jacobians, ``f`` and ``g`` of the steered bicycle, straight from its equations."""

    def __init__(self, model: BicycleSteer) -> None:
        prm = model.params
        X = sp.symbols("x y th v delta")
        x, y, th, v, delta = X
        beta = sp.atan(prm.l_r * sp.tan(delta) / (prm.l_f + prm.l_r))  # paper eq. (3)
        pv = sp.Matrix([x, y])
        vv = sp.Matrix([v * sp.cos(th + beta), v * sp.sin(th + beta)])  # true CoM velocity, eq. (2)
        f = sp.Matrix([v * sp.cos(th + beta), v * sp.sin(th + beta), v * sp.sin(beta) / prm.l_r, 0, 0])
        g = sp.Matrix([[0, 0], [0, 0], [0, 0], [1, 0], [0, 1]])
        Xm = sp.Matrix(X)
        self._pv = sp.lambdify([X], pv, "numpy")
        self._vv = sp.lambdify([X], vv, "numpy")
        self._Jp = sp.lambdify([X], pv.jacobian(Xm), "numpy", cse=True)
        self._Jv = sp.lambdify([X], vv.jacobian(Xm), "numpy", cse=True)
        self._f = sp.lambdify([X], f, "numpy")
        self._g = sp.lambdify([X], g, "numpy")

    def pv(self, x):
        return np.asarray(self._pv(x), float).ravel()

    def vv(self, x):
        return np.asarray(self._vv(x), float).ravel()

    def Jp(self, x):
        return np.asarray(self._Jp(x), float)

    def Jv(self, x):
        return np.asarray(self._Jv(x), float)

    def f(self, x):
        return np.asarray(self._f(x), float).ravel()

    def g(self, x):
        return np.asarray(self._g(x), float)


@pytest.fixture(scope="module")
def model():
    return c3bf.make_model(NAME)


@pytest.fixture(scope="module")
def sym(model):
    return SymBicycleSteer(model)


# ------------------------------------------------------------------------------------- 1. the model
def test_parameters_and_bounds(model):
    p = model.params
    assert isinstance(model, BicycleSteer) and model.n == 5 and model.m == 2 and model.dim == 2
    assert (p.l_f, p.l_r, p.radius, p.a_max, p.v_max) == (0.2, 0.2, 0.15, 5.0, 2.0)  # as BicycleParams
    assert p.delta_max == 0.4 and p.delta_rate_max == 3.2
    np.testing.assert_array_equal(model.u_min, [-5.0, -3.2])
    np.testing.assert_array_equal(model.u_max, [5.0, 3.2])
    assert not model.input_in_velocity and model.plant() is model
    for bad in ({"delta_max": 1.6}, {"delta_rate_max": 0.0}, {"l_r": -0.1}, {"a_max": math.nan}):
        with pytest.raises(C3BFInputError, match="bicycle-steer"):
            c3bf.make_model(NAME, **bad)
    with pytest.raises(C3BFInputError, match=r"shape \(5,\)"):
        model.point(np.zeros(4))


def test_slip_is_eq3_and_its_derivative(model):
    delta = np.linspace(-1.5, 1.5, 61)
    beta, dbeta = model.slip(delta)
    np.testing.assert_allclose(beta, steering_to_slip(delta, model.params.l_f, model.params.l_r), rtol=1e-13,
                               atol=1e-15)
    eps = 1e-6
    fd = (model.slip(delta + eps)[0] - model.slip(delta - eps)[0]) / (2 * eps)
    np.testing.assert_allclose(dbeta, fd, rtol=1e-8)
    # smooth through |delta| = pi/2 (atan2 form): finite, and the float path agrees with the array path
    b, db = model.slip(math.pi / 2)
    assert math.isfinite(b) and math.isfinite(db) and abs(b - math.pi / 2) < 1e-12
    assert model.slip(0.3)[0] == pytest.approx(float(model.slip(np.array(0.3))[0]), abs=1e-15)


def test_symbolic_model_matches_library(tools, model, sym):
    """f, g, p_v, v_v are sympy's; a_0 = J_v f, B_v = J_v g (exact differentiation), J_p g = 0."""
    rng = np.random.default_rng(21)
    for _ in range(20):
        x = tools.random_state(NAME, model, rng)
        np.testing.assert_allclose(model.f(x), sym.f(x), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(model.g(x), sym.g(x), rtol=0, atol=0)
        pk = model.point(x)
        np.testing.assert_allclose(pk.position, sym.pv(x), rtol=0, atol=0)
        np.testing.assert_allclose(pk.velocity, sym.vv(x), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(pk.accel_drift, sym.Jv(x) @ sym.f(x), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(pk.accel_input, sym.Jv(x) @ sym.g(x), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(sym.Jp(x) @ sym.f(x), pk.velocity, rtol=1e-12, atol=1e-12)
        assert pk.vel_input is None and not np.any(sym.Jp(x) @ sym.g(x))


def test_point_is_the_time_derivative_of_the_com(tools, model):
    """Along the dynamics: d p_v/dt = v_v for every input (B_p = 0) and d v_v/dt = a_0 + B_v u."""
    rng = np.random.default_rng(22)
    dt = 1e-4
    for _ in range(30):
        x = tools.random_state(NAME, model, rng)
        u = rng.uniform(model.u_min, model.u_max)
        xp, xm = tools.rk4(model, x, u, dt), tools.rk4(model, x, u, -dt)
        pk, kp, km = model.point(x), model.point(xp), model.point(xm)
        dp = (kp.position - km.position) / (2 * dt)
        dv = (kp.velocity - km.velocity) / (2 * dt)
        np.testing.assert_allclose(dp, pk.velocity, rtol=0, atol=1e-7 * (1 + np.abs(pk.velocity).max()))
        acc = pk.accel_drift + pk.accel_input @ u
        np.testing.assert_allclose(dv, acc, rtol=0, atol=1e-6 * (1 + np.abs(acc).max()))


def test_the_paper_bicycle_velocity_is_not_its_com_velocity(tools):
    """Contrast: ``bicycle`` builds the cone on v (cos th, sin th); its CoM moves at v (cos(th+b), sin(th+b))."""
    bike = c3bf.make_model("bicycle")
    x = np.array([0.0, 0.0, 0.3, 2.0])
    u = np.array([0.0, 0.1])
    com = bike.plant().dynamics(x, u)[:2]
    heading = bike.point(x).velocity
    assert np.linalg.norm(com - heading) == pytest.approx(2.0 * 2 * math.sin(0.05), rel=1e-12)  # |v| |2 sin(b/2)|


def test_batch_axes_give_the_single_state_rows(tools, model):
    rng = np.random.default_rng(23)
    X = np.array([tools.random_state(NAME, model, rng) for _ in range(12)]).reshape(3, 4, 5)
    U = rng.uniform(model.u_min, model.u_max, size=(3, 4, 2))
    pk, F, G, D = model.point(X), model.f(X), model.g(X), model.dynamics(X, U)
    assert pk.position.shape == (3, 4, 2) and pk.accel_input.shape == (3, 4, 2, 2) and pk.vel_input is None
    assert F.shape == (3, 4, 5) and G.shape == (3, 4, 5, 2) and D.shape == (3, 4, 5)
    for i in range(3):
        for j in range(4):
            one = model.point(X[i, j])
            for a, b in zip(tuple(pk)[:4], tuple(one)[:4]):
                np.testing.assert_allclose(a[i, j], b, rtol=1e-14, atol=1e-15)
            np.testing.assert_allclose(F[i, j], model.f(X[i, j]), rtol=1e-14, atol=1e-15)
            np.testing.assert_array_equal(G[i, j], model.g(X[i, j]))
            np.testing.assert_allclose(D[i, j], model.f(X[i, j]) + model.g(X[i, j]) @ U[i, j], rtol=1e-14,
                                       atol=1e-15)
            lists = model._point_lists(X[i, j].tolist())
            np.testing.assert_allclose(np.array(lists[3]).T, one.accel_input, rtol=1e-14, atol=1e-15)
            np.testing.assert_allclose(lists[2], one.accel_drift, rtol=1e-14, atol=1e-15)


# ----------------------------------------------------------------------------- 2. Lie derivatives
@pytest.mark.parametrize("barrier_name", BARRIERS)
def test_lie_matches_finite_difference_moving_obstacle(tools, barrier_name):
    rng = np.random.default_rng(zlib.crc32(f"{NAME}/{barrier_name}".encode()))
    errs = []
    for _ in range(TRIALS):
        model, barrier, x, u, obs, lie = _sample(tools, NAME, barrier_name, rng)
        assert not obs.is_static
        fd = _fd_rate(tools, model, barrier, x, u, obs, _dt(NAME))
        errs.append(_rel_err(lie.Lf_h + lie.Lg_h @ u, fd, lie, u))
    assert max(errs) < FD_TOL, f"{NAME}/{barrier_name}: max rel err {max(errs):.2e}"


@pytest.mark.parametrize("barrier_name", BARRIERS)
def test_lie_matches_sympy(tools, sym, monkeypatch, barrier_name):
    monkeypatch.setattr(cone_module, "SPEED_EPS", 0.0)  # the exact barrier (as in test_derivatives)
    rng = np.random.default_rng(zlib.crc32(f"sympy {barrier_name}".encode()))
    sb = SymBarrier(barrier_name, 2)
    for moving in (False, True):
        for _ in range(6):
            model, _, x, u, obs, lie = _sample(tools, NAME, barrier_name, rng, moving=moving)
            h, Lf, Lg = sym_lie(sym, sb, model, x, obs)
            scale = abs(Lf) + np.abs(Lg).sum() + 1e-9
            assert abs(lie.h - h) <= SYM_TOL * max(1.0, abs(h))
            assert abs(lie.Lf_h - Lf) <= SYM_TOL * scale, (lie.Lf_h, Lf)
            np.testing.assert_allclose(lie.Lg_h, Lg, rtol=0, atol=SYM_TOL * scale)


def test_c3bf_input_never_vanishes_while_moving(tools, model):
    """Validity on D: B_v = [e_psi, v beta' e_psi_perp] has singular values 1 and v beta', and
    |dh/dv| = |p + s v/|v|| >= |p| - s > 0, so |L_g h| >= min(1, v beta') (|p| - s) (docs/validity.md)."""
    rng = np.random.default_rng(25)
    for _ in range(300):
        _, _, x, _, _, lie = _sample(tools, NAME, "c3bf", rng, moving=bool(rng.integers(2)))
        s = math.sqrt(lie.p @ lie.p - lie.r**2)
        bound = min(1.0, x[3] * model.slip(x[4])[1]) * (math.sqrt(lie.p @ lie.p) - s)
        assert bound > 0 and np.linalg.norm(lie.Lg_h) >= bound * (1 - 1e-9), (x, lie.Lg_h, bound)


@pytest.mark.parametrize("barrier_name", BARRIERS)
def test_filter_fast_path_matches_reference_path(tools, model, barrier_name):
    """The filter's float fast path (``_point_lists``) and its numpy path (``point``) agree."""
    rng = np.random.default_rng(zlib.crc32(f"fast {barrier_name}".encode()))
    if barrier_name == "ellipse":  # position-only barrier: relative degree 2 in (a, delta_rate), as Table I says
        with pytest.warns(UserWarning, match="relative degree 2"):
            filt = SafetyFilter(model, barrier_name)
    else:
        filt = SafetyFilter(model, barrier_name)
    for _ in range(20):
        x = tools.random_state(NAME, model, rng)
        obs = [tools.random_obstacle(barrier_name, model, x, rng) for _ in range(3)]
        u_ref = rng.uniform(model.u_min, model.u_max)
        u1, i1 = filt(x, u_ref, obs)
        u2, i2 = filt.call_reference(x, u_ref, obs)
        assert i1.status == i2.status
        for a, b in ((u1, u2), (i1.h, i2.h), (i1.Lf_h, i2.Lf_h), (i1.Lg_h, i2.Lg_h)):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * (1 + np.abs(b).max()))


# --------------------------------------------------------------------------- 3. reference control
def test_reference_is_stanley_with_a_steering_loop(tools, model):
    """u = [the speed PD of BicycleStanley, k_delta (delta_Stanley - delta)], clipped; rows of a batch alike."""
    bike = c3bf.make_model("bicycle")
    rng = np.random.default_rng(24)
    spec = {"type": "goal", "goal": [6.0, 1.0]}
    X = np.array([tools.random_state(NAME, model, rng) for _ in range(40)])
    X[:, 2] *= 0.3  # headings within +-0.9 rad of the task: mostly unsaturated steering
    ref = make_reference(model, X[0], spec)
    assert type(ref) is BicycleSteerStanley and ref.k_delta == 10.0
    assert {k: getattr(ref, k) for k in BicycleStanley.defaults} == BicycleStanley.defaults
    paper = make_reference(bike, X[0, :4], spec)
    unsaturated = 0
    for x in X:
        u = ref(0.0, x)
        ub = paper(0.0, x[:4])
        delta_ref = float(bike.slip_to_steering(ub[1]))  # BicycleStanley outputs beta(delta_Stanley)
        assert u[0] == pytest.approx(ub[0], abs=1e-12)
        expect = min(max(10.0 * (delta_ref - x[4]), -3.2), 3.2)
        assert u[1] == pytest.approx(expect, abs=1e-9)
        unsaturated += abs(expect) < 3.2
    assert unsaturated > 5
    batch = make_reference(model, np.broadcast_to(X[0], (40, 5)), spec)(0.0, X)
    rows = np.array([ref(0.0, x) for x in X])
    np.testing.assert_allclose(batch, rows, rtol=1e-13, atol=1e-13)


def test_reaches_goal_without_obstacles():
    sc = parse_scenario({
        "name": "free", "description": "no obstacles", "duration": 20.0, "dt": 0.01, "control_rate": 50.0,
        "robot": {"model": NAME, "state": [0.0, 0.3, 0.2, 0.5, 0.0]},
        "reference": {"type": "goal", "goal": [6.0, 0.0], "tolerance": 0.05},
    }, "free.toml")
    res = simulate(sc)
    m = compute_metrics(res)
    assert m["reached_goal"] and m["final_goal_distance_m"] < 0.05
    assert np.abs(res.agents[0].x[:, 4]).max() <= 0.4 + 1e-12  # steering inside its bound


# ------------------------------------------------------------------------ 4. the overtaking scene
SUB_DT = 5e-4  # clearance checked after every RK4 step of 0.5 ms (the scenario's dt is 5 ms)
PERIODS = (0.05, 0.01, 0.005)


def overtake(model_name: str, period: float) -> dict:
    """The scene of ``bicycle_steer_overtake`` with ``model_name`` and control period ``period`` (s).

    Returns the smallest clearance along the integration (m), the set of QP
    statuses and the smallest ``h`` over the control instants before the first
    overlap (once inside, ``h`` is its conservative extension and negative).
    """
    sc = load_scenario("bicycle_steer_overtake")
    spec = sc.agents[0]
    model = c3bf.make_model(model_name)
    x = np.array(spec.state[: model.n], dtype=float)  # "bicycle": the same state without delta
    ref = make_reference(model, x, spec.reference.controller_spec())
    filt = SafetyFilter(model, spec.filter.barrier, gamma=spec.filter.gamma, margin=spec.filter.margin)
    plant = model.plant()
    (ob0,) = sc.obstacles
    nsub = int(round(period / SUB_DT))
    worst, hmin, statuses = math.inf, math.inf, set()
    t = 0.0

    def check(z, k):
        nonlocal worst
        worst = min(worst, ob0.at(t + (k + 1) * SUB_DT).clearance(model.position(z), model.default_radius))

    for j in range(int(round(sc.duration / period))):
        t = j * period
        u, info = filt(x, ref(t, x), [ob0.at(t)])
        statuses.add(info.status)
        if worst >= 0.0:
            hmin = min(hmin, float(info.h.min()))
        x = hold(plant.dynamics, x, u, period, nsub, on_substep=check)
    return {"clearance": worst, "statuses": statuses, "h_min": hmin}


@pytest.fixture(scope="module")
def overtakes():
    return {(m, P): overtake(m, P) for m in ("bicycle", NAME) for P in PERIODS}


def test_paper_bicycle_overlaps_with_every_qp_feasible_more_as_the_period_shrinks(overtakes):
    depth = []
    for P in PERIODS:
        r = overtakes[("bicycle", P)]
        assert r["statuses"] == {"optimal"} and r["h_min"] > 0.05, r
        depth.append(-r["clearance"])
    # measured: 0.14, 0.88, 1.22 mm
    assert depth[0] > 5e-5 and depth[1] > 2 * depth[0] and depth[2] > depth[1], depth


def test_steered_bicycle_keeps_clear_at_every_period(overtakes):
    for P in PERIODS:
        r = overtakes[(NAME, P)]
        assert r["statuses"] == {"optimal"} and r["h_min"] > 0.05, r
        # measured: 2.08, 2.07, 2.03 mm
        assert r["clearance"] > 1e-3, (P, r)


def test_builtin_scenario_meets_its_expectations():
    sc = load_scenario("bicycle_steer_overtake")
    assert sc.model == NAME and sc.agents[0].filter.margin == 0.0
    m = compute_metrics(simulate(sc))
    failed = {k: v[1] for k, v in check_expectations(m, sc.expect).items() if not v[0]}
    assert not failed and m["infeasible_steps"] == 0 and m["min_clearance_m"] > 0
    assert compute_metrics(simulate(sc, "none"))["collided"]  # the reference alone drives into it
