"""Issue 10, "Status must be verified": the reproducers, each a few lines (they failed on main at 43c602d)."""

import time
import warnings

import numpy as np
import pytest

import c3bf
from c3bf.batch import BatchSafetyFilter
from c3bf.batch.filter import numba_available
from c3bf.filter.info import MODIFIED_TOL, ObstacleTerms, finish_step, prepare_terms, verify_rows
from c3bf.geometry import Obstacle
from c3bf.qp import QPResult

UNI_X = np.array([0.0, 0.0, 0.0, 1.0, 0.0])
UNI_UREF = np.array([-0.375, 3.0])


BACKENDS = ["numpy"] + (["numba"] if numba_available() else [])


def _batch(model, x, ur, obs, backend="numpy", **kw):
    fb = BatchSafetyFilter(model, backend=backend, **kw)
    C = np.array([[o.center for o in obs]])
    V = np.array([[o.velocity for o in obs]])
    R = np.array([[o.radius for o in obs]])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return fb(x[None], ur[None], centers=C, velocities=V, radii=R)


@pytest.mark.parametrize("obs", [
    [Obstacle(center=[1e160, 0.0], radius=0.5, velocity=[-1e160, 0.0])],  # squares overflow: h = inf / NaN
    [Obstacle(center=[3.0, 0.0], radius=1e200)],  # an obstacle radius of 1e200
])
@pytest.mark.parametrize("backend", BACKENDS)
def test_overflowing_magnitudes_are_refused_not_optimal(obs, backend):
    model = c3bf.make_model("unicycle")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        u, info = c3bf.SafetyFilter(model)(UNI_X, UNI_UREF, obs)
    assert info.status == "error"
    assert np.all(np.isfinite(u)) and np.all(u >= model.u_min) and np.all(u <= model.u_max)
    ub, ib = _batch(model, UNI_X, UNI_UREF, obs, backend)
    assert ib.status[0] == "error"  # main: "optimal", u_ref unchanged
    np.testing.assert_array_equal(ub[0], u)


@pytest.mark.parametrize("backend", BACKENDS)
def test_noise_level_input_direction_is_not_used(backend):
    # the car at a speed of 1e-14 m/s: the steering entry of L_g h is 1.5e-15 of the row
    model = c3bf.make_model("bicycle")
    kw = dict(u_min=[-5.0, -np.inf], u_max=[5.0, np.inf])
    x = np.array([0.0, 0.0, 0.0, 1e-14])
    obs = [Obstacle(center=[2.0, 0.1], radius=0.5, velocity=[-3.0, 0.0])]
    ur = np.array([0.5, 0.0])
    u, info = c3bf.SafetyFilter(model, **kw)(x, ur, obs)
    assert abs(u[1]) < 1e3  # main: u = [-5, -1.8e14], "optimal"
    assert info.status == "infeasible"
    ub, ib = _batch(model, x, ur, obs, backend, **kw)
    assert ib.status[0] == info.status
    np.testing.assert_allclose(ub[0], u, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("compiled", [True, False])
def test_rows_beyond_1e30_are_rescaled_before_the_qp(compiled, monkeypatch):
    # k = 2 rows of size 1e31 (beyond DAQP's infinite-bound 1e30): u_0 >= 0.5 and u_1 <= 2 in disguise
    filt = c3bf.SafetyFilter(c3bf.make_model("unicycle"))
    if not compiled:  # DAQP decides (no numba, or the kernel declined)
        monkeypatch.setattr(filt._solver.active_set, "solve", lambda ur, A, b: None)

    def term(lg, b):
        return ObstacleTerms(1.0, -b, lg, b, 0, (0.0, 0.0), (0.0, 0.0), (1.0, 0.0), (0.0, 0.0), 0.5)

    terms = (term((1e31, 0.0), 0.5e31), term((0.0, -1e31), -2e31))
    u, info = filt._solver.solve(UNI_UREF.tolist(), terms, time.perf_counter())
    assert info.status == "optimal"
    np.testing.assert_allclose(u, [0.5, 2.0], rtol=1e-9)


def test_a_one_ulp_move_is_not_an_intervention():
    ur = [0.3, -1.2]
    moved = [np.nextafter(0.3, 1.0), np.nextafter(-1.2, 0.0)]
    terms = (ObstacleTerms(1.0, 0.0, (1.0, 1.0), -5.0, 0, (0.0, 0.0), (0.0, 0.0), (1.0, 0.0), (0.0, 0.0), 0.5),)
    u, status, _res, modified = finish_step(ur, moved, "optimal", terms, [-1.0, -6.0], [1.0, 6.0], False)
    assert u == ur and status == "optimal" and not modified  # main: modified = u != u_ref, True
    far = [0.3 + 10 * MODIFIED_TOL, -1.2]
    assert finish_step(ur, far, "optimal", terms, [-1.0, -6.0], [1.0, 6.0], False)[3]


def test_prepare_terms_zeroes_noise_entries_and_refuses_non_finite():
    t = ObstacleTerms(1.0, 0.0, (1.0, 1e-17), -1.0, 0, (0.0, 0.0), (0.0, 0.0), (1.0, 0.0), (0.0, 0.0), 0.5)
    (t2,), ok = prepare_terms((t,))
    assert ok and t2.Lg_h == (1.0, 0.0)
    bad = t._replace(h=float("inf"))
    assert not prepare_terms((bad,))[1]


def test_slack_qp_failure_takes_the_fallback_not_clip_u_ref(monkeypatch):
    import c3bf.filter.single as single

    model = c3bf.make_model("unicycle")
    filt = c3bf.SafetyFilter(model, slack_penalty=1e3)
    obs = [Obstacle(center=[1.5, 0.0], radius=0.5, velocity=[-1.0, 0.0]), Obstacle(center=[1.5, 1.0], radius=0.3)]
    ur = np.array([1.0, 0.0])
    u_ok, info_ok = filt(UNI_X, ur, obs)
    assert info_ok.modified  # the slack QP filters this reference

    def failing(W, u_ref, A, b, lo, hi, slack_penalty=None):
        return QPResult(np.clip(u_ref, lo, hi), "error")

    monkeypatch.setattr(single, "solve_daqp", failing)
    u, info = filt(UNI_X, ur, obs)
    assert info.modified and not np.array_equal(u, np.clip(ur, model.u_min, model.u_max))
    assert info.status != "optimal"


def _term(lg, b):
    return ObstacleTerms(1.0, -b, lg, b, 0, (0.0, 0.0), (0.0, 0.0), (1.0, 0.0), (0.0, 0.0), 0.5)


def test_a_wrong_optimal_answer_is_not_reported_optimal():
    box = ([-1.0, -6.0], [1.0, 6.0])
    need = (_term((1.0, 0.0), 0.5),)  # u_0 >= 0.5
    assert finish_step([0.0, 0.0], [0.1, 0.0], "optimal", need, *box, False)[1] == "infeasible"
    assert finish_step([0.0, 0.0], [0.1, 0.0], "optimal", need, *box, True)[1] == "relaxed"
    nan = (_term((1.0, 0.0), float("nan")),)  # a NaN residual never passes
    assert finish_step([0.0, 0.0], [0.6, 0.0], "optimal", nan, *box, False)[1] != "optimal"
    outside = finish_step([0.0, 0.0], [1.5, 0.0], "optimal", need, *box, False)  # outside the box
    assert outside[1] != "optimal"
    # the array form used by the batched filter follows the same rule
    Lg = np.array([[[1.0, 0.0]], [[1.0, 0.0]]])
    b = np.array([[0.5], [np.nan]])
    _res, holds = verify_rows(Lg, b, np.array([[0.1, 0.0], [0.6, 0.0]]))
    assert not holds.any()


def test_the_filter_verifies_its_solver(monkeypatch):
    filt = c3bf.SafetyFilter(c3bf.make_model("unicycle"))
    filt._compiled = None  # the Python QP stage's check (the compiled call's: tests/test_compiled_limits.py)
    obs = [Obstacle(center=[1.5, 0.0], radius=0.5, velocity=[-1.0, 0.0]), Obstacle(center=[1.5, 1.0], radius=0.3)]
    ur = np.array([1.0, 0.0])
    monkeypatch.setattr(filt._solver.active_set, "solve", lambda u_ref, A, b: (list(u_ref), "optimal"))
    u, info = filt(UNI_X, ur, obs)
    assert info.status == "infeasible" and np.array_equal(u, ur)  # the kernel's claim did not hold


#: states whose limit rows overflow (model, state entries, whether the obstacle rows stay finite there)
OVERFLOWING_LIMIT_STATES = [
    ("quadrotor", {9: 1e160, 10: -1e160, 11: 1e160}, False),  # body rates whose squares are inf
    ("quadrotor", {11: 1e308}, True),  # a yaw rate of 1e308: the yaw-rate rows are +-inf
    ("unicycle", {3: 1e308}, False),  # k (v_max - v) overflows (and so does the speed the obstacle rows see)
    ("bicycle-steer", {4: -1e308}, True),
    ("point2d", {2: 1e200}, False),  # |v|^2 is inf
]
PATHS = ["single-compiled", "single-python", "batch-numpy"] + (["batch-numba"] if numba_available() else [])


def _limit_case(name, entries):
    model = c3bf.make_model(name)
    x = np.zeros(model.n)
    if name == "quadrotor":
        x[2] = 1.0
    for i, v in entries.items():
        x[i] = v
    ur = 0.5 * (model.u_min + model.u_max) if np.all(np.isfinite(model.u_min + model.u_max)) else np.zeros(model.m)
    ob = Obstacle(center=np.r_[3.0, np.zeros(model.dim - 1)], radius=0.3, velocity=np.r_[-1.0, np.zeros(model.dim - 1)])
    return model, x, np.asarray(ur, dtype=float), ob


def _limit_call(model, x, ur, obs, path, limits=True):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if path.startswith("single"):
            filt = c3bf.SafetyFilter(model, limits=limits)
            if path == "single-python":
                filt._compiled = None
            u, info = filt(x, ur, obs)
            return u, info.status, info.limits_active
        fb = BatchSafetyFilter(model, backend=path[6:], limits=limits)
        d = model.dim
        ob = obs[0] if obs else Obstacle(center=np.full(d, 50.0), radius=0.3)
        ub, ib = fb(x[None], ur[None], centers=ob.center[None, None], velocities=ob.velocity[None, None],
                    radii=np.array([[ob.radius]]), mask=np.array([[bool(obs)]]))
        return ub[0], str(ib.status[0]), None


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("with_obstacle", [False, True])
@pytest.mark.parametrize("name, entries, obstacle_finite", OVERFLOWING_LIMIT_STATES)
def test_overflowing_limit_rows_are_refused_not_optimal(name, entries, obstacle_finite, with_obstacle, path):
    # a step whose limit rows are not finite is refused as one with non-finite obstacle terms: status
    # "error", u = clip(u_ref) (main at e3ce0cf: "optimal" on every path without an obstacle)
    if path == "single-compiled" and not numba_available():
        pytest.skip("the compiled single call needs numba")
    model, x, ur, ob = _limit_case(name, entries)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        A, b, names = model.limit_rows(x, model.limit_defaults())
    bad = ~(np.isfinite(b) & np.all(np.isfinite(A), axis=-1))
    assert bad.any()  # the case is what it says
    obs = [ob] if with_obstacle else []
    u, status, active = _limit_call(model, x, ur, obs, path)
    assert status == "error"
    np.testing.assert_array_equal(u, np.clip(ur, model.u_min, model.u_max))
    if active is not None:  # the rows that cannot be evaluated are named (not known to hold)
        assert set(np.asarray(names)[bad]) <= set(active)
    if with_obstacle and obstacle_finite:  # the refusal is the limit rows': without them the step is solved
        assert _limit_call(model, x, ur, obs, path, limits=False)[1] != "error"
