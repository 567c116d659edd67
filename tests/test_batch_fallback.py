"""Infeasible rows: the numba backend's compiled exact least-violation equals the numpy backend's fallback."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

pytest.importorskip("numba")

import c3bf  # noqa: E402
from c3bf.batch import BatchSafetyFilter  # noqa: E402


def _crowded(rng, model, B, N):
    """Rows boxed in by close obstacles rushing at the robot: mostly infeasible with several obstacles."""
    X = rng.normal(size=(B, model.n)) * 0.5
    U = rng.uniform(model.u_min, model.u_max, size=(B, 2))
    pos = np.array([model.point(x).position for x in X])
    ang = rng.uniform(0, 2 * np.pi, size=(B, N))
    dist = rng.uniform(0.45, 1.2, size=(B, N))
    off = np.stack([np.cos(ang), np.sin(ang)], -1) * dist[..., None]
    C = pos[:, None, :] + off
    V = -off * rng.uniform(1.0, 6.0, size=(B, N, 1))
    R = rng.uniform(0.1, 0.3, size=(B, N))
    M = rng.random((B, N)) < 0.8
    return X, U, C, V, R, M


@pytest.mark.parametrize("model_name", ["unicycle", "bicycle", "point2d"])
def test_compiled_least_violation_equals_numpy_row_by_row(model_name):
    """u within 1e-7 of the box width (the stated agreement of the compiled and numpy exact methods), same status."""
    rng = np.random.default_rng(len(model_name))
    model = c3bf.make_model(model_name)
    n_infeasible = 0
    for kw in ({}, {"weights": [[2.0, 0.5], [0.5, 1.0]]}, {"u_min": [-1.0, -np.inf], "u_max": [1.0, 2.0]}):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            a = BatchSafetyFilter(model, "c3bf", fallback="exact", backend="numpy", **kw)
            b = BatchSafetyFilter(model, "c3bf", fallback="exact", backend="numba", **kw)

        def no_python_rows(*args):
            raise AssertionError("the numba backend handed a row back to Python")

        b._least_violation = no_python_rows  # with fallback="exact" every row stays in compiled code
        X, U, C, V, R, M = _crowded(rng, model, 120, 6)
        ua, ia = a(X, U, C, V, R, mask=M)
        ub, ib = b(X, U, C, V, R, mask=M)
        lo, hi = a.u_min, a.u_max
        width = np.where(np.isfinite(hi - lo), hi - lo, 1.0 + np.abs(ua))
        assert np.array_equal(ia.status, ib.status)
        np.testing.assert_array_less(np.abs(ub - ua), 1e-7 * width + 1e-12)
        infeasible = ia.status == "infeasible"
        n_infeasible += int(np.sum(infeasible & (M.sum(axis=1) >= 2)))
        np.testing.assert_allclose(ib.slack, ia.slack, rtol=1e-6, atol=1e-6)
    assert n_infeasible >= 100  # the batches were mostly infeasible rows with several obstacles
