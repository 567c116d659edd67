"""The fast single-call path of SafetyFilter gives the reference (vectorised NumPy) answers.

The fast path (``SafetyFilter._fast``: model ``_point_lists``, barrier
``scalar_value_and_grad``, projection of cylinders in floats) and
``SafetyFilter.call_reference`` (``Barrier.lie_batch``) build the same
constraints; both then go through the same QP stage.  Here both are run on
random problems for every model and barrier (projected cylinders included)
and must agree to 1e-12 (relative and absolute) in h, Lf_h, Lg_h, u and
everything else FilterInfo carries.

One documented exception: on *infeasible* steps the least-violation fallback
can have non-unique minimisers, so there the violation reached is compared
(1e-6 relative), not ``u``."""

from __future__ import annotations

import copy
import dataclasses
import pickle
import time
import warnings

import zlib

import numpy as np
import pytest

import c3bf
from c3bf import Obstacle, SafetyFilter
from c3bf.barriers import CollisionConeCBF
from c3bf.errors import C3BFInputError
from c3bf.models import Unicycle

MODELS = ("unicycle", "bicycle", "quadrotor", "point2d", "point3d")
BARRIERS = ("c3bf", "c3bf-projection", "hocbf", "ho-sqrt", "ellipse")
TOL = dict(rtol=1e-12, atol=1e-12)


def _random_obstacles(rng, d, n, near=None):
    obs = []
    for _ in range(n):
        c = rng.normal(size=d) * 1.5 if near is None else near + rng.normal(size=d) * 0.6
        v = rng.normal(size=d) * 0.5
        kind = int(rng.integers(0, 3))
        if kind == 0:
            obs.append(Obstacle(c, velocity=v, radius=rng.uniform(0.05, 0.6)))
        elif kind == 1:
            obs.append(Obstacle(c, velocity=v, axes=rng.uniform(0.05, 0.6, size=d)))
        elif d == 3:
            obs.append(Obstacle(c, velocity=v, radius=0.3, axis=rng.normal(size=3), height=rng.uniform(0.3, 3.0)))
        else:
            obs.append(Obstacle(c, velocity=v * 0.0, radius=rng.uniform(0.05, 0.6)))  # static
    return obs


def _random_state(rng, model):
    x = rng.normal(size=model.n)
    if model.name == "quadrotor":
        x[6:9] *= 0.4
        x[9:12] *= 2.0
    return x


def _close(a, b, tol=1e-12, what=""):
    """``|a - b| <= tol (1 + max|b|)`` elementwise: 1e-12 relative to the scale of the quantity."""
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape, what
    scale = 1.0 + (float(np.max(np.abs(b))) if b.size else 0.0)
    np.testing.assert_allclose(a, b, rtol=0, atol=tol * scale, err_msg=what)


def _compare(f, x, u_ref, obs):
    # the fast path itself (not SafetyFilter.__call__, which would hand a problem it declines to the reference)
    out = f._fast(x, u_ref, obs, time.perf_counter())
    assert out is not None, "the fast path declined a problem it must handle"
    u1, i1 = out
    u2, i2 = f.call_reference(x, u_ref, obs)
    assert i1.status == i2.status
    assert i1.solver == i2.solver
    assert i1.flags == i2.flags
    assert i1.solve_time_s > 0
    for name in ("h", "Lf_h", "Lg_h"):
        a, b = getattr(i1, name), getattr(i2, name)
        assert a.dtype == b.dtype, name
        _close(a, b, what=name)
    assert u1.shape == u2.shape and u1.dtype == u2.dtype
    if i2.status != "infeasible":
        # the slack QP's solution moves ~rho times its inputs' rounding: 1e-9 there
        tol = 1e-12 if f.slack_penalty is None else 1e-9
        _close(u1, u2, tol, what="u")
        # residual = Lg_h u - b: cancellation, so measured against the size of its terms
        b = -(i2.Lf_h + f.gamma * i2.h)
        terms = 1.0 + (float(np.max(np.abs(b)) + np.max(np.abs(i2.Lg_h) @ np.abs(u2))) if b.size else 0.0)
        np.testing.assert_allclose(i1.residual, i2.residual, rtol=0, atol=tol * terms)
        np.testing.assert_allclose(i1.slack, i2.slack, rtol=0, atol=tol * terms)
        # ``modified`` is an exact comparison with u_ref: DAQP may return u_ref up to rounding
        if i2.solver not in ("daqp", "active_set") or np.max(np.abs(u2 - np.asarray(u_ref, dtype=float))) > 1e-9:
            assert i1.modified == i2.modified
        assert np.array_equal(i1.active, i2.active)
    else:
        # the least-violation fallback: its minimiser can be non-unique (ties broken by a 1e-8-weighted
        # tracking term), so compare the violation it reaches, and the bounds
        v1 = float(np.sum(i1.slack**2))
        v2 = float(np.sum(i2.slack**2))
        assert v1 == pytest.approx(v2, rel=1e-6, abs=1e-9)
        assert np.all(u1 >= f.u_min - 1e-12) and np.all(u1 <= f.u_max + 1e-12)
    assert i1.min_h == pytest.approx(i2.min_h, rel=1e-12, abs=1e-12) or i1.min_h == i2.min_h
    l1, l2 = i1.lie, i2.lie
    assert np.array_equal(l1.flags, l2.flags)
    for name in ("dh_dp", "dh_dv", "p", "v", "r"):
        _close(getattr(l1, name), getattr(l2, name), what=name)
    assert np.all(np.isfinite(u1))
    return i1


@pytest.mark.parametrize("model_name", MODELS)
@pytest.mark.parametrize("barrier", BARRIERS)
def test_fast_equals_reference_random(model_name, barrier):
    if barrier == "c3bf-projection" and c3bf.make_model(model_name).dim == 2:
        pytest.skip("c3bf-projection is refused on planar models (test_unrepresentable.py)")
    rng = np.random.default_rng(zlib.crc32(f"{model_name}/{barrier}".encode()))
    model = c3bf.make_model(model_name)
    statuses, solvers = set(), set()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # ellipse: relative degree 2 warning
        filters = [
            SafetyFilter(model, barrier, limits=False),
            SafetyFilter(model, barrier, gamma=2.5, margin=0.05, robot_radius=0.2, limits=False),
            SafetyFilter(model, barrier, weights=rng.uniform(0.3, 3.0, model.m), limits=False),
            SafetyFilter(model, barrier, u_min=-np.inf, u_max=np.inf, limits=False),
        ]
    for trial in range(60):
        f = filters[trial % len(filters)]
        x = _random_state(rng, model)
        near = model.position(x) if trial % 2 else None
        obs = _random_obstacles(rng, model.dim, int(rng.integers(0, 6)), near)
        u_ref = rng.uniform(model.u_min, model.u_max) * 1.3
        info = _compare(f, x, u_ref, obs)
        statuses.add(info.status)
        solvers.add(info.solver)
    assert ("closed_form" in solvers and solvers & {"daqp", "active_set"}) or model_name == "quadrotor"
    assert "optimal" in statuses


@pytest.mark.parametrize("model_name", MODELS)
def test_fast_equals_reference_many_obstacles(model_name):
    """Many constraints, several active at once (obstacles all around, fast approach)."""
    rng = np.random.default_rng(7)
    model = c3bf.make_model(model_name)
    f = SafetyFilter(model, "c3bf")
    active_multi = 0
    statuses = set()
    for _ in range(30):
        x = _random_state(rng, model) * 0.3
        pos = model.position(x)
        obs = [Obstacle(pos + rng.normal(size=model.dim) * 2.0, velocity=rng.normal(size=model.dim) * 0.3,
                        radius=rng.uniform(0.1, 0.4)) for _ in range(int(rng.integers(5, 21)))]
        info = _compare(f, x, rng.uniform(model.u_min, model.u_max), obs)
        active_multi += int(info.status == "optimal" and info.active.sum() >= 2)
        statuses.add(info.status)
    assert active_multi >= 3 and "optimal" in statuses


def test_fast_equals_reference_singular_situations():
    """Inside an obstacle, in the boundary band, at (near) zero relative speed, exactly on the boundary."""
    for model_name in MODELS:
        model = c3bf.make_model(model_name)
        for barrier in ("c3bf", "hocbf", "ho-sqrt"):
            f = SafetyFilter(model, barrier)
            x = np.zeros(model.n)
            d = model.dim
            pos = model.position(x)
            e = np.zeros(d)
            e[0] = 1.0
            r = 0.3 + f.robot_radius
            vel = model.point_velocity(x)
            for dist in (0.0, 0.5 * r, r, r * 1.0001, r * 1.01, 3 * r):
                for speed in (0.0, 1e-5, 1e-3, 0.5):
                    ob = Obstacle(pos + dist * e + 1e-9, velocity=vel + speed * e, radius=0.3)
                    u_ref = (model.u_min + model.u_max) / 2 if model_name == "quadrotor" else np.zeros(model.m)
                    _compare(f, x, u_ref, [ob])


def test_flags_reach_the_fast_path():
    model = c3bf.make_model("unicycle")
    f = SafetyFilter(model, "c3bf")
    x = np.zeros(5)
    pos = model.position(x)
    _, info = f(x, [0, 0], [Obstacle(pos + [0.1, 0.0], radius=0.3)])
    assert info.flags == (("low_speed", "inside"),)
    assert info.lie.flags.dtype == np.int64


def test_input_forms_and_errors_match():
    model = c3bf.make_model("unicycle")
    f = SafetyFilter(model, "c3bf")
    ob = Obstacle([1.0, 0.1], velocity=[-0.3, 0.0], radius=0.25)
    ref_u, _ = f.call_reference(np.array([0, 0, 0, 0.2, 0.0]), np.array([0.5, 0.0]), [ob])
    for x in ([0, 0, 0, 0.2, 0], (0.0, 0.0, 0.0, 0.2, 0.0), np.array([0.0, 0.0, 0.0, 0.2, 0.0])):
        for u_ref in ([0.5, 0], (0.5, 0.0), np.array([0.5, 0.0]), np.array([1, 0]) / 2):
            u, info = f(x, u_ref, ob)  # a single Obstacle is accepted too
            np.testing.assert_allclose(u, ref_u, **TOL)
    x32 = np.array([0, 0, 0, 0.2, 0], dtype=np.float32)
    np.testing.assert_allclose(f(x32, [0.5, 0], [ob])[0], f.call_reference(x32, [0.5, 0], [ob])[0], **TOL)
    for bad_x, msg in ((np.zeros(4), r"expected shape \(5,\)"), ([0, 0, np.nan, 0, 0], "finite"),
                       ([0, 0, np.inf, 0, 0], "finite"), ("abc", "numeric array"), ([[0]] * 5, "shape")):
        with pytest.raises(C3BFInputError, match=msg):
            f(bad_x, [0, 0], [ob])
        with pytest.raises(C3BFInputError, match=msg):
            f.call_reference(bad_x, [0, 0], [ob])
    with pytest.raises(C3BFInputError, match="finite"):
        f(np.zeros(5), [np.nan, 0], [ob])
    with pytest.raises(C3BFInputError, match="obstacle 1: expected a c3bf.Obstacle"):
        f(np.zeros(5), [0, 0], [ob, "rock"])
    with pytest.raises(C3BFInputError, match="3D"):
        f(np.zeros(5), [0, 0], [Obstacle([1, 0, 0], radius=0.2)])
    bad = Obstacle([1.0, 0.0], radius=0.2)
    bad.center = np.array([np.nan, 0.0])
    with pytest.raises(C3BFInputError):
        f(np.zeros(5), [0, 0], [bad])


def test_slack_and_full_weights_match():
    rng = np.random.default_rng(3)
    for model_name in ("unicycle", "point3d", "quadrotor"):
        model = c3bf.make_model(model_name)
        Q = rng.normal(size=(model.m, model.m))
        fs = [SafetyFilter(model, "c3bf", slack_penalty=1e3), SafetyFilter(model, "c3bf", weights=Q @ Q.T + np.eye(model.m))]
        for f in fs:
            for _ in range(10):
                x = _random_state(rng, model)
                obs = _random_obstacles(rng, model.dim, int(rng.integers(1, 4)), model.position(x))
                _compare(f, x, rng.uniform(model.u_min, model.u_max), obs)


def test_overridden_barrier_or_model_falls_back_to_reference():
    """A subclass that overrides only the reference method must not get the parent's fast twin."""

    class Doubled(CollisionConeCBF):
        def value_and_grad(self, p, v, r, axes):
            h, hp, hv, fl = super().value_and_grad(p, v, r, axes)
            return 2 * h, 2 * hp, 2 * hv, fl

    class Shifted(Unicycle):
        def point(self, x):
            pk = super().point(x)
            return dataclasses.replace(pk, position=pk.position + 0.1)

    assert CollisionConeCBF().fast_kernel() is not None
    assert Doubled().fast_kernel() is None
    ob = Obstacle([1.0, 0.2], velocity=[-0.5, 0.0], radius=0.3)
    x = np.array([0.0, 0.0, 0.0, 0.3, 0.0])
    u, info = SafetyFilter(c3bf.make_model("unicycle"), Doubled())(x, [0.5, 0.0], [ob])
    _, plain = SafetyFilter(c3bf.make_model("unicycle"), "c3bf")(x, [0.5, 0.0], [ob])
    np.testing.assert_allclose(info.h, 2 * plain.h, **TOL)
    f = SafetyFilter(Shifted(), "c3bf")
    _, i1 = f(x, [0.5, 0.0], [ob])
    _, i2 = f.call_reference(x, [0.5, 0.0], [ob])
    np.testing.assert_allclose(i1.lie.p, i2.lie.p, **TOL)
    np.testing.assert_allclose(i1.lie.p, plain.lie.p - 0.1, **TOL)


def test_model_point_lists_match_point():
    rng = np.random.default_rng(11)
    for name in c3bf.available_models():
        model = c3bf.make_model(name)
        for _ in range(30):
            x = rng.normal(size=model.n)
            pk = model.point(x)
            pos, vel, a0, bv, bp = model._point_lists(x.tolist())
            np.testing.assert_allclose(pos, pk.position, **TOL)
            np.testing.assert_allclose(vel, pk.velocity, **TOL)
            np.testing.assert_allclose(a0, pk.accel_drift, **TOL)
            np.testing.assert_allclose(np.array(bv).T, pk.accel_input, **TOL)
            if pk.vel_input is None:
                assert bp is None
            else:
                np.testing.assert_allclose(np.array(bp).T, pk.vel_input, **TOL)


def test_lazy_info_behaves_like_a_dataclass():
    model = c3bf.make_model("unicycle")
    f = SafetyFilter(model, "c3bf")
    obs = [Obstacle([1.0, 0.1], velocity=[-0.3, 0.0], radius=0.25), Obstacle([2.0, -0.5], radius=0.25)]
    x = np.array([0, 0, 0, 0.2, 0.0])
    _, info = f(x, [0.5, 0.0], obs)
    _, ref = f.call_reference(x, [0.5, 0.0], obs)
    assert info.min_h == pytest.approx(ref.min_h, rel=1e-12)
    clone = pickle.loads(pickle.dumps(info))
    np.testing.assert_allclose(clone.Lg_h, ref.Lg_h, **TOL)
    d = dataclasses.asdict(copy.copy(info))
    assert set(d) == {fld.name for fld in dataclasses.fields(c3bf.FilterInfo)}
    np.testing.assert_allclose([t.h for t in d["terms"]], ref.h, **TOL)
    assert info.h is info.h and info.lie is info.lie  # computed once, then cached
    assert info.lie.h is info.h  # same sharing as the reference record
    rep = dataclasses.replace(info, status="relaxed")
    assert rep.status == "relaxed" and np.array_equal(rep.h, info.h)
    with pytest.raises(AttributeError):
        info.not_a_field  # noqa: B018
    with pytest.raises(dataclasses.FrozenInstanceError):
        info.status = "x"
    _, empty = f(x, [0.5, 0.0], [])
    assert empty.h.shape == (0,) and empty.Lg_h.shape == (0, 2) and empty.min_h == float("inf")
    assert empty.lie.p.shape == (0, 2)


def test_changed_filter_attributes_are_picked_up():
    model = c3bf.make_model("point2d")
    f = SafetyFilter(model, "c3bf")
    ob = Obstacle([1.5, 0.0], velocity=[-0.2, 0.0], radius=0.3)
    x = np.array([0.0, 0.0, 0.5, 0.0])
    u1, i1 = f(x, [0.0, 0.0], [ob])
    assert i1.status == "optimal" and i1.modified
    f.gamma = 0.2
    u2, i2 = f(x, [0.0, 0.0], [ob])
    _, r2 = f.call_reference(x, [0.0, 0.0], [ob])
    np.testing.assert_allclose(u2, f.call_reference(x, [0.0, 0.0], [ob])[0], **TOL)
    assert i2.status == r2.status
    assert not np.allclose(u1, u2)


def test_bench_table_and_plot(tmp_path):
    """The benchmark helpers format and plot records (no timing is asserted)."""
    from c3bf.bench import _problems, format_table, plot_growth

    probs = _problems("quadrotor", 3, 4, seed=0)
    assert len(probs) == 4 and len(probs[0][2]) == 3
    recs = [
        {"case": "growth/obstacles=1", "impl": "c3bf", "median_us": 5.0, "p95_us": 7.0, "per_second": 2e5,
         "n_obstacles": 1, "group": "growth-obstacles"},
        {"case": "growth/obstacles=10", "impl": "c3bf", "median_us": 30.0, "p95_us": 40.0, "per_second": 3e4,
         "n_obstacles": 10, "group": "growth-obstacles"},
        {"case": "growth/agents=10", "impl": "c3bf-batched", "median_us": 50.0, "p95_us": 60.0, "per_second": 2e4,
         "batch": 10, "group": "growth-agents"},
        {"case": "growth/agents=1000", "impl": "c3bf-batched", "median_us": 6.0, "p95_us": 6.5, "per_second": 1.6e5,
         "batch": 1000, "group": "growth-agents"},
        {"case": "peers", "impl": "skipped", "median_us": float("nan"), "p95_us": float("nan"),
         "per_second": float("nan"), "note": "cvxpy not installed"},
    ]
    table = format_table(recs)
    assert table.count("\n") == len(recs) + 1 and "cvxpy not installed" in table and "| - |" in table
    out = plot_growth(recs, str(tmp_path / "g.png"))
    assert (tmp_path / "g.png").stat().st_size > 1000 and out.endswith("g.png")


@pytest.mark.parametrize("model_name", ("quadrotor", "point3d"))
@pytest.mark.parametrize("barrier", ("c3bf-projection", "hocbf", "ho-sqrt"))
def test_projected_long_cylinders_on_the_fast_path(model_name, barrier):
    """Unbounded cylinders along random axes (projection P = I - n n^T) among spheres: fast == reference."""
    rng = np.random.default_rng(zlib.crc32(f"cyl/{model_name}/{barrier}".encode()))
    model = c3bf.make_model(model_name)
    f = SafetyFilter(model, barrier, limits=False)
    statuses = set()
    for _ in range(25):
        x = _random_state(rng, model)
        pos = model.position(x)
        obs = [Obstacle(pos + rng.normal(size=3) * 1.5, velocity=rng.normal(size=3) * 0.4, radius=rng.uniform(0.05, 0.4),
                        axis=rng.normal(size=3), height=np.inf) for _ in range(10)]
        obs.append(Obstacle(pos + rng.normal(size=3), velocity=rng.normal(size=3) * 0.3, radius=0.2))
        u_ref = rng.uniform(model.u_min, model.u_max)
        info = _compare(f, x, u_ref, obs)
        statuses.add(info.status)
        assert info.lie.r[:10] == pytest.approx([ob.radius + f.robot_radius for ob in obs[:10]], rel=1e-15)
    assert "optimal" in statuses


def test_obstacle_iterators_are_read_once_by_both_paths():
    """A generator of obstacles: a problem the fast path declines must reach the reference path intact."""
    model = c3bf.make_model("point3d")
    f = SafetyFilter(model, "c3bf")
    x = np.array([0.0, 0.0, 0.0, 0.5, 0.0, 0.0])
    ok = [Obstacle([1.0, 0.05, 0.0], velocity=[-0.5, 0.0, 0.0], radius=0.3)]
    u_list, _ = f(x, [0.0, 0.0, 0.0], ok)
    u_gen, info = f(x, [0.0, 0.0, 0.0], (ob for ob in ok))
    np.testing.assert_array_equal(u_gen, u_list)
    assert info.h.shape == (1,)
    unbounded = Obstacle([1.0, 0.0, 0.0], radius=0.2, axis=[0.0, 0.0, 1.0], height=np.inf)
    with pytest.raises(c3bf.UnsupportedObstacleError):
        f(x, [0.0, 0.0, 0.0], (ob for ob in ok + [unbounded]))
    with pytest.raises(C3BFInputError, match="obstacle 1"):
        f(x, [0.0, 0.0, 0.0], iter(ok + ["rock"]))


@pytest.mark.parametrize("model_name", ("unicycle", "quadrotor"))
def test_compiled_qp_and_daqp_give_the_same_step(model_name, monkeypatch):
    """Several obstacles: the compiled active-set QP (numba installed) and DAQP (without) agree."""
    pytest.importorskip("numba")
    from c3bf.filter import single
    from c3bf.qp import least_violation as lv

    rng = np.random.default_rng(zlib.crc32(f"qp/{model_name}".encode()))
    model = c3bf.make_model(model_name)
    compiled = SafetyFilter(model, "c3bf", weights=rng.uniform(0.5, 2.0, model.m))
    cases = []
    for _ in range(60):
        x = _random_state(rng, model) * 0.5
        obs = _random_obstacles(rng, model.dim, int(rng.integers(2, 9)), model.position(x))
        cases.append((x, rng.uniform(model.u_min, model.u_max), obs))
    first = [compiled(x, u_ref, obs) for x, u_ref, obs in cases]
    monkeypatch.setattr(lv, "_compiled", False)  # as without numba
    monkeypatch.setattr(single, "USE_COMPILED", False)  # and without the compiled single call
    plain = SafetyFilter(model, "c3bf", weights=compiled.config.w_diag)
    solvers = set()
    for (x, u_ref, obs), (u1, i1) in zip(cases, first):
        u2, i2 = plain(x, u_ref, obs)
        solvers.add((i1.solver, i2.solver))
        assert i1.status == i2.status
        if i2.status == "optimal":
            scale = 1.0 + float(np.max(np.abs(u2)))
            np.testing.assert_allclose(u1, u2, rtol=0, atol=1e-8 * scale)
    assert ("active_set", "daqp") in solvers


def test_degenerate_feasible_point_is_not_called_infeasible():
    """Robot at rest among static obstacles on all sides: b = 0 and the only feasible input is u = 0.

    The compiled active-set kernel can call this degenerate problem infeasible; the filter must still find
    u = 0 ("optimal"), as DAQP and the batched enumeration do.
    """
    model = c3bf.make_model("unicycle")
    f = SafetyFilter(model, "c3bf")
    x = np.array([0.0, 0.0, 0.4, 0.0, 0.0])
    pos = model.position(x)
    angles = np.linspace(0.0, 2 * np.pi, 12, endpoint=False) + 0.1
    obs = [Obstacle(pos + 1.2 * np.array([np.cos(a), np.sin(a)]), radius=0.2) for a in angles]
    u, info = f(x, [-0.75, 6.2], obs)
    assert np.allclose(info.b, 0.0) and info.status == "optimal"
    np.testing.assert_allclose(u, [0.0, 0.0], rtol=0, atol=1e-9)
    _, ref = f.call_reference(x, [-0.75, 6.2], obs)
    assert ref.status == "optimal"
