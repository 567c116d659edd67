"""Obstacle masks of BatchSafetyFilter (interface D): a masked entry is padding that changes nothing."""

from __future__ import annotations

import importlib.util
import warnings

import numpy as np
import pytest

import c3bf
from c3bf.batch import BatchSafetyFilter
from c3bf.errors import C3BFInputError

BACKENDS = ["numpy"] + (["numba"] if importlib.util.find_spec("numba") else [])
PER_ROW = ("h", "Lf_h", "Lg_h", "residual", "active", "slack", "flags", "r")


def _filter(model_name, backend, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return BatchSafetyFilter(c3bf.make_model(model_name), "c3bf", backend=backend, **kw)


def _padded_batch(rng, bf, B, N):
    """Random rows and a random mask; masked entries hold padding of every kind.

    Padding: at the robot's point, far away but driving straight at the robot (a "far obstacle"
    with h < 0), NaN, or zero radius.  Row blocks with exactly one present obstacle and rows with
    none are included (the closed-form fallback and the no-obstacle path).
    """
    model = bf.model
    X = rng.normal(size=(B, model.n)) * 0.5
    U = rng.uniform(model.u_min, model.u_max, size=(B, 2)) * 1.2
    pos = np.array([model.point(x).position for x in X])
    C = rng.normal(size=(B, N, 2)) * 0.8 + pos[:, None, :]
    V = rng.normal(size=(B, N, 2)) * 0.3
    R = rng.uniform(0.1, 0.4, size=(B, N))
    M = rng.random((B, N)) < 0.6
    q = B // 6
    M[:q] = False
    one = rng.integers(0, N, q)
    M[np.arange(q), one] = True  # exactly one present, half of them close and rushing at the robot
    C[np.arange(0, q, 2), one[::2]] = pos[: q : 2] + [0.4, 0.0]
    V[np.arange(0, q, 2), one[::2]] = [-6.0, 0.0]
    M[q : q + 4] = False  # none present
    kind = rng.integers(0, 4, size=(B, N))
    absent = ~M
    at_robot = absent & (kind == 0)
    C[at_robot] = np.broadcast_to(pos[:, None, :], C.shape)[at_robot]
    far = absent & (kind == 1)
    far_c = pos[:, None, :] + np.array([50.0, 0.0])
    C[far] = np.broadcast_to(far_c, C.shape)[far]
    V[far] = [-30.0, 0.0]  # heading at the robot: h < 0 although far
    C[absent & (kind == 2)] = np.nan
    R[absent & (kind == 3)] = 0.0
    return X, U, C, V, R, M


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("model_name", ["unicycle", "bicycle"])
def test_masked_rows_equal_rows_without_the_entries(backend, model_name):
    rng = np.random.default_rng(31 + len(model_name))
    seen = set()
    for kw in ({}, {"weights": [[2.0, 0.4], [0.4, 1.0]]}):
        bf = _filter(model_name, backend, gamma=1.3, **kw)
        X, U, C, V, R, M = _padded_batch(rng, bf, 90, 5)
        u, info = bf(X, U, C, V, R, mask=M)
        assert np.all(np.isfinite(u))
        for i in range(X.shape[0]):
            keep = M[i]
            ui, ii = bf(X[i : i + 1], U[i : i + 1], C[i : i + 1, keep], V[i : i + 1, keep], R[i : i + 1, keep])
            assert np.array_equal(u[i], ui[0]), (i, u[i], ui[0])  # bit for bit
            assert info.status[i] == ii.status[0], i
            assert info.modified[i] == ii.modified[0]
            for f in PER_ROW:
                assert np.array_equal(getattr(info, f)[i][keep], getattr(ii, f)[0]), (i, f)
            seen.add((ii.status[0], int(keep.sum()) if keep.sum() < 2 else 2))
        absent = ~M
        assert np.all(info.h[absent] == np.inf)
        for f in ("Lf_h", "residual", "slack", "r"):
            assert np.all(getattr(info, f)[absent] == 0.0), f
        assert np.all(info.Lg_h[absent] == 0.0)
        assert not info.active[absent].any() and np.all(info.flags[absent] == 0)
    # the interesting rows were there: infeasible with one and with several present obstacles, none present
    assert {("infeasible", 1), ("infeasible", 2), ("optimal", 0), ("optimal", 2)} <= seen, seen


@pytest.mark.parametrize("backend", BACKENDS)
def test_shared_mask_and_bad_masks(backend):
    bf = _filter("unicycle", backend)
    rng = np.random.default_rng(3)
    X, U, C, V, R, _M = _padded_batch(rng, bf, 12, 3)
    C = rng.normal(size=(12, 3, 2)) + X[:, None, :2]
    R = np.full((12, 3), 0.3)
    C[:, 1] = np.nan  # padding in column 1 of every row
    shared = np.array([True, False, True])
    u, info = bf(X, U, C, V, R, mask=shared)
    u2, info2 = bf(X, U, C[:, [0, 2]], V[:, [0, 2]], R[:, [0, 2]])
    assert np.array_equal(u, u2) and np.array_equal(info.status, info2.status)
    assert np.all(info.h[:, 1] == np.inf)
    u3, _ = bf(X, U, C[:, [0, 2]], V[:, [0, 2]], R[:, [0, 2]], mask=np.ones((12, 2), dtype=bool))
    assert np.array_equal(u3, u2)
    with pytest.raises(C3BFInputError, match="mask: expected a bool array"):
        bf(X, U, C, V, R, mask=[1, 0, 1])
    with pytest.raises(C3BFInputError, match=r"mask: expected shape \(3,\) or \(12, 3\)"):
        bf(X, U, C, V, R, mask=np.ones((12, 2), dtype=bool))
    with pytest.raises(C3BFInputError, match="centers: expected finite"):
        bf(X, U, C, V, R)  # unmasked NaN is still bad input
