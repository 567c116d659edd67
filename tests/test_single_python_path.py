"""The Python side of the compiled single call (``SafetyFilter.__call__`` -> ``_CompiledPath``).

The call copies each obstacle's packed row (``Obstacle._row`` / ``_prow``, see c3bf.geometry) into the
kernel's block, takes float64 ``x`` / ``u_ref`` as they are when 1-D and C-ordered, and fills the info's
fields from a per-code template.  These tests check that none of it changes an answer: an obstacle whose
attribute was assigned is seen anew by the next call, cached and freshly built rows give the same step,
the template info equals what ``_CompiledPath.finish`` builds, and input the kernel cannot take still
defers to the checking paths (same errors, warnings and flags).
"""

from __future__ import annotations

import copy
import pickle
import warnings

import numpy as np
import pytest

import c3bf
from c3bf import Obstacle, SafetyFilter
from c3bf.errors import C3BFInputError

pytest.importorskip("numba")


def _same(a, b):
    """Two ``(u, info)`` of the same step: u bit for bit, every reported field equal."""
    (ua, ia), (ub, ib) = a, b
    assert ua.tobytes() == ub.tobytes()
    for name in ("status", "modified", "solver", "m", "d", "limits_active", "flags", "tie_break"):
        assert getattr(ia, name) == getattr(ib, name), name
    for name in ("h", "Lf_h", "Lg_h", "b", "residual", "active", "slack"):
        assert getattr(ia, name).tobytes() == getattr(ib, name).tobytes(), name
    assert ia.terms == ib.terms and ia.constraint_residuals == ib.constraint_residuals


def _rebuilt(ob):
    """The same obstacle built anew from its attributes (fresh packed rows)."""
    kw = {"velocity": ob.velocity.tolist()}
    if ob.kind == "cylinder":
        kw.update(radius=ob.radius, axis=ob.axis.tolist(), height=ob.height)
    elif ob.kind in ("circle", "sphere"):
        kw.update(radius=ob.radius)
    else:
        kw.update(axes=ob.axes.tolist())
    new = Obstacle(ob.center.tolist(), **kw)
    if ob.kind == "cylinder":
        new.axis = ob.axis  # the stored unit axis exactly (normalising it again may move an ulp); rows rebuilt
    return new


def _scene(rng, d, n, near, cylinders=False):
    obs = []
    for k in range(n):
        c, v = near + rng.normal(size=d) * 0.8, rng.normal(size=d) * 0.5
        if cylinders and k % 3 == 0:
            obs.append(Obstacle(c, velocity=v, radius=0.2, axis=rng.normal(size=3), height=5.0))
        elif k % 2:
            obs.append(Obstacle(c, velocity=v, axes=rng.uniform(0.1, 0.5, size=d)))
        else:
            obs.append(Obstacle(c, velocity=v, radius=rng.uniform(0.1, 0.5)))
    return obs


def _agrees_with_reference(u, info, u_ref, ur, ir):
    """A compiled step against the vectorised reference's: u, status, modified, solver, flags, limits."""
    np.testing.assert_allclose(u, ur, rtol=1e-9, atol=1e-9)
    assert info.status == ir.status and info.flags == ir.flags and info.limits_active == ir.limits_active
    assert info.modified == ir.modified == bool(np.any(u != u_ref))
    assert info.solver == ir.solver or (info.solver, ir.solver) == ("active_set", "daqp")
    assert (info.m, info.d) == (ir.m, ir.d) and info.tie_break is False


CASES = [("unicycle", "c3bf", False), ("unicycle", "ellipse", False), ("point3d", "c3bf", False),
         ("quadrotor", "c3bf-projection", True), ("bicycle", "hocbf", False)]


@pytest.mark.parametrize("model_name,barrier,cylinders", CASES)
def test_cached_rows_give_the_step_of_fresh_obstacles(model_name, barrier, cylinders):
    """Obstacles used before (cached rows), moved by at() and built anew: the same step, bit for bit,
    as the vectorised reference; with limits on and off."""
    model = c3bf.make_model(model_name)
    rng = np.random.default_rng(7)
    for limits in (False, True):
        f = SafetyFilter(model, barrier, limits=limits)
        assert f._compiled is not None
        statuses = set()
        for k in range(30):
            x = rng.normal(size=model.n) * 0.5
            if model_name == "quadrotor":
                x[6:9] *= 0.5
            u_ref = rng.uniform(np.maximum(model.u_min, -3), np.minimum(model.u_max, 3))
            obs = _scene(rng, model.dim, int(rng.integers(0, 7)), model.position(x), cylinders)
            first = f(x, u_ref, obs)
            statuses.add(first[1].status)
            _same(first, f(x, u_ref, obs))  # the rows cached by the first call
            _same(first, f(x, u_ref, [_rebuilt(ob) for ob in obs]))
            _same(first, f(x, u_ref, [ob.at(0.0) for ob in obs]))
            t = float(rng.uniform(-1, 1))
            moved = [ob.at(t) for ob in obs]
            _same(f(x, u_ref, moved), f(x, u_ref, [_rebuilt(ob) for ob in moved]))
            u, info = f(x, u_ref, obs)
            ur, ir = f.call_reference(x, u_ref, obs)
            _agrees_with_reference(u, info, u_ref, ur, ir)
        assert "optimal" in statuses


def test_an_assigned_attribute_is_seen_by_the_next_call():
    model = c3bf.make_model("unicycle")
    f = SafetyFilter(model, "c3bf", limits=False)
    x, u_ref = np.array([0.0, 0.0, 0.0, 0.5, 0.0]), np.array([0.5, 0.0])
    ob = Obstacle([1.5, 0.0], radius=0.3)
    before = f(x, u_ref, [ob])
    assert before[1].modified and ob._row is not None  # the filter acted; the row is cached
    for name, value in (("center", np.array([1.5, 1.5])), ("velocity", np.array([-0.5, 0.0])), ("radius", 0.6),
                        ("center", np.array([0.0, -2.0]))):
        setattr(ob, name, value)
        got = f(x, u_ref, [ob])
        expected = f(x, u_ref, [Obstacle(np.asarray(ob.center, dtype=float), velocity=ob.velocity,
                                         radius=ob.radius)])
        _same(got, expected)
        ref = f.call_reference(x, u_ref, [ob])
        np.testing.assert_allclose(got[0], ref[0], rtol=1e-9, atol=1e-12)
        assert got[1].h.tolist() != before[1].h.tolist()
    # an assigned non-finite centre is refused by the checks, as before
    ob.center = np.array([np.nan, 0.0])
    with pytest.raises(C3BFInputError):
        f(x, u_ref, [ob])


def test_projection_axis_assignment_and_cylinders_of_the_plain_barrier():
    model = c3bf.make_model("quadrotor")
    x = np.zeros(model.n)
    x[2], x[3] = 1.0, 0.8
    u_ref = np.full(4, model.hover_thrust)
    proj = SafetyFilter(model, "c3bf-projection", limits=False)
    cyl = Obstacle([1.2, 0.1, 1.0], radius=0.2, axis=[0, 0, 1], height=4.0)
    first = proj(x, u_ref, [cyl])
    cyl.axis = np.array([0.0, 1.0, 0.0])  # as given (not normalised again), like any assignment
    second = proj(x, u_ref, [cyl])
    ref = proj.call_reference(x, u_ref, [cyl])
    np.testing.assert_allclose(second[0], ref[0], rtol=1e-9, atol=1e-12)
    assert second[1].h.tolist() != first[1].h.tolist()
    # the plain barrier sees a cylinder through its enclosing sphere on the float path: warns, flags
    plain = SafetyFilter(model, "c3bf", limits=False)
    with pytest.warns(UserWarning, match="enclosing"):
        u, info = plain(x, u_ref, [Obstacle([1.2, 0.1, 1.0], radius=0.2, axis=[0, 0, 1], height=4.0)])
    assert "enclosed" in info.flags[0]


def test_pickled_and_copied_obstacles_filter_the_same():
    model = c3bf.make_model("point3d")
    f = SafetyFilter(model, "c3bf-projection", limits=False)
    rng = np.random.default_rng(3)
    x = rng.normal(size=model.n) * 0.3
    obs = _scene(rng, 3, 6, model.position(x), cylinders=True)
    u_ref = np.array([1.0, 0.5, 0.0])
    first = f(x, u_ref, obs)
    for twins in (pickle.loads(pickle.dumps(obs)), copy.copy(obs), copy.deepcopy(obs),
                  [copy.copy(ob) for ob in obs]):
        _same(first, f(x, u_ref, twins))


def test_the_info_template_equals_finish():
    """The hot path's info (a per-code template) has the fields, in order, that finish() builds, and
    they agree with the reference path's (status, modified, solver, limits_active)."""
    for model_name, limits in (("unicycle", False), ("unicycle", True), ("quadrotor", True)):
        model = c3bf.make_model(model_name)
        f = SafetyFilter(model, "c3bf", limits=limits)
        cp = f._compiled
        rng = np.random.default_rng(5)
        codes = set()
        for _ in range(60):
            x = rng.normal(size=model.n) * 0.5
            if model_name == "quadrotor":
                x[6:9] *= 0.3
            u_ref = rng.uniform(np.maximum(model.u_min, -3), np.minimum(model.u_max, 3))
            obs = _scene(rng, model.dim, int(rng.integers(0, 6)), model.position(x))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                u, info = f(x, u_ref, obs)
            if type(info).__name__ != "_CompiledInfo":
                continue
            N = len(obs)
            u2, T2 = np.empty(cp.m), np.empty((N, cp.tcols))
            code = cp.run(cp.P, x, u_ref, cp.blocks[N][0], u2, T2, cp.WS, cp.IWS)
            codes.add(code)
            ref = cp.finish(x, u_ref, u2, T2, code, 0.0)[1]
            got, want = dict(vars(info)), dict(vars(ref))
            assert list(got) == list(want)
            for key in ("solve_time_s", "_T"):
                got.pop(key), want.pop(key)
            assert got == want
            assert info._T.tobytes() == T2.tobytes() and u.tobytes() == u2.tobytes()
            assert info.limits_active == ref.limits_active and info.terms == ref.terms
            assert info.solve_time_s > 0.0
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                ur, ir = f.call_reference(x, u_ref, obs)
            _agrees_with_reference(u, info, u_ref, ur, ir)
            assert pickle.loads(pickle.dumps(info)) == info
        assert len(codes) >= 2


def test_inputs_the_kernel_takes_as_they_are_and_the_rest():
    """float64 1-D C-ordered x and u_ref go to the kernel as they are; a strided view, float32, lists and
    wrong shapes are converted or refused as before, without compiling another kernel specialisation."""
    from c3bf._numba import single as kernel

    model = c3bf.make_model("unicycle")
    f = SafetyFilter(model, "c3bf", limits=False)
    x, u_ref = np.array([0.0, 0.0, 0.1, 0.5, 0.0]), np.array([0.5, 0.1])
    obs = [Obstacle([1.2, 0.1], radius=0.3)]
    base = f(x, u_ref, obs)
    signatures = len(kernel.filter_one.signatures)
    X = np.zeros((5, 2))
    X[:, 0] = x
    U = np.zeros((2, 3))
    U[:, 0] = u_ref
    for xi, ui in ((X[:, 0], u_ref), (x, U[:, 0]), (x.tolist(), tuple(u_ref)), (x.astype(np.float32), u_ref)):
        got = f(xi, ui, obs)
        if xi.dtype == np.float32 if isinstance(xi, np.ndarray) else False:
            np.testing.assert_allclose(got[0], base[0], rtol=1e-6, atol=1e-6)
        else:
            _same(base, got)
    assert len(kernel.filter_one.signatures) == signatures  # no new specialisation (a strided layout)
    for bad_x, msg in ((np.zeros(4), r"expected shape \(5,\)"), (np.zeros((1, 5)), "shape"),
                       (np.zeros(()), "shape"), ([0, 0, np.nan, 0, 0], "finite")):
        with pytest.raises(C3BFInputError, match=msg):
            f(bad_x, u_ref, obs)
    with pytest.raises(C3BFInputError, match="obstacle 1: expected a c3bf.Obstacle"):
        f(x, u_ref, [obs[0], "rock"])
    with pytest.raises(C3BFInputError, match="3D"):
        f(x, u_ref, [Obstacle([1, 0, 0], radius=0.2)])
    with pytest.raises(C3BFInputError, match="3D"):
        f(x, u_ref, [obs[0], Obstacle([1, 0, 0], radius=0.2)])


def test_an_obstacle_subclass_is_not_cached():
    class Drifting(Obstacle):
        __slots__ = ()

    model = c3bf.make_model("unicycle")
    f = SafetyFilter(model, "c3bf", limits=False)
    x, u_ref = np.array([0.0, 0.0, 0.0, 0.5, 0.0]), np.array([0.5, 0.0])
    sub = Drifting([1.5, 0.1], radius=0.3)
    assert sub._row is None
    _same(f(x, u_ref, [Obstacle([1.5, 0.1], radius=0.3)]), f(x, u_ref, [sub]))
    assert sub._row is None and sub.at(1.0)._row is None
