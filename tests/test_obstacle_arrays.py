"""SafetyFilter.filter_arrays: obstacles as arrays give the same answer as the same obstacles as objects."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import c3bf
from c3bf import Obstacle, SafetyFilter
from c3bf.batch import obstacle_arrays
from c3bf.errors import C3BFInputError
from c3bf.filter import single

CASES = [("unicycle", "c3bf"), ("unicycle", "ellipse"), ("bicycle", "hocbf"), ("point2d", "c3bf"),
         ("bicycle-steer", "c3bf"), ("point3d", "c3bf"), ("point3d", "c3bf-projection"), ("quadrotor", "c3bf"),
         ("quadrotor", "c3bf-projection")]


def _obstacles(rng, d, k, near):
    obs = []
    for _ in range(k):
        c = near + rng.normal(size=d) * 0.8
        v = rng.normal(size=d) * 0.5
        kind = int(rng.integers(0, 3))
        if kind == 0:
            obs.append(Obstacle(c, velocity=v, radius=rng.uniform(0.05, 0.5)))
        elif kind == 1:
            obs.append(Obstacle(c, velocity=v, axes=rng.uniform(0.05, 0.5, size=d)))
        elif d == 3:
            obs.append(Obstacle(c, velocity=v, radius=rng.uniform(0.05, 0.3), axis=rng.normal(size=3),
                                height=rng.uniform(0.5, 10.0)))
        else:
            obs.append(Obstacle(c, radius=rng.uniform(0.05, 0.5)))
    return obs


def _filter(model, barrier):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return SafetyFilter(model, barrier)


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("model_name, barrier", CASES)
def test_arrays_equal_objects(model_name, barrier, compiled, monkeypatch):
    monkeypatch.setattr(single, "USE_COMPILED", compiled)
    model = c3bf.make_model(model_name)
    filt = _filter(model, barrier)
    rng = np.random.default_rng(17)
    lo = np.where(np.isfinite(model.u_min), model.u_min, -3.0)
    hi = np.where(np.isfinite(model.u_max), model.u_max, 3.0)
    statuses = set()
    for _ in range(25):
        x = rng.normal(size=model.n) * 0.5
        if model.name == "quadrotor":
            x[6:9] *= 0.5
        ur = rng.uniform(lo, hi)
        obs = _obstacles(rng, model.dim, int(rng.integers(0, 7)), model.position(x))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            u1, i1 = filt(x, ur, obs)
        arrays = obstacle_arrays(obs, filt.barrier) if obs else {"centers": np.zeros((0, model.dim)),
                                                                  "radii": np.zeros(0)}
        u2, i2 = filt.filter_arrays(x, ur, **arrays)
        assert i2.status == i1.status
        assert i2.modified == i1.modified
        assert i2.flags == i1.flags
        assert i2.limits_active == i1.limits_active
        scale = 1.0 + float(np.max(np.abs(u1)))
        np.testing.assert_allclose(u2, u1, rtol=0, atol=1e-9 * scale)
        for name in ("h", "Lf_h", "Lg_h", "b", "residual"):
            np.testing.assert_allclose(getattr(i2, name), getattr(i1, name), rtol=1e-9, atol=1e-9, err_msg=name)
        statuses.add(i1.status)
    assert "optimal" in statuses


def test_the_array_call_takes_the_compiled_kernel():
    pytest.importorskip("numba", reason="the compiled single call needs numba")
    filt = SafetyFilter(c3bf.make_model("unicycle"))
    u, info = filt.filter_arrays(np.array([0.0, 0.0, 0.0, 0.2, 0.0]), np.array([1.0, 0.0]),
                                 np.array([[1.5, 0.1]]), np.array([[-0.5, 0.0]]), np.array([0.3]))
    assert type(info).__name__ == "_CompiledInfo" and info.status == "optimal" and info.modified


@pytest.mark.parametrize("kw, match", [
    (dict(centers=np.zeros((1, 3)), radii=np.ones(1)), r"centers: expected shape \(N, 2\)"),
    (dict(centers=np.zeros((2, 2)), radii=np.ones(3)), r"radii: expected shape \(2,\)"),
    (dict(centers=np.zeros((1, 2)), radii=np.zeros(1)), "radii and axes > 0"),
    (dict(centers=np.zeros((1, 2)), radii=np.array([np.nan])), "radii and axes > 0"),
    (dict(centers=np.zeros((2, 2)), radii=np.array([0.3, np.nan])), "radii: expected finite"),
    (dict(centers=np.array([[np.inf, 0.0]]), radii=np.ones(1)), "centers: expected finite"),
    (dict(centers=np.zeros((1, 2)), velocities=np.zeros((2, 2)), radii=np.ones(1)), r"velocities: expected shape"),
    (dict(centers=[[True, 0.0]], radii=[1.0]), "centers"),
    (dict(centers=np.zeros((1, 2))), "expected radii"),
    (dict(centers=np.zeros((1, 2)), radii=np.ones(1), projection_axes=np.ones((1, 2))), "does not project"),
    (dict(centers=np.zeros((1, 2)), radii=np.ones(1), enclosed=[1]), "enclosed: expected a bool array"),
])
def test_bad_arrays_raise_one_line_errors(kw, match):
    filt = SafetyFilter(c3bf.make_model("unicycle"))
    with pytest.raises(C3BFInputError, match=match):
        filt.filter_arrays(np.array([3.0, 0.0, 0.0, 0.2, 0.0]), np.array([1.0, 0.0]), **kw)
