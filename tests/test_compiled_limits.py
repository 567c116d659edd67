"""Compiled state-limit rows (c3bf._numba.limits) and the compiled single call with limits on (the default).

The compiled rows equal ``Model.limit_rows`` row by row; their split equals ``_StepSolver.limit_data``;
the compiled single call with limits gives the reference path's u, status, ``limits_active`` and
``modified``; a limit set the kernel does not know by name keeps the Python path (no row is dropped).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import c3bf
from c3bf import Obstacle, SafetyFilter
from c3bf.models.base import LimitRows
from c3bf.models.unicycle import Unicycle

pytest.importorskip("numba", reason="the compiled limit rows need numba")

from c3bf._numba import limits as compiled  # noqa: E402

ROW_MODELS = ("unicycle", "bicycle", "bicycle-exact", "bicycle-steer", "point2d", "point3d", "quadrotor")
CALL_MODELS = ("unicycle", "bicycle", "bicycle-exact", "bicycle-steer", "point2d", "point3d", "quadrotor")


def _state(rng, model):
    x = rng.normal(size=model.n) * 0.8
    if model.name == "quadrotor":
        x[6:9] *= 0.4
    return x


def _overrides(rng, model):
    values = model.limit_defaults()
    out = {k: float(v) * rng.uniform(0.5, 1.5) for k, v in values.items()}
    if "v_min" in out:
        out["v_min"] = -abs(out["v_min"])
    return model.limit_values(out)


@pytest.mark.parametrize("name", ROW_MODELS)
def test_compiled_limit_rows_equal_model_limit_rows(name):
    model = c3bf.make_model(name)
    rng = np.random.default_rng(7)
    for trial in range(40):
        x = _state(rng, model)
        values = model.limit_defaults() if trial % 2 else _overrides(rng, model)
        vec, names = compiled.pack_limits(model, values)
        A, b, ref_names = model.limit_rows(x, values)
        assert names == ref_names
        pk = model.point(x)
        LA = np.full((compiled.MAX_ROWS, model.m), np.nan)
        Lb = np.full(compiled.MAX_ROWS, np.nan)
        I0 = np.asarray(getattr(model, "I", np.zeros(3)), dtype=float)
        Iinv = np.asarray(getattr(model, "I_inv", np.zeros(3)), dtype=float)
        L = compiled.limit_rows_into(vec, x, pk.velocity, pk.accel_drift, pk.accel_input, I0, Iinv, LA, Lb)
        assert L == A.shape[0]
        np.testing.assert_allclose(LA[:L], A, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(Lb[:L], b, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("name", ROW_MODELS)
def test_compiled_split_equals_limit_data(name):
    model = c3bf.make_model(name)
    rng = np.random.default_rng(11)
    filt = SafetyFilter(model)
    solver = filt._solver
    vec, _ = compiled.pack_limits(model, filt.limits)
    for _ in range(30):
        x = _state(rng, model) * 3.0  # some states beyond a limit: clipped to the input bounds
        lim = solver.limit_data(x)
        pk = model.point(x)
        LA = np.zeros((compiled.MAX_ROWS, model.m))
        Lb = np.zeros(compiled.MAX_ROWS)
        I0 = np.asarray(getattr(model, "I", np.zeros(3)), dtype=float)
        Iinv = np.asarray(getattr(model, "I_inv", np.zeros(3)), dtype=float)
        L = compiled.limit_rows_into(vec, x, pk.velocity, pk.accel_drift, pk.accel_input, I0, Iinv, LA, Lb)
        lo, hi = np.empty(model.m), np.empty(model.m)
        RA, Rb = np.empty((compiled.MAX_ROWS, model.m)), np.empty(compiled.MAX_ROWS)
        n, n_gen = compiled.tighten_into(LA, Lb, L, np.asarray(model.u_min, float), np.asarray(model.u_max, float),
                                         lo, hi, RA, Rb)
        assert n == len(lim.rows_A) and n_gen == len(lim.gen_A)
        np.testing.assert_allclose(lo, lim.lo, rtol=1e-12)
        np.testing.assert_allclose(hi, lim.hi, rtol=1e-12)
        np.testing.assert_allclose(RA[:n], np.array(lim.rows_A).reshape(n, model.m), rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(Rb[:n], lim.rows_b, rtol=1e-12, atol=1e-14)


def _obstacles(rng, d, k, near):
    return [Obstacle(near + rng.normal(size=d) * 0.8, velocity=rng.normal(size=d) * 0.5,
                     radius=rng.uniform(0.05, 0.5)) for _ in range(k)]


@pytest.mark.parametrize("name", CALL_MODELS)
@pytest.mark.parametrize("weights", ["identity", "full"])
def test_compiled_call_with_limits_equals_reference(name, weights, tools):
    model = c3bf.make_model(name)
    kw = {}
    if weights == "full":
        m = model.m
        Q = np.eye(m) + 0.3 * np.ones((m, m))
        kw["weights"] = Q
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        filt = SafetyFilter(model, "c3bf", **kw)
    assert filt.limits is not None and filt._compiled is not None  # limits on (default) and compiled
    rng = np.random.default_rng(3)
    lo = np.where(np.isfinite(model.u_min), model.u_min, -3.0)
    hi = np.where(np.isfinite(model.u_max), model.u_max, 3.0)
    seen_active = 0
    for _ in range(60):
        x = _state(rng, model) * rng.choice([0.5, 1.0, 3.0])  # some states at or beyond a limit
        ur = rng.uniform(lo, hi) * rng.choice([1.0, 1.5])
        obs = _obstacles(rng, model.dim, int(rng.integers(0, 6)), model.position(x))
        seen_active += bool(tools.matches_reference(filt, x, ur, obs).limits_active)
    assert seen_active > 0  # the limits did bind in some of these problems


def test_the_compiled_call_runs_with_limits_and_answers_itself(monkeypatch):
    """With limits on, the step is the kernel's (the Python QP stage is not called)."""
    filt = SafetyFilter(c3bf.make_model("unicycle"))
    calls = []
    orig = filt._solver.solve
    monkeypatch.setattr(filt._solver, "solve", lambda *a, **k: calls.append(1) or orig(*a, **k))
    v = filt.limits["v_max"] - 0.05
    x = np.array([0.0, 0.0, 0.0, v, 0.0])
    u, info = filt(x, np.array([1.0, 0.0]), [Obstacle([5.0, 3.1], radius=0.3), Obstacle([5.0, -3.0], radius=0.3)])
    assert not calls
    assert info.status == "optimal" and info.solver == "active_set"
    assert info.limits_active == ("v_max",)  # a = 1 would exceed k (v_max - v) = 0.5: the limit binds
    assert u[0] == pytest.approx(filt.limits["gain"] * 0.05, rel=1e-9)


class _TiltUnicycle(Unicycle):
    """A unicycle with one more limit row (as a new limit added to a model would be)."""

    def limit_defaults(self):
        return {**super().limit_defaults(), "tilt": 1.0}

    def limit_rows(self, x, values=None):
        q = self.limit_defaults() if values is None else values
        base = Unicycle.limit_rows(self, x, {k: v for k, v in q.items() if k != "tilt"})
        A = np.concatenate([base.A, np.array([[1.0, 1.0]])], axis=-2)
        b = np.concatenate([base.b, [-q["tilt"]]], axis=-1)
        return LimitRows(A, b, base.names + ("tilt",))


def test_an_unknown_limit_set_keeps_the_python_path_and_every_row():
    model = _TiltUnicycle()
    assert compiled.pack_limits(model, model.limit_defaults()) is None
    filt = SafetyFilter(model)
    assert filt._compiled is None
    x = np.array([0.0, 0.0, 0.0, 0.0, 0.0])
    u, info = filt(x, np.array([-1.0, -1.0]), [])  # the tilt row u0 + u1 >= -1 binds
    assert u[0] + u[1] >= -1.0 - 1e-9 and "tilt" in info.limits_active


def test_a_renamed_row_of_a_known_model_keeps_the_python_path(monkeypatch):
    model = c3bf.make_model("unicycle")
    orig = Unicycle.limit_rows

    def renamed(self, x, values=None):
        A, b, names = orig(self, x, values)
        return LimitRows(A, b, names[:-1] + ("omega_low",))

    monkeypatch.setattr(Unicycle, "limit_rows", renamed)
    assert compiled.pack_limits(model, model.limit_defaults()) is None
    assert SafetyFilter(model)._compiled is None


@pytest.mark.parametrize("name", ROW_MODELS)
def test_batched_compiled_filter_with_limits_equals_single_filter(name):
    from c3bf.batch import BatchSafetyFilter

    model = c3bf.make_model(name)
    rng = np.random.default_rng(5)
    B, N = 40, 4
    X = np.stack([_state(rng, model) * rng.choice([0.5, 1.0, 3.0]) for _ in range(B)])
    lo = np.where(np.isfinite(model.u_min), model.u_min, -3.0)
    hi = np.where(np.isfinite(model.u_max), model.u_max, 3.0)
    U = rng.uniform(lo, hi, size=(B, model.m))
    C = model.position(X)[:, None, :] + rng.normal(size=(B, N, model.dim)) * 0.8
    V = rng.normal(size=(B, N, model.dim)) * 0.5
    R = rng.uniform(0.05, 0.4, size=(B, N))
    M = rng.random((B, N)) < 0.7
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        batch = BatchSafetyFilter(model, "c3bf", limits=True, backend="numba")
        single = SafetyFilter(model, "c3bf")
    assert batch.backend == "numba"
    ub, info = batch(X, U, C, V, R, mask=M)
    limited = 0
    for i in range(B):
        obs = [Obstacle(C[i, j], velocity=V[i, j], radius=R[i, j]) for j in range(N) if M[i, j]]
        us, si = single(X[i], U[i], obs)
        assert info.status[i] == si.status, i
        np.testing.assert_allclose(ub[i], us, rtol=0, atol=1e-6 * (1.0 + np.max(np.abs(us))))
        limited += bool(si.limits_active)
    assert limited > 0


def test_kernels_scale_rows_as_rescale_rows():
    """issue 10: the numba kernels scale rows beyond ROW_SCALE_MAX by the numpy rule, bit for bit."""
    from c3bf.batch._kernels import scale_row
    from c3bf.qp.scaling import rescale_rows

    rng = np.random.default_rng(2)
    G = rng.normal(size=(30, 3)) * 10.0 ** rng.uniform(-5, 40, size=(30, 1))
    g = rng.normal(size=30) * 10.0 ** rng.uniform(-5, 40, size=30)
    Gs, gs = np.empty_like(G), np.empty_like(g)
    for j in range(30):
        scale_row(G, g, j, 3, Gs, gs)
    A2, b2 = rescale_rows([tuple(r) for r in G.tolist()], g.tolist())
    assert np.array_equal(Gs, np.array(A2)) and np.array_equal(gs, np.array(b2))
    assert np.any(Gs != G)  # some rows were scaled


@pytest.mark.parametrize("name", ["point2d", "unicycle", "point3d"])
def test_huge_rows_numba_backend_equals_numpy_backend(name):
    from c3bf.batch import BatchSafetyFilter

    model = c3bf.make_model(name)
    d = model.dim
    rng = np.random.default_rng(0)
    B = 60
    X = np.zeros((B, model.n))
    s = 10.0 ** rng.uniform(14, 17, size=(B, 1, 1))  # rows of size ~1e30: scaled before the QP
    C = rng.normal(size=(B, 2, d)) * s
    V = -C * rng.uniform(0.5, 2, size=(B, 2, 1)) + rng.normal(size=(B, 2, d)) * s * 0.1
    R = np.full((B, 2), 0.3)
    U = rng.uniform(model.u_min, model.u_max, size=(B, model.m))
    u1, i1 = BatchSafetyFilter(model, "c3bf", backend="numpy")(X, U, C, V, R)
    u2, i2 = BatchSafetyFilter(model, "c3bf", backend="numba")(X, U, C, V, R)
    assert np.array_equal(i1.status, i2.status)
    np.testing.assert_allclose(u1, u2, rtol=0, atol=1e-6)
    assert np.any(np.abs(i1.Lg_h) > 1e14)


def test_compiled_closed_loop_keeps_the_speed_limit():
    """The numba closed loop with limits on: the batched filter is compiled and the unicycle stays within v_max."""
    from c3bf.sim.batch import BatchSimulator

    model = c3bf.make_model("unicycle")
    B = 6
    x0 = np.zeros((B, 5))
    x0[:, 1] = np.linspace(-0.5, 0.5, B)
    goals = np.column_stack([np.full(B, 6.0), x0[:, 1]])
    centers = np.array([[[3.0, 0.05]]] * B)
    sim = BatchSimulator(model, "c3bf", duration=8.0, backend="numba", filter_options={"limits": {"v_max": 0.15}})
    assert sim.filter.backend == "numba" and sim.filter.limits is not None
    res = sim.run(x0, goals, centers, None, np.full((B, 1), 0.3))
    v_max = sim.filter.limits["v_max"]
    free = BatchSimulator(model, "c3bf", duration=8.0, backend="numba").run(x0, goals, centers, None,
                                                                             np.full((B, 1), 0.3))
    assert v_max == 0.15 and np.max(free.peak_speed) > v_max * 1.3  # without the limit it drives faster
    assert np.max(res.peak_speed) <= v_max * 1.01


@pytest.mark.parametrize("name", c3bf.available_models())
def test_every_builtin_model_runs_compiled_with_its_default_limits(name):
    """Each built-in model with its default limit set: the single call and the batched filter are compiled."""
    from c3bf.batch import BatchSafetyFilter

    model = c3bf.make_model(name)
    barriers = [b for b in c3bf.available_barriers() if model.dim == 3 or b != "c3bf-projection"]
    for bar in barriers:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            filt = SafetyFilter(model, bar)
            batch = BatchSafetyFilter(model, bar, limits=True)
        assert filt.limits is not None and filt.limits == model.limit_defaults()
        assert filt._compiled is not None, (name, bar)
        assert filt._compiled.limit_names == model.limit_rows(np.zeros(model.n)).names  # every row, none dropped
        assert batch.backend == "numba", (name, bar)
