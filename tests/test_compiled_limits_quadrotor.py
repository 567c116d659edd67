"""The quadrotor's compiled limit rows (speed, tilt HOCBF, yaw rate) in c3bf._numba.limits.

Row by row equal to ``Quadrotor.limit_rows`` (A and b) at random and near-degenerate states (level attitude,
tilt at its bound, zero and large body rates, pitch near the Euler singularity, other parameters), in the
single compiled call and over a batch; the compiled single call with the default limits equals
``call_reference``; the batched numba filter uses the compiled rows; an unknown limit set of the quadrotor
keeps the Python rows.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

import c3bf
from c3bf import Obstacle, SafetyFilter
from c3bf.models.base import LimitRows
from c3bf.models.quadrotor import Quadrotor

pytest.importorskip("numba", reason="the compiled limit rows need numba")

from c3bf._numba import limits as compiled  # noqa: E402

NAMES = ("v_max", "roll_max", "roll_min", "pitch_max", "pitch_min", "yaw_rate_max", "yaw_rate_min")


def _models():
    return [c3bf.make_model("quadrotor"), c3bf.make_model("quadrotor", layout="+"),
            c3bf.make_model("quadrotor", l=0.0), c3bf.make_model("quadrotor", inertia=(1e-5, 2e-5, 4e-5), l=0.1)]


def _degenerate_states(model, rng):
    """States where the rows are easy to get wrong: each is listed with why."""
    tm = model.params.tilt_max
    wz = model.params.yaw_rate_max
    out = [np.zeros(12)]  # hover: level, at rest (|v_v| = 0: the smoothed norms only)
    x = np.zeros(12)
    x[9:12] = [0.7, -0.4, 1.1]  # level attitude, turning
    out.append(x)
    for phi, th in ((tm, 0.0), (-tm, 0.0), (0.0, tm), (0.0, -tm), (tm, -tm), (-tm, tm)):  # tilt at its bound
        x = np.zeros(12)
        x[6], x[7] = phi, th
        x[9:12] = rng.normal(size=3)
        out.append(x)
    for th in (1.5, -1.5, math.pi / 2 - 1e-6):  # pitch near the Euler singularity (tan, 1 / cos^2 large)
        x = rng.normal(size=12) * 0.3
        x[7] = th
        out.append(x)
    x = np.zeros(12)
    x[11] = wz  # yaw rate at its bound
    out.append(x)
    x = np.zeros(12)
    x[11] = -wz
    x[3:6] = [0.6, -0.5, 0.4]  # moving near the speed limit
    out.append(x)
    x = np.zeros(12)
    x[9:11] = [40.0, -30.0]  # fast roll and pitch rates (the rate norm far beyond eps_w)
    out.append(x)
    for _ in range(60):  # random states, angles beyond the bounds too
        x = rng.normal(size=12)
        x[6:8] *= 0.6
        out.append(x)
    return out


def _compiled_rows(model, values, x):
    vec, names = compiled.pack_limits(model, values)
    pk = model.point(x)
    LA = np.full((compiled.MAX_ROWS, model.m), np.nan)
    Lb = np.full(compiled.MAX_ROWS, np.nan)
    L = compiled.limit_rows_into(vec, x, pk.velocity, pk.accel_drift, pk.accel_input, model.I, model.I_inv, LA, Lb)
    return LA[:L], Lb[:L], names


def _assert_rows_equal(A1, b1, A2, b2):
    assert A1.shape == A2.shape and b1.shape == b2.shape
    sa = 1.0 + np.max(np.abs(A2))
    sb = 1.0 + np.max(np.abs(b2))
    np.testing.assert_allclose(A1, A2, rtol=1e-12, atol=1e-13 * sa)
    np.testing.assert_allclose(b1, b2, rtol=1e-12, atol=1e-13 * sb)


def _values(model, rng, trial):
    if trial % 3 == 0:
        return model.limit_defaults()
    return model.limit_values({k: float(v) * rng.uniform(0.5, 1.5) for k, v in model.limit_defaults().items()})


def test_the_quadrotor_limit_set_is_packed_with_all_seven_rows():
    model = c3bf.make_model("quadrotor")
    packed = compiled.pack_limits(model, model.limit_defaults())
    assert packed is not None
    assert packed[1] == NAMES == model.limit_rows(np.zeros(12)).names
    assert len(NAMES) <= compiled.MAX_ROWS


def test_pack_limits_reads_the_public_body_rate_input_map(monkeypatch):
    model = c3bf.make_model("quadrotor")
    J = np.arange(12.0).reshape(3, 4)
    monkeypatch.setattr(Quadrotor, "angular_accel_input", property(lambda self: J))
    vec, _ = compiled.pack_limits(model, model.limit_defaults())
    np.testing.assert_array_equal(vec[6:18], J.reshape(-1))  # J = I^-1 M, row-major after the six scalars


@pytest.mark.parametrize("k", range(4))
def test_compiled_rows_equal_limit_rows_at_degenerate_and_random_states(k):
    model = _models()[k]
    rng = np.random.default_rng(20 + k)
    states = _degenerate_states(model, rng)
    for trial, x in enumerate(states):
        values = _values(model, rng, trial)
        A, b, names = model.limit_rows(x, values)
        LA, Lb, cnames = _compiled_rows(model, values, x)
        assert cnames == names
        _assert_rows_equal(LA, Lb, A, b)


@pytest.mark.parametrize("k", range(4))
def test_batch_rows_equal_limit_rows_over_a_batch(k):
    model = _models()[k]
    rng = np.random.default_rng(40 + k)
    X = np.stack(_degenerate_states(model, rng))
    values = _values(model, rng, 1)
    packed = compiled.pack_limits(model, values)
    pos, vel, a0, Bv, _ = model.point(X)
    f64 = np.ascontiguousarray
    LA, Lb = compiled.batch_rows(model, packed, X, f64(vel), f64(a0), f64(Bv))
    A, b, _ = model.limit_rows(X, values)
    for i in range(X.shape[0]):
        _assert_rows_equal(LA[i], Lb[i], A[i], b[i])


def test_rows_that_overflow_are_written_as_the_impossible_row():
    # body rates of 1e160 rad/s (squares inf) and a yaw rate of 1e308 (the yaw-rate rows +-inf): each
    # row that is not finite becomes 0 u >= 1 (no kernel can call the step optimal), the others as given
    model = Quadrotor()
    values = model.limit_defaults()
    X = np.zeros((3, 12))
    X[0, 9:12] = [1e160, -1e160, 1e160]
    X[1, 11] = 1e308
    X[2, 9:12] = [0.3, -0.2, 0.1]  # finite: unchanged
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        A, b, _ = model.limit_rows(X, values)
        pos, vel, a0, Bv, _ = model.point(X)
    bad = ~(np.isfinite(b) & np.all(np.isfinite(A), axis=-1))
    assert bad[0].all() and bad[1, 5:].all() and not bad[1, :5].any() and not bad[2].any()
    RA, Rb = compiled.refuse_nonfinite(A, b)
    np.testing.assert_array_equal(RA[bad], 0.0)
    np.testing.assert_array_equal(Rb[bad], 1.0)
    np.testing.assert_array_equal(RA[~bad], A[~bad])
    np.testing.assert_array_equal(Rb[~bad], b[~bad])
    f64 = np.ascontiguousarray
    LA, Lb = compiled.batch_rows(model, compiled.pack_limits(model, values), X, f64(vel), f64(a0), f64(Bv))
    for i in range(3):
        SA, Sb, _ = _compiled_rows(model, values, X[i])
        for CA, Cb in ((LA[i], Lb[i]), (SA, Sb)):
            np.testing.assert_array_equal(CA[bad[i]], 0.0)
            np.testing.assert_array_equal(Cb[bad[i]], 1.0)
            if not bad[i].all():
                _assert_rows_equal(CA[~bad[i]], Cb[~bad[i]], A[i][~bad[i]], b[i][~bad[i]])


def _problem(model, rng):
    """A state near or beyond some limit, a thrust reference (zero, hover, full or random), 0-5 obstacles."""
    x = np.zeros(12)
    kind = rng.integers(0, 4)
    tm = model.params.tilt_max
    x[3:6] = rng.normal(size=3) * rng.choice([0.1, 0.5, 1.0])
    x[9:12] = rng.normal(size=3) * rng.choice([0.0, 0.5, 3.0])
    if kind == 0:
        x[6:8] = rng.choice([-1.0, 1.0], size=2) * tm * rng.uniform(0.9, 1.02, size=2)  # at the tilt bound
    elif kind == 1:
        x[6:9] = rng.normal(size=3) * 0.2
    elif kind == 2:
        x[11] = rng.choice([-1.0, 1.0]) * model.params.yaw_rate_max * rng.uniform(0.9, 1.05)
    fmax = float(model.u_max[0])
    ref = rng.integers(0, 4)
    if ref == 0:
        u_ref = np.zeros(4)  # zero thrust
    elif ref == 1:
        u_ref = np.full(4, model.hover_thrust)
    elif ref == 2:
        u_ref = np.full(4, fmax)
    else:
        u_ref = rng.uniform(0.0, fmax, size=4)
    pos = model.position(x)
    obs = [Obstacle(pos + rng.normal(size=3) * 0.6, velocity=rng.normal(size=3) * 0.5,
                    radius=float(rng.uniform(0.05, 0.3))) for _ in range(int(rng.integers(0, 6)))]
    return x, u_ref, obs


@pytest.mark.parametrize("weights", ["identity", "full"])
def test_compiled_quadrotor_call_with_limits_equals_reference(weights, tools):
    model = c3bf.make_model("quadrotor")
    kw = {"weights": np.eye(4) + 0.3 * np.ones((4, 4))} if weights == "full" else {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        filt = SafetyFilter(model, "c3bf", **kw)
    assert filt.limits is not None and filt._compiled is not None  # limits on (the default) and compiled
    rng = np.random.default_rng(9)
    tilt_binding = 0
    for _ in range(150):
        x, u_ref, obs = _problem(model, rng)
        active = tools.matches_reference(filt, x, u_ref, obs).limits_active
        tilt_binding += any(n.startswith(("roll", "pitch", "yaw")) for n in active)
    assert tilt_binding > 10  # the tilt and yaw-rate rows did bind in many of these problems


def test_a_binding_tilt_row_is_answered_by_the_kernel(monkeypatch):
    """At the roll bound rolling outward, the kernel (not the Python QP stage) answers and keeps the row."""
    model = c3bf.make_model("quadrotor")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        filt = SafetyFilter(model, "c3bf")
    calls = []
    orig = filt._solver.solve
    monkeypatch.setattr(filt._solver, "solve", lambda *a, **k: calls.append(1) or orig(*a, **k))
    x = np.zeros(12)
    x[6] = model.params.tilt_max - 0.02
    x[9] = 1.0  # rolling toward the bound
    u_ref = np.full(4, model.hover_thrust)
    u, info = filt(x, u_ref, [Obstacle([3.0, 0.0, 0.05], radius=0.2)])
    assert not calls
    assert info.solver == "active_set" and info.status == "optimal"
    assert "roll_max" in info.limits_active
    A, b, names = model.limit_rows(x, filt.limits)
    assert np.all(A @ u >= b - 1e-9 * (1.0 + np.abs(b)))  # every row holds, the roll row with equality
    j = names.index("roll_max")
    assert A[j] @ u == pytest.approx(b[j], rel=1e-9, abs=1e-12)
    assert A[j] @ u_ref < b[j]  # the reference alone would break it
    u2, _ = filt.call_reference(x, u_ref, [Obstacle([3.0, 0.0, 0.05], radius=0.2)])
    np.testing.assert_allclose(u, u2, rtol=0, atol=1e-9)


def test_batched_numba_filter_uses_the_compiled_rows(monkeypatch):
    """BatchSafetyFilter(quadrotor, limits=True) on numba takes the rows of c3bf._numba.limits, not limit_rows."""
    from c3bf.batch import BatchSafetyFilter

    model = c3bf.make_model("quadrotor")
    rng = np.random.default_rng(4)
    probs = [_problem(model, rng) for _ in range(30)]
    X = np.stack([p[0] for p in probs])
    U = np.stack([p[1] for p in probs])
    C = np.stack([model.position(p[0]) + rng.normal(size=(3, 3)) * 0.6 for p in probs])
    V = rng.normal(size=(30, 3, 3)) * 0.3
    R = rng.uniform(0.05, 0.3, size=(30, 3))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        batch = BatchSafetyFilter(model, "c3bf", limits=True, backend="numba")
        single = SafetyFilter(model, "c3bf")
    calls = []
    orig = Quadrotor.limit_rows
    monkeypatch.setattr(Quadrotor, "limit_rows", lambda self, x, values=None: calls.append(np.shape(x)) or orig(
        self, x, values))
    ub, info = batch(X, U, C, V, R)
    assert not [c for c in calls if len(c) == 2]  # no batched numpy limit rows (row-by-row fallbacks may call it)
    monkeypatch.setattr(Quadrotor, "limit_rows", orig)
    for i in range(X.shape[0]):
        obs = [Obstacle(C[i, j], velocity=V[i, j], radius=R[i, j]) for j in range(3)]
        us, si = single.call_reference(X[i], U[i], obs)  # the reference path: the model's own rows
        assert info.status[i] == si.status, i
        np.testing.assert_allclose(ub[i], us, rtol=0, atol=1e-6 * (1.0 + np.max(np.abs(us))))


def test_an_unknown_quadrotor_limit_set_keeps_the_python_rows(monkeypatch):
    """An eighth row (a limit added to the model) or a subclass: no compiled twin, every row kept."""

    class Heavier(Quadrotor):
        pass

    assert compiled.pack_limits(Heavier(), Heavier().limit_defaults()) is None
    orig = Quadrotor.limit_rows

    def with_ceiling(self, x, values=None):  # a made-up eighth row: total thrust <= 0.2 N
        A, b, names = orig(self, x, values)
        A = np.concatenate([A, -np.ones(A.shape[:-2] + (1, 4))], axis=-2)
        b = np.concatenate([b, np.full(b.shape[:-1] + (1,), -0.2)], axis=-1)
        return LimitRows(A, b, names + ("thrust_sum",))

    monkeypatch.setattr(Quadrotor, "limit_rows", with_ceiling)
    model = c3bf.make_model("quadrotor")
    assert compiled.pack_limits(model, model.limit_defaults()) is None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        filt = SafetyFilter(model, "c3bf")
    assert filt._compiled is None
    u, info = filt(np.zeros(12), np.full(4, float(model.u_max[0])), [])
    assert float(np.sum(u)) <= 0.2 + 1e-9 and "thrust_sum" in info.limits_active
