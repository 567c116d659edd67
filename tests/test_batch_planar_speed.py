"""The planar batched kernel's two-input QP (branch-free stage-3 pair list) equals the NumPy enumeration bit for bit.

:func:`c3bf.batch._kernels.solve_two_input_row` is called on rows built to reach each stage of
:func:`c3bf.qp.enumeration.solve_two_input`: u_ref feasible, one active constraint, two active
constraints, infeasible rows, degenerate ones (duplicated rows, three rows through one vertex,
parallel and opposite rows, zero rows) and box rows with a fixed coordinate; and the whole compiled
filter (serial and ``parallel=True``) against the NumPy backend on the benchmark's problems.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

pytest.importorskip("numba")

from c3bf.batch import BatchSafetyFilter  # noqa: E402
from c3bf.batch import _kernels as kern  # noqa: E402
from c3bf.batch.filter import _numba_consts  # noqa: E402
from c3bf.bench import _batch_arrays, _problems  # noqa: E402
from c3bf.models import make_model  # noqa: E402
from c3bf.qp.enumeration import solve_two_input  # noqa: E402

CONSTS = _numba_consts(None)
BOX = (np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]]), np.array([-1.5, -1.5, -2.0, -2.0]),
       np.array([0, 0, 1, 1]), np.array([-1.5, 1.5, -2.0, 2.0]))


def _compiled(W, ur, G, g, fixc, fixv):
    """One row through the compiled solver (its own scratch, as filter_rows carves it)."""
    K = g.shape[0]
    Winv = np.linalg.inv(W)
    gl, cs = np.empty(K), np.empty((K, 4))
    vi = np.empty(K, dtype=np.int64)
    viol1 = np.empty((K, K), dtype=np.bool_)
    xs = np.empty((K * K, 4))
    pij = np.empty((K * K, 2), dtype=np.int64)
    u0, u1, ok = kern.solve_two_input_row(float(ur[0]), float(ur[1]), G, g, K, fixc.astype(np.int64),
                                          fixv.astype(float), Winv, W, CONSTS, gl, vi, cs, viol1, xs, pij)
    return np.array([u0, u1]), bool(ok)


def _reference(W, ur, G, g, fixc, fixv):
    fixed = np.stack([fixc.astype(float), fixv], axis=1)
    u, ok = solve_two_input(np.linalg.inv(W), W, ur[None], G[None], g[None], fixed)
    return u[0], bool(ok[0])


def _n_active(G, g, u):
    return int(np.sum(np.abs(G @ u - g) <= 1e-9 * (1 + np.abs(g))))


def _metric(rng, kind):
    if kind == 0:
        return np.eye(2)
    if kind == 1:
        return np.diag(rng.uniform(0.2, 5.0, 2))
    M = rng.normal(size=(2, 2))
    return M @ M.T + 0.3 * np.eye(2)


def _vertex_rows(rng, W, n_extra):
    """Two rows active at a vertex x* with positive multipliers from u_ref, plus rows slack at x*."""
    x = rng.normal(size=2)
    A = rng.normal(size=(2, 2))
    lam = rng.uniform(0.1, 2.0, 2)
    ur = x - np.linalg.solve(W, A.T @ lam) / 2.0  # 2 W (x - u_ref) = A^T lam
    E = rng.normal(size=(n_extra, 2))
    G = np.concatenate([A, E])
    g = np.concatenate([A @ x, E @ x - rng.uniform(0.05, 1.0, n_extra)])
    perm = rng.permutation(len(g))
    return ur, G[perm], g[perm]


def _degenerate(rng, W, kind):
    """Rows where the enumeration's ties decide: duplicates, three rows through one vertex, parallel rows."""
    ur, G, g = _vertex_rows(rng, W, int(rng.integers(0, 5)))
    if kind == 0:  # a duplicated active row (the same vertex from two pairs)
        k = int(np.argmin(np.abs(G @ ur - g) - 1e9 * (G @ ur < g)))
        G, g = np.concatenate([G, G[k:k + 1]]), np.concatenate([g, g[k:k + 1]])
    elif kind == 1:  # a third row through the vertex
        x = np.linalg.lstsq(G[:2], g[:2], rcond=None)[0] if _n_active(G[:2], g[:2], ur) == 0 else ur
        a = rng.normal(size=2)
        G, g = np.concatenate([G, a[None]]), np.concatenate([g, [a @ x]])
    elif kind == 2:  # an opposite parallel row: a strip, empty when b1 + b2 > 0
        a = rng.normal(size=2)
        c = rng.normal()
        G = np.concatenate([G, a[None], -2.0 * a[None]])
        g = np.concatenate([g, [c], [-2.0 * c + rng.choice([-0.5, 0.0, 0.5])]])
    else:  # a zero row: inert (g < 0) or infeasible (g > 0), and a scaled copy of a row
        G = np.concatenate([G, np.zeros((1, 2)), 3.0 * G[:1]])
        g = np.concatenate([g, [rng.choice([-1.0, 1.0])], 3.0 * g[:1]])
    perm = rng.permutation(len(g))
    return ur, G[perm], g[perm]


def _cases(seed, n):
    rng = np.random.default_rng(seed)
    for c in range(n):
        W = _metric(rng, c % 3)
        kind = c % 4
        if kind == 0:  # random rows (feasible, one active, infeasible)
            K = int(rng.integers(1, 13))
            G = rng.normal(size=(K, 2))
            g = rng.normal(size=K) * 1.5
            ur = rng.normal(size=2)
        elif kind == 1:
            ur, G, g = _vertex_rows(rng, W, int(rng.integers(0, 11)))
        else:
            ur, G, g = _degenerate(rng, W, c // 4 % 4)
        fixc = np.full(len(g), -1)
        fixv = np.zeros(len(g))
        if c % 2:  # the box rows after the CBF rows, each with its fixed coordinate
            G, g = np.concatenate([G, BOX[0]]), np.concatenate([g, BOX[1]])
            fixc, fixv = np.concatenate([fixc, BOX[2]]), np.concatenate([fixv, BOX[3]])
        yield W, ur, np.ascontiguousarray(G), np.ascontiguousarray(g), fixc, fixv


def test_row_solver_equals_enumeration_bit_for_bit():
    seen = {"feasible_ref": 0, "one": 0, "two": 0, "infeasible": 0, "box_vertex": 0}
    for W, ur, G, g, fixc, fixv in _cases(7, 2400):
        uc, okc = _compiled(W, ur, G, g, fixc, fixv)
        un, okn = _reference(W, ur, G, g, fixc, fixv)
        assert okc == okn, (G, g, ur)
        assert np.array_equal(uc, un), (uc, un, G, g, ur)
        if not okn:
            seen["infeasible"] += 1
        elif np.array_equal(un, ur):
            seen["feasible_ref"] += 1
        else:
            na = _n_active(G, g, un)
            seen["one" if na == 1 else "two"] += na >= 1
            fixed_on = [k for k in range(len(g)) if fixc[k] >= 0 and un[fixc[k]] == fixv[k]]
            seen["box_vertex"] += na >= 2 and bool(fixed_on)
    assert min(seen.values()) >= 20, seen  # every stage and kind of row was reached


def test_compiled_filter_equals_numpy_backend_serial_and_parallel():
    for name in ("unicycle", "point2d"):
        X, U, C, V, R = _batch_arrays(_problems(name, 10, 384, seed=1000))
        model = make_model(name)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ref = BatchSafetyFilter(model, "c3bf", backend="numpy")
            ser = BatchSafetyFilter(model, "c3bf", backend="numba")
            par = BatchSafetyFilter(model, "c3bf", backend="numba", parallel=True)
        ua, ia = ref(X, U, C, V, R)
        us, is_ = ser(X, U, C, V, R)
        up, ip = par(X, U, C, V, R)
        status = np.asarray(ia.status)
        two = (status == "optimal") & ia.modified & (ia.active.sum(axis=1) >= 2)
        assert two.sum() >= 20 and (status == "infeasible").sum() >= 20  # the stage-3 rows are there
        np.testing.assert_allclose(us, ua, rtol=0, atol=1e-9 * (1 + np.abs(ua).max()))
        assert np.array_equal(is_.status, ia.status)
        assert np.array_equal(up, us) and np.array_equal(ip.status, is_.status)
        for f in ("residual", "active", "slack", "modified"):
            assert np.array_equal(getattr(ip, f), getattr(is_, f)), f
