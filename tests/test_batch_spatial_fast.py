"""The session-6 fast paths of the general batched kernel (:func:`c3bf.batch._kernels.filter_rows_general`).

* The compiled reference-point kinematics (:func:`c3bf._numba.single._kinematics` on the constants of
  :func:`c3bf._numba.kinematics.kinematics_vector`) equal every covered model's NumPy ``point`` row by row,
  and the batched filter with them in the kernel answers as with NumPy's ``point`` (u, statuses, terms),
  serial and parallel, with masks; a model the kernel does not know (a subclass) keeps NumPy's ``point``.
* The scalar 3-D pair (:func:`c3bf.batch._kernels.pair_terms3`) equals :func:`c3bf.batch._kernels.pair_terms`
  bit for bit on random pairs: projected (unit and zero axes) or not, at rest (the blended speed term),
  inside and in the boundary band, exact zeros, overflowing magnitudes, m = 3 and 4, with and without B_p.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

pytest.importorskip("numba", reason="the compiled kernels need numba (extra 'fast')")

from numba import njit  # noqa: E402

from c3bf._numba import kinematics  # noqa: E402
from c3bf._numba import single  # noqa: E402
from c3bf.batch import BatchSafetyFilter, obstacle_arrays  # noqa: E402
from c3bf.batch import _kernels as rows  # noqa: E402
from c3bf.batch.filter import _numba_consts  # noqa: E402
from c3bf.bench import _batch_arrays, _cylinder_problems, _problems  # noqa: E402
from c3bf.models import make_model  # noqa: E402
from c3bf.models.quadrotor import Quadrotor  # noqa: E402

COVERED = ("unicycle", "bicycle", "point2d", "point3d", "quadrotor", "bicycle-steer")


@njit(cache=False)
def _kinematics_rows(P, base, X, d, m):
    """single._kinematics over the rows of X: pos, vel, a0 (B, d), BV, BP (B, d, m), has_bp."""
    B = X.shape[0]
    pos, vel, a0 = np.zeros((B, d)), np.zeros((B, d)), np.zeros((B, d))
    BV, BP = np.zeros((B, d, m)), np.zeros((B, d, m))
    hbp = False
    for i in range(B):
        hbp = single._kinematics(P, base, X[i], pos[i], vel[i], a0[i], BV[i], BP[i])
    return pos, vel, a0, BV, BP, hbp


def _states(model, rng, B):
    """Random states of ``model`` (angles over a full turn, rates and speeds of either sign)."""
    X = rng.normal(size=(B, model.n)) * 2.0
    if model.name == "bicycle-steer":  # steering angle within its physical range
        X[:, 4] = rng.uniform(-0.6, 0.6, B)
    return X


@pytest.mark.parametrize("name", COVERED)
def test_compiled_kinematics_equal_model_point(name):
    """p_v, v_v, a_0, B_v (and B_p where the model has one) of the kernel == model.point, row by row."""
    model = make_model(name)
    P = kinematics.kinematics_vector(model)
    assert P is not None
    X = _states(model, np.random.default_rng(7), 300)
    pos, vel, a0, BV, BP, hbp = _kinematics_rows(P, kinematics.BASE, X, model.dim, model.m)
    ref = tuple(model.point(X))
    assert hbp == (ref[4] is not None)
    for got, want in zip((pos, vel, a0, BV, BP), ref):
        if want is None:
            continue
        want = np.asarray(want, dtype=float)
        scale = 1.0 + np.abs(want)
        assert np.all(np.abs(got - want) <= 1e-13 * scale), name


def test_subclass_keeps_numpy_point():
    """A subclass may change point(): no compiled kinematics for it."""

    class Tilted(Quadrotor):
        pass

    assert kinematics.kinematics_vector(Tilted()) is None
    assert kinematics.kinematics_vector(make_model("quadrotor")) is not None


def _run(model_name, barrier, args, parallel, numpy_point, mask=None, projection_axes=None):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        bf = BatchSafetyFilter(make_model(model_name), barrier, backend="numba", parallel=parallel)
    if numpy_point:  # the kernel takes model.point's values, as before this session
        bf._kinematics_vector = (None, kinematics.BASE)
    return bf(*args, mask=mask, projection_axes=projection_axes)


def _assert_same(a, b, tol):
    (ua, ia), (ub, ib) = a, b
    np.testing.assert_array_equal(ia.status, ib.status)
    np.testing.assert_array_equal(ia.modified, ib.modified)
    np.testing.assert_array_equal(ia.flags, ib.flags)
    np.testing.assert_array_equal(ia.active, ib.active)
    for x, y in ((ua, ub), (ia.h, ib.h), (ia.Lf_h, ib.Lf_h), (ia.Lg_h, ib.Lg_h), (ia.residual, ib.residual)):
        fin = np.isfinite(y)
        np.testing.assert_array_equal(fin, np.isfinite(x))
        assert np.all(np.abs(x[fin] - y[fin]) <= tol * (1.0 + np.abs(y[fin])))


@pytest.mark.parametrize("model_name", ("point3d", "quadrotor", "bicycle-steer"))
@pytest.mark.parametrize("parallel", (False, True))
def test_kernel_kinematics_answer_as_numpy_point(model_name, parallel):
    """The batched filter with the kinematics in the kernel == with NumPy's point (u to 1e-12, same statuses)."""
    B = 600
    args = _batch_arrays(_problems(model_name, 6, B, seed=5))
    mask = np.random.default_rng(3).random((B, 6)) < 0.8
    for m in (None, mask):
        fast = _run(model_name, "c3bf", args, parallel, False, mask=m)
        ref = _run(model_name, "c3bf", args, parallel, True, mask=m)
        _assert_same(fast, ref, 1e-12)


def test_kernel_kinematics_on_cylinders():
    """The quadrotor and the projection barrier on cylinders: as with NumPy's point."""
    probs = _cylinder_problems(10, 300, seed=4)
    arrs = [obstacle_arrays(p[2], "c3bf-projection") for p in probs]
    args = (np.stack([p[0] for p in probs]), np.stack([p[1] for p in probs]),
            *(np.stack([a[k] for a in arrs]) for k in ("centers", "velocities", "radii")))
    axes = np.stack([a["projection_axes"] for a in arrs])
    for parallel in (False, True):
        fast = _run("quadrotor", "c3bf-projection", args, parallel, False, projection_axes=axes)
        ref = _run("quadrotor", "c3bf-projection", args, parallel, True, projection_axes=axes)
        _assert_same(fast, ref, 1e-12)


@njit(cache=False)
def _pair3_both(consts, gamma, p, v, r, n, proj, a0, BV, BP, has_bp):
    """(pair_terms3, pair_terms) as two rows: h, L_f h, b, flags, usable, L_g h (m)."""
    m = BV.shape[1]
    out = np.empty((2, 5 + m))
    pp, vp, hp, hv, lg = np.empty(3), np.empty(3), np.empty(3), np.empty(3), np.empty(m)
    hh, lf, bj, fl, ok = rows.pair_terms3(consts, gamma, p[0], p[1], p[2], v[0], v[1], v[2], r, n[0], n[1], n[2],
                                          proj, a0, BV, BP, has_bp, pp, vp, hp, hv, lg)
    out[0, 0], out[0, 1], out[0, 2], out[0, 3], out[0, 4] = hh, lf, bj, float(fl), 1.0 if ok else 0.0
    out[0, 5:] = lg
    hh, lf, bj, fl, ok = rows.pair_terms(rows.C3BF, 0.0, consts, gamma, p, v, r, np.full(3, r), n, proj, a0, BV,
                                         BP, has_bp, pp, vp, hp, hv, lg)
    out[1, 0], out[1, 1], out[1, 2], out[1, 3], out[1, 4] = hh, lf, bj, float(fl), 1.0 if ok else 0.0
    out[1, 5:] = lg
    return out


def _random_pair3(rng, case):
    p = rng.normal(size=3) * 2.0
    v = rng.normal(size=3)
    r = float(rng.uniform(0.1, 1.0))
    if case == 1:  # (nearly) at rest: the blended speed term
        v = v * 10.0 ** rng.uniform(-9, -2)
    elif case == 2:  # inside the obstacle or in the boundary band
        p = p / np.linalg.norm(p) * r * rng.uniform(0.2, 1.02)
    elif case == 3:  # magnitudes beyond MAGNITUDE_MAX or overflowing terms: refused
        p = p * 10.0 ** rng.uniform(140, 200)
    elif case == 4:  # exact zeros (signed zeros of the sums)
        p[int(rng.integers(0, 3))] = 0.0
        v[:] = 0.0 if rng.random() < 0.5 else -0.0 * v
    return p, v, r


def test_pair_terms3_equals_pair_terms_bit_for_bit():
    """Every regime, projected or not, m = 3, 4, with and without B_p: the same numbers, bit for bit."""
    consts = _numba_consts(None)
    rng = np.random.default_rng(12)
    n_pairs = 0
    for m in (3, 4):
        for case in range(5):
            for _ in range(120):
                p, v, r = _random_pair3(rng, case)
                proj = bool(rng.random() < 0.6)
                n = rng.normal(size=3)
                n = np.zeros(3) if rng.random() < 0.2 else n / np.linalg.norm(n)
                if case == 4 and proj:
                    n = np.array([0.0, 0.0, 1.0])  # an axis along a coordinate: exact zeros after projection
                has_bp = bool(rng.random() < 0.5)
                a0 = rng.normal(size=3)
                BV = rng.normal(size=(3, m))
                BP = rng.normal(size=(3, m))
                if rng.random() < 0.2:
                    BV[:, int(rng.integers(0, m))] = 0.0  # an input the pair does not see
                out = _pair3_both(consts, 0.8, p, v, r, n, proj, a0, BV, BP, has_bp)
                np.testing.assert_array_equal(out[0].view(np.int64), out[1].view(np.int64))
                n_pairs += 1
    assert n_pairs == 2 * 5 * 120
