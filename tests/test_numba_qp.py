"""The compiled QP kernels of :mod:`c3bf._numba.qp`.

* ``solve_qp`` on thousands of random feasible QPs (m = 2, 3, 4; K = 1..30; diagonal and full ``W``;
  some bounds infinite) satisfies the KKT conditions with its own multipliers (stationarity,
  complementarity, primal and dual feasibility, to 1e-12 relative: a certificate of optimality for a
  convex QP) and agrees with DAQP;
* its infeasibility verdict agrees with an LP feasibility margin (scipy's HiGHS) wherever the margin is
  clear of zero;
* ``least_violation`` matches :func:`c3bf.qp.solve_least_violation_exact` on the infeasible problems of
  ``tests/test_fallback.py`` (real filter calls and ill-conditioned synthetic ones);
* degenerate rows (duplicates, parallel, opposite, zero, inert ``-inf``, row scales 1e-8..1e8) give the
  answer of the cleaned-up problem; the answer is finite and in the box whatever arrives.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("numba", reason="the compiled kernels need numba (extra 'fast')")

from scipy.optimize import linprog  # noqa: E402

from c3bf.errors import C3BFInputError  # noqa: E402
from c3bf.qp import solve_daqp, solve_least_violation_exact  # noqa: E402
from c3bf._numba import qp as nq  # noqa: E402

#: KKT tolerance, relative to the size of the terms of each condition
KKT_TOL = 1e-12


def _random_feasible(rng: np.random.Generator, m: int, k: int, full_w: bool, inf_bounds: bool):
    """A QP with a strictly feasible point ``x0`` (box around it, rows ``A x0 >= b + margin``)."""
    if full_w:
        Q = rng.normal(size=(m, m))
        W = Q @ Q.T + 0.3 * np.eye(m)
    else:
        W = np.diag(rng.uniform(0.2, 3.0, m))
    A = rng.normal(size=(k, m)) * 10.0 ** rng.uniform(-1, 1, (k, 1))
    x0 = rng.normal(size=m)
    b = A @ x0 - rng.uniform(0.0, 1.0, k) * np.abs(A).sum(axis=1)
    lo = np.minimum(-rng.uniform(0.5, 3.0, m), x0 - 0.05)
    hi = np.maximum(rng.uniform(0.5, 3.0, m), x0 + 0.05)
    if inf_bounds:
        lo[rng.random(m) < 0.4] = -np.inf
        hi[rng.random(m) < 0.4] = np.inf
    u_ref = rng.normal(size=m) * 3.0
    return W, u_ref, A, b, lo, hi


def _kkt_violation(W, u_ref, A, b, lo, hi, u, mult) -> float:
    """Largest relative violation of the KKT conditions of ``min (u-u_ref)^T W (u-u_ref), A u >= b, box``.

    The bound multipliers are what the stationarity residual ``2 W (u - u_ref) - A^T mult`` leaves:
    ``+`` at a lower bound, ``-`` at an upper bound, 0 inside.
    """
    grad = 2.0 * W @ (u - u_ref)
    res = grad - A.T @ mult
    scale_g = 1.0 + np.abs(grad) + np.abs(A.T) @ np.abs(mult)
    at_lo = u <= lo
    at_hi = u >= hi
    stat = np.where(at_lo, np.maximum(-res, 0.0), np.where(at_hi, np.maximum(res, 0.0), np.abs(res)))
    slack = A @ u - b
    scale_r = 1.0 + np.abs(b) + np.abs(A) @ np.abs(u)
    primal = np.maximum(-slack, 0.0) / scale_r
    dual = np.maximum(-mult, 0.0) / (1.0 + np.abs(mult).max(initial=0.0))
    comp = np.abs(mult * slack) / (scale_r * (1.0 + np.abs(mult).max(initial=0.0)))
    box = max(np.max(lo - u, initial=0.0), np.max(u - hi, initial=0.0))
    return float(max(np.max(stat / scale_g), primal.max(initial=0.0), dual.max(initial=0.0),
                     comp.max(initial=0.0), box))


def _solve(W, u_ref, A, b, lo, hi):
    """The kernel with multipliers (``solve_qp_into``)."""
    m, k = u_ref.shape[0], A.shape[0]
    u, mult = np.empty(m), np.empty(k)
    st = nq.solve_qp_into(np.ascontiguousarray(W), u_ref, np.ascontiguousarray(A), b, lo, hi, nq.FEAS_REL,
                          nq.DEP_TOL, nq.default_max_iter(k, m), u, mult)
    return u, mult, int(st)


@pytest.mark.parametrize("m", [2, 3, 4])
def test_random_feasible_qps_meet_kkt_and_agree_with_daqp(m):
    rng = np.random.default_rng(100 + m)
    worst_kkt = worst_daqp = 0.0
    n = 1000
    for i in range(n):
        k = int(rng.integers(1, 31))
        W, u_ref, A, b, lo, hi = _random_feasible(rng, m, k, full_w=bool(i % 2), inf_bounds=i % 3 == 0)
        u, mult, st = _solve(W, u_ref, A, b, lo, hi)
        assert st == nq.OPTIMAL, (i, st)
        worst_kkt = max(worst_kkt, _kkt_violation(W, u_ref, A, b, lo, hi, u, mult))
        ref = solve_daqp(W, u_ref, A, b, np.maximum(lo, -1e30), np.minimum(hi, 1e30))
        assert ref.status == "optimal"
        worst_daqp = max(worst_daqp, float(np.max(np.abs(u - ref.u)) / (1.0 + np.max(np.abs(ref.u)))))
    assert worst_kkt <= KKT_TOL, f"KKT violated by {worst_kkt:.3g}"
    assert worst_daqp <= 1e-9, f"differs from DAQP by {worst_daqp:.3g}"


@pytest.mark.parametrize("m", [2, 3, 4])
def test_known_optimum_with_near_active_rows_is_exact(m):
    """QPs built around a known optimum ``u*`` (KKT by construction), with rows that pass through ``u*``
    with zero multiplier (degenerate) or miss it by 1e-10..1e-6 relative: ``u`` equals ``u*`` to 1e-11."""
    rng = np.random.default_rng(200 + m)
    worst = 0.0
    for i in range(500):
        Q = rng.normal(size=(m, m))
        W = Q @ Q.T + 0.3 * np.eye(m) if i % 2 else np.diag(rng.uniform(0.2, 3.0, m))
        u_star = rng.normal(size=m)
        n_act = int(rng.integers(1, m + 1))
        A_act = rng.normal(size=(n_act, m))
        mu = rng.uniform(0.1, 2.0, n_act)
        u_ref = u_star - 0.5 * np.linalg.solve(W, A_act.T @ mu)  # 2 W (u* - u_ref) = A_act^T mu
        k_extra = int(rng.integers(1, 25))
        A_ex = rng.normal(size=(k_extra, m))
        size = np.abs(A_ex) @ np.abs(u_star) + 1.0
        kind = rng.integers(0, 3, k_extra)
        miss = np.where(kind == 0, 0.0, np.where(kind == 1, 10.0 ** rng.uniform(-10, -6, k_extra), 1.0)) * size
        A = np.vstack([A_act, A_ex])
        b = np.concatenate([A_act @ u_star, A_ex @ u_star - miss])
        perm = rng.permutation(A.shape[0])
        lo, hi = u_star - rng.uniform(0.01, 2.0, m), u_star + rng.uniform(0.01, 2.0, m)
        u, st = nq.solve_qp_checked(W, u_ref, A[perm], b[perm], lo, hi)
        assert st == nq.OPTIMAL, i
        worst = max(worst, float(np.max(np.abs(u - u_star)) / (1.0 + np.max(np.abs(u_star)))))
    assert worst <= 1e-11, f"{worst:.3g} from the known optimum"


def test_degenerate_vertices_do_not_cycle():
    """m = 1..6, K up to 50, 60 % of the rows through one point, integer rows (exact duplicates and dependent
    rows): always optimal within the iteration bound, KKT to 1e-12."""
    rng = np.random.default_rng(43)
    worst = 0.0
    for i in range(1000):
        m, k = int(rng.integers(1, 7)), int(rng.integers(1, 51))
        Q = rng.normal(size=(m, m))
        W = Q @ Q.T + 0.1 * np.eye(m)
        u_star = rng.normal(size=m)
        A = np.round(rng.normal(size=(k, m)) * (1.0 + 2.0 * (i % 2)))
        b = A @ u_star - np.where(rng.random(k) < 0.6, 0.0, rng.uniform(0.0, 1.0, k))
        lo = np.where(rng.random(m) < 0.7, u_star - rng.uniform(0.0, 1.0, m), -np.inf)
        hi = u_star + rng.uniform(0.0, 1.0, m)
        u_ref = rng.normal(size=m) * 3.0
        u, mult, st = _solve(W, u_ref, A, b, lo, hi)
        assert st == nq.OPTIMAL, i
        worst = max(worst, _kkt_violation(W, u_ref, A, b, lo, hi, u, mult))
    assert worst <= KKT_TOL, f"KKT violated by {worst:.3g}"


def test_row_scales_1e8_do_not_change_the_answer():
    """Each row multiplied by ``10^U(-8, 8)`` (and ``W`` by ``10^U(-6, 6)``): same problem, same ``u`` to 1e-12."""
    rng = np.random.default_rng(41)
    worst = 0.0
    for i in range(600):
        m, k = int(rng.integers(2, 5)), int(rng.integers(1, 31))
        W, u_ref, A, b, lo, hi = _random_feasible(rng, m, k, full_w=bool(i % 2), inf_bounds=i % 3 == 0)
        u0, st0 = nq.solve_qp_checked(W, u_ref, A, b, lo, hi)
        sc = 10.0 ** rng.uniform(-8, 8, k)
        u1, st1 = nq.solve_qp_checked(W * 10.0 ** rng.uniform(-6, 6), u_ref, A * sc[:, None], b * sc, lo, hi)
        assert st0 == st1 == nq.OPTIMAL
        worst = max(worst, float(np.max(np.abs(u1 - u0)) / (1.0 + np.max(np.abs(u0)))))
    assert worst <= 1e-12, f"{worst:.3g}"


def test_rows_kernel_solves_each_row():
    """``solve_qp_rows`` (prange) gives, row by row, the single-problem answer; mixed feasible / infeasible."""
    rng = np.random.default_rng(7)
    m, k, R = 3, 12, 200
    W = np.diag([1.0, 2.0, 0.5])
    U = rng.normal(size=(R, m)) * 3
    A = rng.normal(size=(R, k, m))
    b = rng.normal(size=(R, k)) * 2.0
    lo, hi = -np.ones(m), np.ones(m)
    u, st = nq.solve_qp_rows_checked(W, U, A, b, lo, hi)
    assert u.shape == (R, m) and st.shape == (R,)
    assert {0, 1} <= set(st.tolist())
    for i in range(R):
        ui, si = nq.solve_qp_checked(W, U[i], A[i], b[i], lo, hi)
        assert si == st[i]
        np.testing.assert_array_equal(u[i], ui)
        ref = solve_daqp(W, U[i], A[i], b[i], lo, hi)
        assert ref.status == ("optimal" if si == 0 else "infeasible")
        if si == 0:
            np.testing.assert_allclose(ui, ref.u, rtol=0, atol=1e-7)


def test_workspace_reused_across_problems():
    """One :func:`qp_workspace` sized for the largest ``K`` serves every smaller problem (stale contents do not
    leak between calls); a workspace that is too small gives status 2, not a wrong answer."""
    rng = np.random.default_rng(13)
    m = 4
    fws, iws = nq.qp_workspace(m, 30)
    fws[:] = np.nan  # stale garbage must not matter
    iws[:] = -7
    for i in range(300):
        k = int(rng.integers(1, 31))
        W, u_ref, A, b, lo, hi = _random_feasible(rng, m, k, full_w=bool(i % 2), inf_bounds=i % 3 == 0)
        u, mult = np.empty(m), np.empty(k)
        st = nq.solve_qp_ws(W, u_ref, A, b, lo, hi, nq.FEAS_REL, nq.DEP_TOL, nq.default_max_iter(k, m), u, mult,
                            fws, iws)
        u1, mult1, st1 = _solve(W, u_ref, A, b, lo, hi)
        assert st == st1 == nq.OPTIMAL
        np.testing.assert_array_equal(u, u1)
        np.testing.assert_array_equal(mult, mult1)
    small_f, small_i = nq.qp_workspace(m, 3)
    W, u_ref, A, b, lo, hi = _random_feasible(rng, m, 10, full_w=True, inf_bounds=False)
    st = nq.solve_qp_ws(W, u_ref, A, b, lo, hi, nq.FEAS_REL, nq.DEP_TOL, 100, np.empty(m), np.empty(10), small_f,
                        small_i)
    assert st == nq.ERROR


def _lp_margin(A, b, lo, hi) -> float:
    """``max t`` s.t. ``A_j u - t |A_j| >= b_j``, ``lo <= u <= hi``, ``t <= 1``: > 0 feasible, < 0 infeasible."""
    k, m = A.shape
    nrm = np.linalg.norm(A, axis=1)
    c = np.zeros(m + 1)
    c[-1] = -1.0
    A_ub = np.hstack([-A, nrm[:, None]])
    bounds = [(lo[i] if np.isfinite(lo[i]) else None, hi[i] if np.isfinite(hi[i]) else None) for i in range(m)]
    res = linprog(c, A_ub=A_ub, b_ub=-b, bounds=bounds + [(None, 1.0)], method="highs")
    assert res.status == 0
    return float(res.x[-1])


def test_infeasibility_verdict_agrees_with_lp():
    rng = np.random.default_rng(21)
    seen = {0: 0, 1: 0}
    for i in range(1500):
        m, k = int(rng.integers(2, 5)), int(rng.integers(1, 31))
        Q = rng.normal(size=(m, m))
        W = Q @ Q.T + 0.3 * np.eye(m) if i % 2 else np.diag(rng.uniform(0.2, 3.0, m))
        A = rng.normal(size=(k, m)) * 10.0 ** rng.uniform(-1, 1, (k, 1))
        lo, hi = -rng.uniform(0.5, 3.0, m), rng.uniform(0.5, 3.0, m)
        if i % 4 == 0:
            lo[0], hi[-1] = -np.inf, np.inf
        b = A @ rng.uniform(-1, 1, m) + rng.normal(size=k) * np.abs(A).sum(axis=1) * 0.7
        t = _lp_margin(A, b, lo, hi)
        if abs(t) < 1e-6:
            continue
        u, st = nq.solve_qp_checked(W, rng.normal(size=m), A, b, lo, hi)
        assert st == (0 if t > 0 else 1), (i, t, st)
        assert np.all(np.isfinite(u)) and np.all(u >= lo) and np.all(u <= hi)
        seen[st] += 1
    assert min(seen.values()) >= 200, seen


# ------------------------------------------------------------------------------------------------ least violation


def _check_least_violation(problems: list) -> None:
    worst_v = worst_u = 0.0
    for W, u_ref, A, b, lo, hi in problems:
        u, st = nq.least_violation_checked(W, u_ref, A, b, lo, hi)
        ref = solve_least_violation_exact(W, u_ref, A, b, lo, hi)
        assert st == nq.INFEASIBLE and ref.status == "infeasible"
        assert np.all(np.isfinite(u)) and np.all(u >= lo) and np.all(u <= hi)
        ours, theirs = _viol(A, b, u), _viol(A, b, ref.u)
        worst_v = max(worst_v, (ours - theirs) / max(theirs, 1e-300))
        worst_u = max(worst_u, float(np.max(np.abs(u - ref.u) / (hi - lo))))
    # test_fallback's tolerance: never worse than the reference minimum by more than 1e-6 relative
    assert worst_v <= 1e-6, f"violation {worst_v:.3g} relative above solve_least_violation_exact"
    # the tie-break picks the same minimiser
    assert worst_u <= 1e-7, f"u differs from solve_least_violation_exact by {worst_u:.3g} of the box"


def _viol(A, b, u) -> float:
    return float(np.sum(np.maximum(b - A @ u, 0.0) ** 2))


@pytest.mark.parametrize("model_name", ["quadrotor", "unicycle"])
def test_least_violation_on_filter_problems(model_name):
    test_fallback = pytest.importorskip("test_fallback", reason="reuses tests/test_fallback.py (needs cvxpy)")
    _check_least_violation(test_fallback._filter_problems(model_name, 150, seed=23))


def test_least_violation_on_ill_conditioned_problems():
    test_fallback = pytest.importorskip("test_fallback", reason="reuses tests/test_fallback.py (needs cvxpy)")
    _check_least_violation(test_fallback._synthetic_problems(700, seed=29))


@pytest.mark.parametrize("full_w", [False, True])
def test_least_violation_tie_break_nearest_reference(full_w):
    """``u_0 >= 5`` (twice, scaled) in ``[-1, 1]^2``: minimisers ``{1} x [-1, 1]``; nearest ``u_ref`` in ``W``."""
    W = np.array([[2.0, 0.6], [0.6, 1.0]]) if full_w else np.diag([2.0, 0.5])
    A = np.array([[1.0, 0.0], [3.0, 0.0]])
    b = np.array([5.0, 15.0])
    lo, hi = -np.ones(2), np.ones(2)
    for u_ref in (np.array([0.0, 0.3]), np.array([-2.0, -0.8]), np.array([0.5, 4.0])):
        u, st = nq.least_violation_checked(W, u_ref, A, b, lo, hi)
        u1 = np.clip(u_ref[1] - W[0, 1] * (1.0 - u_ref[0]) / W[1, 1], -1.0, 1.0)
        np.testing.assert_allclose(u, [1.0, u1], rtol=0, atol=1e-9)
        assert st == nq.INFEASIBLE


def test_least_violation_unbounded_inputs():
    """No box: opposite half-spaces; the minimiser set is a slab; the answer is its point nearest ``u_ref``."""
    rng = np.random.default_rng(3)
    for _ in range(20):
        a = rng.normal(size=3)
        a /= np.linalg.norm(a)
        A = np.vstack([a, -a]) * 10.0 ** rng.uniform(-1, 2)
        b = np.array([1.0, 1.0]) * np.abs(A[0]).sum()  # a.u >= c and -a.u >= c: best a.u = 0
        u_ref = rng.normal(size=3)
        u, st = nq.least_violation_checked(np.eye(3), u_ref, A, b)
        assert st == nq.INFEASIBLE
        np.testing.assert_allclose(u, u_ref - a * (a @ u_ref), rtol=0, atol=1e-9)


def test_least_violation_rows_kernel():
    test_fallback = pytest.importorskip("test_fallback", reason="reuses tests/test_fallback.py (needs cvxpy)")
    probs = [p for p in test_fallback._synthetic_problems(200, seed=31) if p[2].shape[1] == 3]
    K = max(p[2].shape[0] for p in probs)
    R = len(probs)
    W = probs[0][0]
    lo, hi = probs[0][4], probs[0][5]
    U = np.array([p[1] for p in probs])
    A = np.zeros((R, K, 3))
    b = np.full((R, K), -np.inf)  # padding rows are inert
    for i, p in enumerate(probs):
        A[i, : p[2].shape[0]] = p[2]
        b[i, : p[3].shape[0]] = p[3]
    u, st = nq.least_violation_rows_checked(W, U, A, b, lo, hi)
    assert np.all(st == nq.INFEASIBLE)
    for i, p in enumerate(probs):
        ref = solve_least_violation_exact(W, p[1], p[2], p[3], lo, hi)
        assert _viol(p[2], p[3], u[i]) <= _viol(p[2], p[3], ref.u) * (1 + 1e-6)
        np.testing.assert_allclose(u[i], ref.u, rtol=0, atol=1e-7 * float(np.max(hi - lo)))


# ------------------------------------------------------------------------------------------------ degenerate rows


def _base_problem():
    W = np.array([[2.0, 0.3, 0.0], [0.3, 1.0, 0.1], [0.0, 0.1, 0.5]])
    A = np.array([[1.0, 1.0, 0.0], [0.0, 1.0, -1.0], [-1.0, 0.5, 0.2]])
    b = np.array([1.5, 0.4, -1.0])
    u_ref = np.array([-0.5, 0.0, 0.8])
    lo, hi = np.array([-2.0, -2.0, -np.inf]), np.array([2.0, 0.6, np.inf])
    return W, u_ref, A, b, lo, hi


def test_degenerate_rows_give_the_clean_answer():
    W, u_ref, A, b, lo, hi = _base_problem()
    u0, st0 = nq.solve_qp_checked(W, u_ref, A, b, lo, hi)
    assert st0 == 0
    assert np.sum(A @ u0 - b < 1e-9) >= 2  # a non-trivial active set
    variants = {
        "duplicates": (np.vstack([A, A, A[:1]]), np.concatenate([b, b, b[:1]])),
        "parallel, looser": (np.vstack([A, 2.0 * A[:2]]), np.concatenate([b, 2.0 * b[:2] - 1.0])),
        "zero row, b <= 0": (np.vstack([A, np.zeros((2, 3))]), np.concatenate([b, [0.0, -3.0]])),
        "inert -inf rows": (np.vstack([A, [[5.0, -1.0, 2.0]]]), np.concatenate([b, [-np.inf]])),
        "scaled 1e-8": (A * np.array([[1e-8], [1.0], [1.0]]), b * np.array([1e-8, 1.0, 1.0])),
        "scaled 1e8": (A * np.array([[1.0], [1e8], [1.0]]), b * np.array([1.0, 1e8, 1.0])),
        "scaled both": (A * np.array([[1e-8], [1e8], [1e4]]), b * np.array([1e-8, 1e8, 1e4])),
    }
    for name, (A2, b2) in variants.items():
        u, st = nq.solve_qp_checked(W, u_ref, A2, b2, lo, hi)
        assert st == 0, name
        np.testing.assert_allclose(u, u0, rtol=0, atol=1e-12, err_msg=name)


def test_degenerate_rows_infeasible_cases():
    W, u_ref, A, b, lo, hi = _base_problem()
    cases = {
        "zero row, b > 0": (np.vstack([A, np.zeros(3)]), np.concatenate([b, [1e-3]])),
        "opposite parallel rows": (np.vstack([A, -A[0]]), np.concatenate([b, [-b[0] + 1e-3]])),
        "beyond the box": (np.vstack([A, [0.0, 1.0, 0.0]]), np.concatenate([b, [0.6 + 1e-6]])),
    }
    for name, (A2, b2) in cases.items():
        u, st = nq.solve_qp_checked(W, u_ref, A2, b2, lo, hi)
        assert st == nq.INFEASIBLE, name
        np.testing.assert_array_equal(u, np.clip(u_ref, lo, hi), err_msg=name)
    # without a box the verdict comes from a dependent row with r <= 0 alone (q < m active rows)
    rng = np.random.default_rng(47)
    for _ in range(200):
        a = rng.normal(size=3) * 10.0 ** rng.uniform(-3, 3)
        c = rng.normal(size=(2, 3))
        A2 = np.vstack([a, c[0], -2.0 * a, c[1]])
        b2 = np.array([1.0, -50.0, 1e-6 * abs(a).sum(), -50.0])  # a.u >= 1 and a.u <= -5e-7 |a|_1
        u, st = nq.solve_qp_checked(W, rng.normal(size=3) * 0.1, A2, b2)
        assert st == nq.INFEASIBLE
    # exactly touching the box edge is feasible
    u, st = nq.solve_qp_checked(W, u_ref, np.vstack([A, [0.0, 1.0, 0.0]]), np.concatenate([b, [0.6]]), lo, hi)
    assert st == 0 and u[1] == 0.6


def test_feasible_reference_returned_as_is_and_only_then():
    W, u_ref, A, b, lo, hi = _base_problem()
    u_in = np.array([1.0, 0.5, -0.2])
    b_tight = A @ u_in  # u_in meets every row with equality
    u, st = nq.solve_qp_checked(W, u_in, A, b_tight, lo, hi)
    assert st == 0 and np.array_equal(u, u_in)
    for j in range(3):  # one row violated by 1e-9 relative: u must move onto it
        b2 = b_tight.copy()
        b2[j] += 1e-9 * (abs(b2[j]) + np.abs(A[j]) @ np.abs(u_in))
        u, st = nq.solve_qp_checked(W, u_in, A, b2, lo, hi)
        assert st == 0
        assert np.all(A @ u - b2 >= -1e-14 * (np.abs(b2) + np.abs(A) @ np.abs(u)))
        assert not np.array_equal(u, u_in)
    u, st = nq.solve_qp_checked(W, np.array([1.0, 0.6 + 1e-15, -0.2]), A, b_tight - 1.0, lo, hi)  # above hi
    assert st == 0 and u[1] == 0.6


def test_fixed_coordinate_and_no_rows():
    W = np.diag([1.0, 3.0])
    u, st = nq.solve_qp_checked(W, np.array([2.0, -5.0]), np.zeros((0, 2)), np.zeros(0), [-1.0, 0.5], [1.0, 0.5])
    assert st == 0
    np.testing.assert_array_equal(u, [1.0, 0.5])
    u, st = nq.solve_qp_checked(W, np.array([0.3, 0.2]), np.array([[1.0, 1.0]]), np.array([1.5]), [-1.0, 0.5],
                                [1.0, 0.5])
    assert st == 0
    np.testing.assert_allclose(u, [1.0, 0.5], rtol=0, atol=1e-15)


def test_least_violation_workspace_reused():
    """:func:`lv_workspace` sized for the largest ``K`` serves every problem; garbage in it does not leak; too small
    gives status 2 with a finite point in the box."""
    test_fallback = pytest.importorskip("test_fallback", reason="reuses tests/test_fallback.py (needs cvxpy)")
    probs = [p for p in test_fallback._synthetic_problems(120, seed=37) if p[2].shape[1] == 3]
    fws, iws = nq.lv_workspace(3, max(p[2].shape[0] for p in probs))
    fws[:] = np.nan
    iws[:] = -3
    for W, u_ref, A, b, lo, hi in probs:
        u = np.empty(3)
        st = nq.least_violation_ws(W, u_ref, A, b, lo, hi, nq.FEAS_REL, nq.DEP_TOL, 500, u, fws, iws)
        u1, st1 = nq.least_violation(W, u_ref, A, b, lo, hi, nq.FEAS_REL, nq.DEP_TOL, 500)
        assert st == st1 == nq.INFEASIBLE
        np.testing.assert_array_equal(u, u1)
    W, u_ref, A, b, lo, hi = probs[0]
    small_f, small_i = nq.lv_workspace(3, 1)
    u = np.empty(3)
    assert nq.least_violation_ws(W, u_ref, A, b, lo, hi, nq.FEAS_REL, nq.DEP_TOL, 500, u, small_f, small_i) == 2
    assert np.all(np.isfinite(u)) and np.all(u >= lo) and np.all(u <= hi)


def test_least_violation_degenerate_rows():
    """Duplicated, inert and uniformly rescaled rows: the minimiser of ``V`` does not change."""
    W = np.diag([1.0, 2.0])
    A = np.array([[1.0, 0.0], [-1.0, -1.0], [0.0, 1.0]])
    b = np.array([2.0, 1.5, 0.5])
    lo, hi = -np.ones(2), np.ones(2)
    u0, st = nq.least_violation_checked(W, np.zeros(2), A, b, lo, hi)
    assert st == nq.INFEASIBLE
    ref = solve_least_violation_exact(W, np.zeros(2), A, b, lo, hi)
    np.testing.assert_allclose(u0, ref.u, rtol=0, atol=1e-10)
    for A2, b2 in (
        (np.vstack([A, A]), np.concatenate([b, b])),
        (np.vstack([A, np.zeros((1, 2)), [[3.0, 3.0]]]), np.concatenate([b, [4.0, -np.inf]])),
        (A * 1e-8, b * 1e-8),  # a common scale of all rows does not move the minimiser
        (A * 1e8, b * 1e8),
    ):
        u, st = nq.least_violation_checked(W, np.zeros(2), A2, b2, lo, hi)
        assert st == nq.INFEASIBLE
        np.testing.assert_allclose(u, u0, rtol=0, atol=1e-9)


# ------------------------------------------------------------------------------------------------ never NaN


def test_bad_data_inside_kernels_gives_finite_error():
    """Called directly (no validation): NaN data, W not positive definite, too few iterations -> status 2, finite u."""
    W, u_ref, A, b, lo, hi = _base_problem()
    args = (nq.FEAS_REL, nq.DEP_TOL, 100)
    A_nan = A.copy()
    A_nan[1, 1] = np.nan
    for W_, u_, A_, b_ in ((W, u_ref, A_nan, b), (-W, u_ref, A, b), (W, np.array([np.nan, 0.0, 1.0]), A, b),
                           (W, u_ref, A, np.array([np.nan, 0.0, 0.0]))):
        for kernel in (nq.solve_qp, nq.least_violation):
            u, st = kernel(W_, u_, A_, b_, lo, hi, *args)
            assert st == nq.ERROR, kernel
            assert np.all(np.isfinite(u)) and np.all(u >= lo) and np.all(u <= hi)
    u, st = nq.solve_qp(W, u_ref, A, b, lo, hi, nq.FEAS_REL, nq.DEP_TOL, 1)
    assert st == nq.ERROR and np.array_equal(u, np.clip(u_ref, lo, hi))


def test_checked_entry_points_validate():
    W, u_ref, A, b, lo, hi = _base_problem()
    with pytest.raises(C3BFInputError, match="A: expected shape"):
        nq.solve_qp_checked(W, u_ref, A[:, :2], b, lo, hi)
    with pytest.raises(C3BFInputError, match="b: expected"):
        nq.least_violation_checked(W, u_ref, A, np.array([np.nan, 0.0, 0.0]), lo, hi)
    with pytest.raises(C3BFInputError, match="positive definite"):
        nq.solve_qp_checked(np.diag([1.0, 0.0, 1.0]), u_ref, A, b, lo, hi)
    with pytest.raises(C3BFInputError, match="lo <= hi"):
        nq.solve_qp_checked(W, u_ref, A, b, np.zeros(3), [1.0, -1.0, 1.0])
    with pytest.raises(C3BFInputError, match="U: expected shape"):
        nq.solve_qp_rows_checked(W, u_ref, A[None], b[None], lo, hi)
    with pytest.raises(ValueError):  # C3BFInputError is a ValueError
        nq.solve_qp_checked(W, u_ref, A, b[:2], lo, hi)


# ------------------------------------------------------------------------------------------------ line search


def test_exact_line_search_is_the_minimiser():
    """``argmin_{0 <= t <= tmax} sum max(0, r - t q)^2 + c2 t^2 - 2 c1 t``: interior roots have ``phi' = 0``
    and no point of a fine grid or of a bounded scalar search is lower."""
    from scipy.optimize import minimize_scalar

    rng = np.random.default_rng(53)
    for i in range(400):
        k = int(rng.integers(1, 40))
        r = rng.normal(size=k)
        q = rng.normal(size=k)
        q[rng.random(k) < 0.15] = 0.0
        if i % 3 == 0:
            r[: k // 2] = r[0]  # repeated breakpoints
            q[: k // 2] = q[0]
        c2 = 0.0 if i % 2 else rng.uniform(0, 1e-3)
        c1 = 0.0 if i % 2 else rng.normal() * 1e-3
        tmax = np.inf if i % 4 == 0 else float(rng.uniform(0.01, 5.0))
        bp = np.empty(k)
        t = nq._line_search(r, q, k, tmax, c1, c2, bp)

        def phi(s):
            return float(np.sum(np.maximum(r - s * q, 0.0) ** 2) + c2 * s * s - 2.0 * c1 * s)

        def slope(s):  # -phi'(s) / 2
            return float(q @ np.maximum(r - s * q, 0.0) + c1 - c2 * s)

        assert 0.0 <= t <= tmax
        scale = 1.0 + float(np.abs(q) @ np.abs(r))
        if 0.0 < t < tmax:
            assert abs(slope(t)) <= 1e-12 * scale, (i, slope(t))
        hi = tmax if np.isfinite(tmax) else 10.0 * (1.0 + t)
        grid = np.linspace(0.0, hi, 2001)
        best = minimize_scalar(phi, bounds=(0.0, hi), method="bounded", options={"xatol": 1e-12}).fun
        assert phi(t) <= min(min(phi(s) for s in grid), best) + 1e-13 * (1.0 + phi(0.0)), i


def test_singular_ratio_matches_svd():
    """The rank test of the tie-break stage: ``sigma_min / sigma_max`` as numpy's SVD, down to 1e-10."""
    rng = np.random.default_rng(59)
    for i in range(300):
        m = int(rng.integers(1, 7))
        n = int(rng.integers(m, 40))
        U, _ = np.linalg.qr(rng.normal(size=(n, m)))
        V, _ = np.linalg.qr(rng.normal(size=(m, m)))
        sv = 10.0 ** rng.uniform(-10, 0, m)
        sv[0] = 1.0
        if i % 5 == 0 and m > 1:
            sv[-1] = 0.0
        M = (U * sv) @ V.T * 10.0 ** rng.uniform(-5, 5)
        ref = np.linalg.svd(M, compute_uv=False)
        got = nq._singular_ratio(M.copy(), n, m)
        want = ref[-1] / ref[0]
        assert abs(got - want) <= 1e-6 * want + 1e-15, (i, got, want)
