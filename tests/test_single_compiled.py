"""The compiled single call (c3bf._numba.single behind SafetyFilter.__call__) gives the reference answers.

For every model the kernels cover and every built-in barrier, random problems (obstacles near the
vehicle, moving, ellipses/ellipsoids and projected cylinders, some infeasible) are filtered by
``SafetyFilter.__call__`` (compiled) and by ``call_reference`` (vectorised NumPy lie_batch, the
truth): u, status, h, Lf_h, Lg_h, b, residuals and flags must agree.  The compiled closed form must
equal ``c3bf.qp.closed_form`` bit for bit.  Without numba the filter still works.
"""

from __future__ import annotations

import sys
import warnings
import zlib

import numpy as np
import pytest

import c3bf
from c3bf import Obstacle, SafetyFilter
from c3bf.filter import single
from c3bf.qp import closed_form

pytest.importorskip("numba")

MODELS = ("unicycle", "bicycle", "bicycle-exact", "bicycle-steer", "point2d", "point3d", "quadrotor")
BARRIERS = ("c3bf", "c3bf-projection", "hocbf", "ho-sqrt", "ellipse")


def _obstacles(rng, d, n, near):
    obs = []
    for _ in range(n):
        c = near + rng.normal(size=d) * 0.8
        v = rng.normal(size=d) * 0.5
        kind = int(rng.integers(0, 3))
        if kind == 0:
            obs.append(Obstacle(c, velocity=v, radius=rng.uniform(0.05, 0.5)))
        elif kind == 1:
            obs.append(Obstacle(c, velocity=v, axes=rng.uniform(0.05, 0.5, size=d)))
        elif d == 3:  # long cylinders (projected by c3bf-projection, enclosed by a sphere otherwise)
            obs.append(Obstacle(c, velocity=v, radius=rng.uniform(0.05, 0.3), axis=rng.normal(size=3),
                                height=rng.uniform(0.5, 10.0)))
        else:
            obs.append(Obstacle(c, radius=rng.uniform(0.05, 0.5)))
    return obs


def _problem(rng, model):
    x = rng.normal(size=model.n) * 0.5
    if model.name == "quadrotor":
        x[6:9] *= 0.5
    lo, hi = model.u_min, model.u_max
    lo = np.where(np.isfinite(lo), lo, -3.0)
    hi = np.where(np.isfinite(hi), hi, 3.0)
    obs = _obstacles(rng, model.dim, int(rng.integers(0, 9)), model.position(x))
    return x, rng.uniform(lo, hi), obs


def _filter(model, barrier, **kw):
    if barrier == "c3bf-projection" and model.dim == 2:
        pytest.skip("c3bf-projection is refused on planar models (test_unrepresentable.py)")
    kw.setdefault("limits", False)  # the kernel covers the paper's QP; with state limits the float path runs
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # relative-degree and enclosed-cylinder warnings
        return SafetyFilter(model, barrier, **kw)


def _assert_same(i1, i2, u1, u2):
    assert i1.status == i2.status
    assert i1.flags == i2.flags
    for name in ("h", "Lf_h", "Lg_h", "b"):
        np.testing.assert_allclose(getattr(i1, name), getattr(i2, name), rtol=1e-9, atol=1e-9, err_msg=name)
    scale = 1.0 + float(np.max(np.abs(u2)))
    np.testing.assert_allclose(u1, u2, rtol=0, atol=1e-6 * scale)
    np.testing.assert_allclose(i1.residual, i2.residual, rtol=1e-6, atol=1e-6 * scale)
    np.testing.assert_allclose(i1.lie.dh_dp, i2.lie.dh_dp, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(i1.lie.dh_dv, i2.lie.dh_dv, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(i1.lie.p, i2.lie.p, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(i1.lie.r, i2.lie.r, rtol=1e-12, atol=1e-12)
    assert i1.modified == i2.modified


@pytest.mark.parametrize("barrier", BARRIERS)
@pytest.mark.parametrize("model_name", MODELS)
def test_compiled_single_call_equals_reference(model_name, barrier):
    rng = np.random.default_rng(zlib.crc32(f"single/{model_name}/{barrier}".encode()))
    model = c3bf.make_model(model_name)
    f = _filter(model, barrier, weights=rng.uniform(0.5, 2.0, model.m))
    assert f._compiled is not None
    calls = []
    run = f._compiled.run
    f._compiled.run = lambda *a: calls.append(1) or run(*a)
    statuses = set()
    expected = 0
    for _ in range(40):
        x, u_ref, obs = _problem(rng, model)
        # a cylinder the barrier encloses in a sphere goes to the float path (it flags 'enclosed' and warns)
        expected += not any(o.kind == "cylinder" and not f.barrier.projects(o) for o in obs)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            u1, i1 = f(x, u_ref, obs)
            u2, i2 = f.call_reference(x, u_ref, obs)
        _assert_same(i1, i2, u1, u2)
        statuses.add(i1.status)
    assert len(calls) == expected > 0  # every other call went through the kernel
    assert "optimal" in statuses


@pytest.mark.parametrize("model_name", ("unicycle", "quadrotor"))
def test_infeasible_and_projected_cylinders_equal_reference(model_name):
    """Tight boxes make many steps infeasible (handed back to the QP stage) and one-obstacle steps take
    the compiled closed form's infeasible answer; both as the reference."""
    rng = np.random.default_rng(zlib.crc32(f"single-infeasible/{model_name}".encode()))
    model = c3bf.make_model(model_name)
    mid = 0.5 * (np.where(np.isfinite(model.u_min), model.u_min, -1.0) + np.where(np.isfinite(model.u_max),
                                                                                  model.u_max, 1.0))
    f = _filter(model, "c3bf-projection", u_min=mid - 0.05, u_max=mid + 0.05)
    solvers = set()
    for k in range(120):
        x = rng.normal(size=model.n) * 0.3
        x[3] = 1.5 if model_name == "unicycle" else x[3]
        n_obs = 1 if k % 2 else int(rng.integers(2, 8))
        obs = _obstacles(rng, model.dim, n_obs, model.position(x))
        u1, i1 = f(x, mid, obs)
        u2, i2 = f.call_reference(x, mid, obs)
        _assert_same(i1, i2, u1, u2)
        solvers.add((i1.status, i1.solver))
    if model_name == "unicycle":  # one cylinder rarely makes the quadrotor's box infeasible
        assert ("infeasible", "closed_form") in solvers
    assert ("infeasible", "active_set") in solvers  # the compiled exact least violation
    assert ("optimal", "closed_form") in solvers


def test_compiled_closed_form_equals_python_closed_form():
    from c3bf._numba.single import INFEASIBLE, OPTIMAL, closed_form_into

    rng = np.random.default_rng(7)
    seen = set()
    for k in range(400):
        m = int(rng.integers(1, 5))
        w = rng.uniform(0.2, 3.0, m)
        ur = rng.normal(size=m)
        a = rng.normal(size=m) * (rng.random(m) > 0.2)
        b = float(rng.normal() * 2)
        lo = -rng.uniform(0.1, 1.0, m)
        hi = rng.uniform(0.1, 1.0, m)
        if k % 5 == 0:
            hi[0] = np.inf
        u_py, st_py = closed_form(w.tolist(), ur.tolist(), a.tolist(), b, lo.tolist(), hi.tolist())
        u = np.empty(m)
        code = closed_form_into(w, ur, a, b, lo, hi, u, np.empty(2 * m))
        assert {OPTIMAL: "optimal", INFEASIBLE: "infeasible"}[code] == st_py
        assert u.tolist() == list(u_py)
        seen.add(st_py)
    assert seen == {"optimal", "infeasible"}


def test_slack_and_full_weight_equal_reference():
    rng = np.random.default_rng(3)
    model = c3bf.make_model("unicycle")
    A = rng.normal(size=(2, 2))
    for kw in (dict(slack_penalty=50.0), dict(weights=A @ A.T + np.eye(2))):
        f = _filter(model, "c3bf", **kw)
        for _ in range(30):
            x, u_ref, obs = _problem(rng, model)
            u1, i1 = f(x, u_ref, obs)
            u2, i2 = f.call_reference(x, u_ref, obs)
            _assert_same(i1, i2, u1, u2)


def test_lazy_info_reads_a_copy_of_the_buffer():
    model = c3bf.make_model("unicycle")
    f = _filter(model, "c3bf")
    obs = [Obstacle([1.0, 0.1], velocity=[-0.3, 0.0], radius=0.25)]
    _, i1 = f(np.array([0, 0, 0, 0.5, 0.0]), np.array([0.5, 0.0]), obs)
    h1 = i1.h.copy()
    f(np.array([0.5, 0, 0, 0.9, 0.0]), np.array([0.5, 0.0]), obs)  # overwrites the kernel's buffer
    np.testing.assert_array_equal(i1.h, h1)
    assert i1.terms[0].h == h1[0] and i1.min_h == h1[0]
    _, i2 = f.call_reference(np.array([0, 0, 0, 0.5, 0.0]), np.array([0.5, 0.0]), obs)
    assert i1.terms == i2.terms and i1.constraint_residuals == i2.constraint_residuals


def test_without_numba_the_filter_still_works(monkeypatch):
    model = c3bf.make_model("unicycle")
    rng = np.random.default_rng(11)
    probs = [_problem(rng, model) for _ in range(20)]
    with_kernel = _filter(model, "c3bf")
    monkeypatch.setattr(single, "USE_COMPILED", False)
    off = _filter(model, "c3bf")
    assert with_kernel._compiled is not None and off._compiled is None
    monkeypatch.setattr(single, "USE_COMPILED", True)
    monkeypatch.setitem(sys.modules, "numba", None)  # import numba raises ImportError
    no_numba = _filter(model, "c3bf")
    assert no_numba._compiled is None and no_numba._fast is not None
    for x, u_ref, obs in probs:
        u0, i0 = with_kernel(x, u_ref, obs)
        for f in (off, no_numba):
            u, i = f(x, u_ref, obs)
            _assert_same(i, i0, u, u0)


def test_the_workspace_holds_the_largest_call_and_a_short_one_defers():
    """The kernel carves every scratch array from one workspace sized for MAX_OBSTACLES: a call with that
    many obstacles (many infeasible rows: the least-violation stage uses the most) equals the reference,
    and a workspace too small for the call makes the kernel defer instead of writing past it."""
    from c3bf._checks import MAX_OBSTACLES
    from c3bf._numba import single as kernel

    model = c3bf.make_model("quadrotor")
    f = _filter(model, "c3bf-projection")
    rng = np.random.default_rng(5)
    x = np.zeros(model.n)
    x[2], x[3] = 1.0, 0.8
    obs = _obstacles(rng, 3, MAX_OBSTACLES, model.position(x))
    u_ref = np.full(4, model.hover_thrust)
    calls = []
    run = f._compiled.run
    f._compiled.run = lambda *a: calls.append(a[3].shape[0]) or run(*a)
    u1, i1 = f(x, u_ref, obs)
    u2, i2 = f.call_reference(x, u_ref, obs)
    assert calls == [MAX_OBSTACLES]
    _assert_same(i1, i2, u1, u2)
    c = f._compiled
    obs4 = np.array([c._row(ob) for ob in obs[:4]])
    nf, ni = kernel.workspace_sizes(c.m, c.d, 4)
    T = np.empty((4, c.tcols))
    for WS, IWS in ((np.zeros(nf - 1), np.zeros(ni, np.int64)), (np.zeros(nf), np.zeros(ni - 1, np.int64))):
        assert kernel.filter_one(c.P, x, u_ref, obs4, np.empty(4), T, WS, IWS) == kernel.DEFER
    assert kernel.filter_one(c.P, x, u_ref, obs4, np.empty(4), T, np.zeros(nf), np.zeros(ni, np.int64)) != kernel.DEFER


def test_arrays_with_bad_values_raise_after_the_kernel_defers():
    """filter_arrays hands float64 arrays of the right shapes to the kernel unchecked; the kernel's own checks
    (radii and semi-axes > 0, finite values and projection axes) defer, and the validating path raises."""
    from c3bf.errors import C3BFInputError

    ell = _filter(c3bf.make_model("point2d"), "ellipse")
    x, u = np.array([0.0, 0.0, 0.1, 0.0]), np.array([0.5, 0.0])
    C = np.array([[1.0, 0.2]])
    good = ell.filter_arrays(x, u, C, radii=np.array([0.3]), axes=np.array([[0.3, 0.2]]))
    assert good[1].status == "optimal"
    for axes in ([[0.3, 0.0]], [[0.3, -1.0]], [[np.nan, 0.2]]):
        with pytest.raises(C3BFInputError, match="axes"):
            ell.filter_arrays(x, u, C, radii=np.array([0.3]), axes=np.array(axes))
    proj = _filter(c3bf.make_model("quadrotor"), "c3bf-projection")
    xq = np.zeros(12)
    uq = np.full(4, proj.model.hover_thrust)
    with pytest.raises(C3BFInputError, match="projection_axes"):
        proj.filter_arrays(xq, uq, np.array([[1.0, 0.0, 0.0]]), radii=np.array([0.2]),
                           projection_axes=np.array([[0.0, np.inf, 1.0]]))
    a = proj.filter_arrays(xq, uq, np.array([[1.0, 0.0, 0.0]]), radii=np.array([0.2]),
                           projection_axes=np.array([[0.0, 0.0, 2.0]]))  # normalised in the kernel
    b = proj(xq, uq, [Obstacle([1.0, 0.0, 0.0], radius=0.2, axis=[0.0, 0.0, 1.0])])
    np.testing.assert_array_equal(a[0], b[0])
    assert a[1].terms == b[1].terms
