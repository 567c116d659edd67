"""The numpy batch backend covers every model (3D, m = 3 / 4) and projected cylinders, row == SafetyFilter."""

from __future__ import annotations

import importlib.util
import warnings

import numpy as np
import pytest

import c3bf
from c3bf import Obstacle
from c3bf.batch import BatchSafetyFilter, obstacle_arrays
from c3bf.batch import filter as batch_filter
from c3bf.errors import C3BFInputError

CASES = [
    ("point3d", "c3bf"), ("point3d", "hocbf"), ("point3d", "c3bf-projection"),
    ("quadrotor", "c3bf"), ("quadrotor", "ho-sqrt"), ("quadrotor", "c3bf-projection"),
]
# (backend, QP of the numpy backend)
QP = [("numpy", "daqp")] + [("numpy", "compiled"), ("numba", "compiled")] * bool(importlib.util.find_spec("numba"))


def _state(rng, model):
    x = rng.normal(size=model.n) * 0.4
    if model.name == "quadrotor":
        x[6:9] *= 0.5  # moderate attitudes
    return x


def _obstacles(rng, model, pos, N, cylinders):
    obs = []
    for j in range(N):
        c = pos + rng.normal(size=3) * 0.8
        v = rng.normal(size=3) * 0.5
        if cylinders and j % 2 == 0:
            obs.append(Obstacle(c, velocity=v, radius=rng.uniform(0.1, 0.3), axis=rng.normal(size=3),
                                height=rng.uniform(0.5, 3.0)))
        else:
            obs.append(Obstacle(c, velocity=v, radius=rng.uniform(0.1, 0.3)))
    return obs


@pytest.mark.parametrize("qp", QP)
@pytest.mark.parametrize("model_name, barrier", CASES)
def test_every_model_matches_single_filter(model_name, barrier, qp, monkeypatch):
    backend, qp = qp
    if qp == "daqp":  # the fallback without numba: DAQP per row
        monkeypatch.setattr(batch_filter, "_compiled_qp", lambda: None)
    rng = np.random.default_rng(sum(map(ord, model_name + barrier)))
    model = c3bf.make_model(model_name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        bf = BatchSafetyFilter(model, barrier, gamma=1.1, backend=backend)
        single = c3bf.SafetyFilter(model, barrier, gamma=1.1, limits=False)
    assert bf.backend == backend
    seen, modified = set(), 0
    for N, cyl in ((1, False), (4, True), (6, False)):
        B = 40
        X = np.array([_state(rng, model) for _ in range(B)])
        U = rng.uniform(model.u_min, model.u_max, size=(B, model.m)) * 1.2 - 0.1 * model.u_max
        pos = model.point(X).position
        # one obstacle set per row; rows share N, so stack per-row arrays
        rows = [_obstacles(rng, model, pos[i], N, cyl) for i in range(B)]
        arrs = [obstacle_arrays(o, barrier) for o in rows]
        kw = {k: np.stack([a[k] for a in arrs]) for k in arrs[0] if k != "axes"}
        u, info = bf(X, U, **kw)
        assert u.shape == (B, model.m) and np.all(np.isfinite(u))
        modified += int(np.sum(info.modified & (info.status == "optimal")))
        for i in range(B):
            us, si = single(X[i], U[i], rows[i])
            assert info.status[i] == si.status, (N, i)
            np.testing.assert_allclose(u[i], us, rtol=1e-7, atol=1e-7 * (1 + np.abs(us).max()), err_msg=f"N={N} {i}")
            np.testing.assert_allclose(info.h[i], si.h, rtol=1e-10, atol=1e-10)
            np.testing.assert_allclose(info.Lg_h[i], si.Lg_h, rtol=1e-9, atol=1e-9 * (1 + np.abs(si.Lg_h).max()))
            np.testing.assert_allclose(info.Lf_h[i], si.Lf_h, rtol=1e-9, atol=1e-9 * (1 + np.abs(si.Lf_h).max()))
            # obstacle_arrays marks the cylinders seen through their enclosing sphere: the same flags
            assert tuple(info.flag_names(i, j) for j in range(N)) == si.flags
            seen.add(si.status)
    assert "optimal" in seen and modified >= 5, (seen, modified)  # the filter acted on feasible rows


def test_projection_axes_only_for_projecting_barriers():
    model = c3bf.make_model("point3d")
    obs = [Obstacle([1.0, 0.0, 0.0], radius=0.2, axis=[0, 0, 1], height=2.0)]
    arr = obstacle_arrays(obs, "c3bf-projection")
    assert np.allclose(arr["projection_axes"], [[0, 0, 1]]) and arr["radii"][0] == 0.2
    assert "projection_axes" not in obstacle_arrays(obs, "c3bf")
    assert obstacle_arrays(obs, "c3bf")["radii"][0] == pytest.approx(np.hypot(0.2, 1.0))
    bf = BatchSafetyFilter(model, "c3bf")
    with pytest.raises(C3BFInputError, match="does not project cylinders"):
        bf(np.zeros((1, 6)), np.zeros((1, 3)), arr["centers"], radii=arr["radii"], projection_axes=arr["projection_axes"])
    with pytest.raises(C3BFInputError, match=r"u_ref: expected shape \(1, 3\)"):
        bf(np.zeros((1, 6)), np.zeros((1, 2)), arr["centers"], radii=arr["radii"])


NUMBA = importlib.util.find_spec("numba") is not None
FIELDS = ("h", "Lf_h", "Lg_h", "residual", "slack", "r")


@pytest.mark.skipif(not NUMBA, reason="numba not installed")
@pytest.mark.parametrize("model_name, barrier", CASES + [
    ("unicycle", "c3bf"), ("bicycle", "ho-sqrt"), ("bicycle-steer", "c3bf"), ("bicycle-steer", "c3bf-horizon"),
    ("quadrotor", "c3bf-horizon"), ("point3d", "c3bf-horizon"),
])
def test_general_numba_kernel_equals_numpy(model_name, barrier):
    """The compiled kernel for any model (kinematics from model.point) == the numpy backend, row by row."""
    rng = np.random.default_rng(7 + len(model_name + barrier))
    model = c3bf.make_model(model_name)
    if model.dim == 2:  # a subclass: its point() may differ, so it takes the general kernel, not the planar one
        model = type("Sub" + type(model).__name__, (type(model),), {})()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a = BatchSafetyFilter(model, barrier, backend="numpy", fallback="exact")
        b = BatchSafetyFilter(model, barrier, backend="numba", fallback="exact")
    assert b.backend == "numba" and b._planar_kernel is False
    d = model.dim
    for N in (1, 5):
        B = 60
        X = np.array([_state(rng, model) for _ in range(B)])
        U = rng.uniform(model.u_min, model.u_max, size=(B, model.m)) * 1.2 - 0.1 * model.u_max
        pos = model.point(X).position
        C = pos[:, None, :] + rng.normal(size=(B, N, d)) * 0.7
        V = rng.normal(size=(B, N, d)) * 0.6
        R = rng.uniform(0.1, 0.3, size=(B, N))
        M = rng.random((B, N)) < 0.8
        kw = {}
        if d == 3 and barrier not in ("c3bf", "c3bf-horizon"):  # the cone barriers that do not project
            n = rng.normal(size=(B, N, 3))
            n[:, ::2] = 0.0  # every other obstacle not projected
            kw["projection_axes"] = n
        ua, ia = a(X, U, C, V, R, mask=M, **kw)
        ub, ib = b(X, U, C, V, R, mask=M, **kw)
        assert np.array_equal(ia.status, ib.status)
        np.testing.assert_allclose(ub, ua, rtol=1e-9, atol=1e-9 * (1 + np.abs(ua).max()))
        for f in FIELDS:
            x, y = getattr(ia, f), getattr(ib, f)
            np.testing.assert_allclose(y, x, rtol=1e-11, atol=1e-11 * (1 + np.abs(x[np.isfinite(x)]).max()), err_msg=f)
        assert np.array_equal(ia.flags, ib.flags) and np.array_equal(ia.active, ib.active)
        assert np.array_equal(ia.modified, ib.modified)
