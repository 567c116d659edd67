"""The numpy batch backend's exact fallback in one compiled loop equals the per-row calls bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

import c3bf
from c3bf.batch import BatchSafetyFilter
from c3bf.batch import filter as batch_filter

pytest.importorskip("numba", reason="the compiled loop needs numba")


@pytest.mark.parametrize("name", ["unicycle", "point3d", "quadrotor"])
def test_compiled_fallback_loop_equals_per_row_calls(name, monkeypatch):
    model = c3bf.make_model(name)
    rng = np.random.default_rng(4)
    B, N = 120, 8
    X = rng.normal(size=(B, model.n)) * 0.5
    if name == "quadrotor":
        X[:, 6:9] *= 0.3
    U = rng.uniform(model.u_min, model.u_max, size=(B, model.m))
    C = model.position(X)[:, None, :] + rng.normal(size=(B, N, model.dim)) * 0.7
    V = rng.normal(size=(B, N, model.dim)) * 0.8
    R = np.full((B, N), 0.3)
    bf = BatchSafetyFilter(model, "c3bf", backend="numpy")
    h, Lf, Lg, _flags, _r = bf.lie(X, C, V, R)
    b = -(Lf + bf.gamma * h)
    rows = np.arange(B)
    calls = []
    orig = bf._least_violation_row
    monkeypatch.setattr(bf, "_least_violation_row", lambda *a: calls.append(1) or orig(*a))
    u1, s1 = bf._least_violation(rows, U, Lg, b, None)  # one compiled loop
    assert len(calls) < B // 2  # most rows were not solved one call at a time
    per_row = [orig(i, U, Lg[i], b[i]) for i in rows]  # solve_least_violation_auto row by row
    assert np.array_equal(u1, np.array([p[0] for p in per_row]))
    assert list(s1) == [p[1] for p in per_row]
    infeasible = np.max(b - np.einsum("bnm,bm->bn", Lg, u1), axis=1) > 1e-6
    assert infeasible.sum() >= 10  # problems where the least violation is a real compromise
