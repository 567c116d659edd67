"""The faster paths of the dense QP (:mod:`c3bf._numba.qp`) and of the general batched kernel.

* ``solve_qp_ws`` on QPs built with a known optimum (m = 3, 4; 1 to 4 active constraints among rows and
  bounds; duplicated and scaled copies of active rows; finite, half-infinite and infinite boxes; diagonal
  and full ``W``) returns that optimum and satisfies the KKT conditions with its multipliers;
* the QR factors that :func:`c3bf._numba.qp._active_set` keeps by appending a column on each add are those
  of :func:`c3bf._numba.qp._factor` on the final active set, bit for bit, and factor ``L^{-1} N_A``;
* ``solve_qp_lws`` (Cholesky factor given) gives the bits of ``solve_qp_ws``; the rows ``V_k`` formed
  lazily do not leak between problems solved on one workspace;
* the general batched kernel's early exit (a ``u_ref`` meeting every obstacle and limit row is returned
  unchanged) agrees with the NumPy backend row by row, with limit rows that ``u_ref`` alone violates.
"""

from __future__ import annotations

import itertools
import warnings

import numpy as np
import pytest

pytest.importorskip("numba", reason="the compiled kernels need numba (extra 'fast')")

import c3bf  # noqa: E402
from c3bf._numba import qp as nq  # noqa: E402
from c3bf.batch import BatchSafetyFilter  # noqa: E402


def _w(rng: np.random.Generator, m: int, full: bool) -> np.ndarray:
    if full:
        Q = rng.normal(size=(m, m))
        return Q @ Q.T + 0.3 * np.eye(m)
    return np.diag(rng.uniform(0.2, 3.0, m))


def _known_optimum(rng: np.random.Generator, m: int, n_act: int, full_w: bool, box: str, dup: bool):
    """A QP whose optimum ``u*`` is known: ``n_act`` constraints tight at ``u*`` with multipliers > 0
    (some of them box bounds), the other rows slack; ``u_ref = u* - W^{-1} (A_S^T mu + e_bounds) / 2``."""
    W = _w(rng, m, full_w)
    u_star = rng.normal(size=m)
    n_bound = int(rng.integers(0, n_act + 1)) if box == "finite" else 0
    n_bound = min(n_bound, m)
    n_rows = n_act - n_bound
    k_slack = int(rng.integers(0, 6))
    A_act = rng.normal(size=(n_rows, m)) * 10.0 ** rng.uniform(-1, 1, (n_rows, 1))
    A_sl = rng.normal(size=(k_slack, m))
    b_act = A_act @ u_star
    b_sl = A_sl @ u_star - rng.uniform(0.1, 1.0, k_slack) * (1 + np.abs(A_sl).sum(1))
    lo = u_star - rng.uniform(0.5, 2.0, m)
    hi = u_star + rng.uniform(0.5, 2.0, m)
    bound_idx = rng.choice(m, size=n_bound, replace=False)
    grad = A_act.T @ rng.uniform(0.2, 2.0, n_rows)  # 2 W (u* - u_ref) = A_S^T mu + (bound multipliers)
    for i in bound_idx:
        mu = rng.uniform(0.2, 2.0)
        if rng.random() < 0.5:
            lo[i] = u_star[i]
            grad[i] += mu
        else:
            hi[i] = u_star[i]
            grad[i] -= mu
    if box == "infinite":
        lo[:] = -np.inf
        hi[:] = np.inf
    elif box == "half":
        lo[rng.random(m) < 0.5] = -np.inf
        hi[rng.random(m) < 0.5] = np.inf
    u_ref = u_star - np.linalg.solve(W, grad) / 2.0
    A = np.vstack([A_act, A_sl])
    b = np.concatenate([b_act, b_sl])
    if dup and n_rows:  # dependent rows: a scaled copy of an active row (same half-space)
        j = int(rng.integers(0, n_rows))
        s = 10.0 ** rng.uniform(-2, 2)
        A = np.vstack([A, s * A_act[j]])
        b = np.concatenate([b, [s * b_act[j]]])
    perm = rng.permutation(A.shape[0])
    return W, u_ref, np.ascontiguousarray(A[perm]), b[perm].copy(), lo, hi, u_star


def _kkt(W, u_ref, A, b, lo, hi, u, mult) -> float:
    """Largest relative violation of the KKT conditions (bound multipliers from the stationarity residual)."""
    grad = 2.0 * W @ (u - u_ref)
    res = grad - A.T @ mult
    scale_g = 1.0 + np.abs(grad) + np.abs(A.T) @ np.abs(mult)
    stat = np.where(u <= lo, np.maximum(-res, 0.0), np.where(u >= hi, np.maximum(res, 0.0), np.abs(res)))
    slack = A @ u - b
    scale_r = 1.0 + np.abs(b) + np.abs(A) @ np.abs(u)
    mmax = 1.0 + np.abs(mult).max(initial=0.0)
    return float(max(np.max(stat / scale_g), np.max(np.maximum(-slack, 0.0) / scale_r, initial=0.0),
                     np.max(np.maximum(-mult, 0.0), initial=0.0) / mmax,
                     np.max(np.abs(mult * slack) / scale_r, initial=0.0) / mmax))


def _ws_solve(W, u_ref, A, b, lo, hi, fws=None, iws=None):
    m, k = u_ref.shape[0], A.shape[0]
    if fws is None:
        fws, iws = nq.qp_workspace(m, k)
    u, mult = np.empty(m), np.empty(k)
    st = nq.solve_qp_ws(W, u_ref, A, b, lo, hi, nq.FEAS_REL, nq.DEP_TOL, nq.default_max_iter(k, m), u, mult, fws,
                        iws)
    return u, mult, int(st), fws, iws


CASES = list(itertools.product((3, 4), (1, 2, 3, 4), (False, True), ("finite", "half", "infinite"), (False, True)))


@pytest.mark.parametrize("m, n_act, full_w, box, dup", [c for c in CASES if c[1] <= c[0]])
def test_known_optimum_and_kkt(m, n_act, full_w, box, dup):
    """1-4 active constraints (rows and bounds), dependent copies, any box, diagonal or full W: the optimum."""
    rng = np.random.default_rng(1000 * m + 100 * n_act + 10 * full_w + 3 * dup + len(box))
    n_modified = 0
    for _ in range(40):
        W, u_ref, A, b, lo, hi, u_star = _known_optimum(rng, m, n_act, full_w, box, dup)
        u, mult, st, _, _ = _ws_solve(W, u_ref, A, b, lo, hi)
        assert st == nq.OPTIMAL
        np.testing.assert_allclose(u, u_star, rtol=0, atol=1e-9 * (1 + np.abs(u_star).max()))
        assert _kkt(W, u_ref, A, b, lo, hi, u, mult) <= 1e-10
        n_modified += not np.array_equal(u, u_ref)
    assert n_modified >= 30  # the problems do exercise the active-set iterations


def _workspace_factors(fws, iws, m, K, p):
    """``(V, act, q, Q, R)`` as :func:`c3bf._numba.qp._solve_factored` lays them out in the workspace."""
    pmax = K + 2 * m
    o = m * m
    V = fws[o + pmax * m:o + 2 * pmax * m].reshape(pmax, m)
    o += 2 * pmax * m + 3 * pmax
    Q = fws[o:o + m * m].reshape(m, m)
    R = fws[o + m * m:o + 2 * m * m].reshape(m, m)
    active = iws[pmax:2 * pmax]
    act = iws[3 * pmax:3 * pmax + m]
    q = int(active[:p].sum())
    return V, act, q, Q, R


def test_appended_qr_column_equals_refactorisation():
    """After a solve, the kept factors (one column appended per add) are :func:`_factor`'s of the final active
    set bit for bit, orthonormal, and ``Q R = [V_k]`` of the active rows."""
    rng = np.random.default_rng(11)
    seen = set()
    for it in range(400):
        m = 3 + it % 2
        n_act = 1 + it % m
        W, u_ref, A, b, lo, hi, _ = _known_optimum(rng, m, n_act, bool(it % 3), ("finite", "half")[it % 2],
                                                   it % 5 == 0)
        K = A.shape[0]
        u, mult, st, fws, iws = _ws_solve(W, u_ref, A, b, lo, hi)
        assert st == nq.OPTIMAL
        if np.array_equal(u, u_ref):
            continue
        p = K + int(np.sum(lo > -1e29) + np.sum(hi < 1e29))
        V, act, q, Q, R = _workspace_factors(fws, iws, m, K, p)
        seen.add(q)
        Q2, R2 = np.zeros((m, m)), np.zeros((m, m))
        assert nq._factor(np.ascontiguousarray(V), act.copy(), q, Q2, R2)
        np.testing.assert_array_equal(Q[:, :q], Q2[:, :q])
        np.testing.assert_array_equal(np.triu(R[:q, :q]), np.triu(R2[:q, :q]))
        np.testing.assert_allclose(Q[:, :q].T @ Q[:, :q], np.eye(q), atol=1e-12)
        np.testing.assert_allclose(Q[:, :q] @ np.triu(R[:q, :q]), V[act[:q]].T, atol=1e-12)
    assert {1, 2, 3} <= seen  # one, two and three active constraints were factored


def test_given_cholesky_factor_gives_the_same_bits():
    """``solve_qp_lws`` (L given, reference test done or not) == ``solve_qp_ws``: u, multipliers, status."""
    rng = np.random.default_rng(5)
    for it in range(300):
        m = 3 + it % 2
        W, u_ref, A, b, lo, hi, _ = _known_optimum(rng, m, 1 + it % m, bool(it % 2), ("finite", "half")[it % 2],
                                                   it % 4 == 0)
        if it % 7 == 0:  # infeasible: a row opposite to an active one
            A = np.vstack([A, -A[0]])
            b = np.concatenate([b, [-b[0] + 1.0]])
        k = A.shape[0]
        u1, mult1, st1, _, _ = _ws_solve(W, u_ref, A, b, lo, hi)
        L = np.zeros((m, m))
        assert nq._cholesky(W, L)
        fws, iws = nq.qp_workspace(m, k)
        checked = not nq._feasible_reference(u_ref, A, b, lo, hi, nq.FEAS_REL)
        for ref_checked in {False, checked}:
            u2, mult2 = np.empty(m), np.empty(k)
            st2 = nq.solve_qp_lws(L, u_ref, A, b, lo, hi, nq.FEAS_REL, nq.DEP_TOL, nq.default_max_iter(k, m), u2,
                                  mult2, fws, iws, ref_checked)
            assert st2 == st1
            np.testing.assert_array_equal(u2, u1)
            np.testing.assert_array_equal(mult2, mult1)
        if it % 7 == 0:
            assert st1 == nq.INFEASIBLE


def test_lazy_rows_do_not_leak_between_problems():
    """One workspace, garbage in it, problems of every size in turn: each answer is the fresh workspace's."""
    rng = np.random.default_rng(17)
    for m in (3, 4):
        fws, iws = nq.qp_workspace(m, 16)
        fws[:] = np.nan
        iws[:] = 1
        for it in range(150):
            W, u_ref, A, b, lo, hi, _ = _known_optimum(rng, m, 1 + it % m, bool(it % 2), "finite", it % 3 == 0)
            u1, mult1, st1, _, _ = _ws_solve(W, u_ref, A, b, lo, hi)
            u2, mult2, st2, _, _ = _ws_solve(W, u_ref, A, b, lo, hi, fws, iws)
            assert st1 == st2 == nq.OPTIMAL
            np.testing.assert_array_equal(u2, u1)
            np.testing.assert_array_equal(mult2, mult1)


def _batch_case(rng, model, B, N):
    d = model.dim
    X = np.zeros((B, model.n))
    X[:, d] = rng.uniform(0.05, 0.3, B)  # forward speed (point3d: v_x; quadrotor: the same slot)
    pos = model.point(X).position
    direc = rng.normal(size=(B, N, d))
    direc /= np.linalg.norm(direc, axis=2, keepdims=True)
    C = pos[:, None, :] + direc * rng.uniform(0.8, 4.0, (B, N, 1))
    V = -direc * rng.uniform(0.0, 0.2, (B, N, 1))
    R = rng.uniform(0.1, 0.3, (B, N))
    return X, C, V, R


@pytest.mark.parametrize("model_name, limits", [("point3d", False), ("quadrotor", False), ("quadrotor", True)])
def test_early_exit_rows_match_numpy(model_name, limits):
    """Rows whose ``u_ref`` meets every row come back unchanged (bit for bit) and OPTIMAL; rows it violates,
    obstacle or limit rows, are solved; every row equals the NumPy backend."""
    rng = np.random.default_rng(23 if limits else 29)
    model = c3bf.make_model(model_name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        kw = {"limits": True} if limits else {}
        a = BatchSafetyFilter(model, "c3bf", backend="numpy", fallback="exact", **kw)
        bnb = BatchSafetyFilter(model, "c3bf", backend="numba", fallback="exact", **kw)
    B = 400
    X, C, V, R = _batch_case(rng, model, B, 6)
    lo, hi = np.asarray(model.u_min, float), np.asarray(model.u_max, float)
    U = lo + (hi - lo) * rng.uniform(0.3, 0.7, (B, model.m))
    if limits:  # the speed limit: some rows fast enough that u_ref violates a limit row only
        X[:, model.dim] = rng.uniform(0.05, 1.3, B)  # v_max = 1 m/s
    ua, ia = a(X, U, C, V, R)
    ub, ib = bnb(X, U, C, V, R)
    assert np.array_equal(ia.status, ib.status)
    np.testing.assert_allclose(ub, ua, rtol=1e-9, atol=1e-9 * (1 + np.abs(ua).max()))
    np.testing.assert_allclose(ib.residual, ia.residual, rtol=1e-9, atol=1e-9)
    unchanged = ~ib.modified
    assert 0 < unchanged.sum() < B  # both kinds of row present
    np.testing.assert_array_equal(ub[unchanged], U[unchanged])
    assert np.all(np.asarray(ib.status)[unchanged] == "optimal")
