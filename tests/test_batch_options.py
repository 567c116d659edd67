"""BatchSafetyFilter takes SafetyFilter's options and equals it row by row; status codes are one IntEnum."""

from __future__ import annotations

import importlib.util

import numpy as np

from c3bf.filter import Status

BACKENDS = ["numpy"] + (["numba"] if importlib.util.find_spec("numba") else [])


def test_status_enum_values_and_labels():
    assert [(int(s), str(s), s.label) for s in Status] == [
        (0, "optimal", "optimal"), (1, "infeasible", "infeasible"), (2, "error", "error"), (3, "relaxed", "relaxed")]
    if "numba" in BACKENDS:
        from c3bf.batch import _kernels

        codes = (_kernels.OPTIMAL, _kernels.INFEASIBLE, _kernels.ERROR, _kernels.RELAXED)
        assert codes == tuple(int(s) for s in Status)
        assert _kernels.NEEDS_CALLER_QP not in codes


import itertools  # noqa: E402
import warnings  # noqa: E402

import pytest  # noqa: E402

import c3bf  # noqa: E402
from c3bf import Obstacle  # noqa: E402
from c3bf.batch import BatchSafetyFilter  # noqa: E402

OPTIONS = [
    dict(zip(("slack_penalty", "fallback", "weights", "bounds"), combo))
    for combo in itertools.product((None, 30.0), ("penalty", "exact"), ("diag", "full"), ("model", "half-open"))
]


def _kwargs(opt, m):
    kw = {"slack_penalty": opt["slack_penalty"], "fallback": opt["fallback"], "gamma": 1.2, "margin": 0.02}
    if m == 2:
        kw["weights"] = [0.7, 2.0] if opt["weights"] == "diag" else [[2.0, 0.5], [0.5, 1.0]]
    else:
        kw["weights"] = np.linspace(0.7, 2.0, m) if opt["weights"] == "diag" else np.eye(m) + 0.3
    if opt["bounds"] == "half-open":
        lo, hi = np.full(m, -1.0), np.full(m, 0.8)
        lo[1], hi[0] = -np.inf, 2.5
        kw["u_min"], kw["u_max"] = lo, hi
    return kw


def _problems(rng, model, B, N):
    X = rng.normal(size=(B, model.n)) * 0.5
    U = rng.uniform(-3.0, 3.0, size=(B, model.m))
    pos = np.array([model.point(x).position for x in X])
    C = rng.normal(size=(B, N, model.dim)) * 0.9 + pos[:, None, :]
    V = rng.normal(size=(B, N, model.dim)) * 0.6
    R = rng.uniform(0.1, 0.4, size=(B, N))
    M = rng.random((B, N)) < 0.75
    return X, U, C, V, R, M


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("model_name", ["unicycle", "bicycle", "point3d"])
def test_every_option_combination_matches_single_filter(backend, model_name):
    """Row i of the batch == SafetyFilter on row i: u to 1e-7 relative, same status."""
    rng = np.random.default_rng(100 + len(model_name))
    model = c3bf.make_model(model_name)
    seen_all = {True: set(), False: set()}  # statuses seen with hard constraints / with slack
    for opt in OPTIONS:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            bf = BatchSafetyFilter(model, "c3bf", backend=backend, **_kwargs(opt, model.m))
        single = c3bf.SafetyFilter(model, "c3bf", **_kwargs(opt, model.m), limits=False)
        assert (bf.slack_penalty, bf.fallback) == (opt["slack_penalty"], opt["fallback"])
        if backend == "numba":  # the compiled backend solves the slack QP itself

            def no_python_rows(*args):
                raise AssertionError("slack QP rows handed back to Python")

            bf._relaxed = no_python_rows
        seen = set()
        for N in (1, 4):
            X, U, C, V, R, M = _problems(rng, model, 40, N)
            u, info = bf(X, U, C, V, R, mask=M)
            for i in range(X.shape[0]):
                obs = [Obstacle(C[i, j], velocity=V[i, j], radius=R[i, j]) for j in range(N) if M[i, j]]
                us, si = single(X[i], U[i], obs)
                assert info.status[i] == si.status, (opt, N, i)
                np.testing.assert_allclose(u[i], us, rtol=1e-7, atol=1e-7, err_msg=f"{opt} N={N} row {i}")
                seen.add(si.status)
        seen_all[opt["slack_penalty"] is None] |= seen
    assert {"infeasible", "optimal"} <= seen_all[True] and {"relaxed", "optimal"} <= seen_all[False], seen_all
