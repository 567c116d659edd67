"""The independent reference solvers of tests/_reference.py, checked once against cvxpy.

The core filter tests (test_filter.py, test_fallback.py) use tests/_reference.py so that
they run without cvxpy; this module checks the reference itself against cvxpy + Clarabel
where cvxpy is installed (the ``baselines`` extra) and skips with that reason otherwise.
"""

from __future__ import annotations

import numpy as np
import pytest

from _reference import reference_least_violation, reference_qp, violation



def _cvxpy():
    return pytest.importorskip("cvxpy", reason="cvxpy (extra 'baselines') is not installed: reference not cross-checked")


def _problem(rng, m, k, bounded, feasible=True):
    Q = rng.normal(size=(m, m))
    W = Q @ Q.T + 0.3 * np.eye(m)
    A = rng.normal(size=(k, m)) * 10.0 ** rng.uniform(-1, 1, (k, 1))
    lo, hi = (-rng.uniform(0.5, 3, m), rng.uniform(0.5, 3, m)) if bounded else (None, None)
    inner = rng.uniform(-0.4, 0.4, m) if bounded else rng.normal(size=m)
    b = A @ inner - (rng.uniform(0, 1, k) if feasible else -rng.uniform(2, 8, k) * np.abs(A).sum(axis=1))
    return W, rng.normal(size=m) * 3, A, b, lo, hi


def test_reference_qp_agrees_with_cvxpy():
    cp = _cvxpy()

    rng = np.random.default_rng(2024)
    for trial in range(60):
        m, k = int(rng.integers(1, 5)), int(rng.integers(1, 7))
        W, u_ref, A, b, lo, hi = _problem(rng, m, k, bounded=trial % 2 == 0)
        u = cp.Variable(m)
        cons = [A @ u >= b] + ([u >= lo, u <= hi] if lo is not None else [])
        prob = cp.Problem(cp.Minimize(cp.quad_form(u - u_ref, cp.psd_wrap(W))), cons)
        prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
        ours = reference_qp(W, u_ref, A, b, lo, hi)
        if prob.status == "infeasible":
            assert ours is None
        else:
            assert prob.status == "optimal"
            np.testing.assert_allclose(ours, u.value, atol=1e-6 * (1 + np.abs(u.value).max()))


@pytest.mark.filterwarnings("ignore:Solution may be inaccurate")
def test_reference_least_violation_agrees_with_cvxpy():
    cp = _cvxpy()

    rng = np.random.default_rng(7)
    for trial in range(40):
        m, k = int(rng.integers(1, 5)), int(rng.integers(2, 30))
        _, _, A, b, lo, hi = _problem(rng, m, k, bounded=trial % 4 != 0, feasible=False)
        # cvxpy on the problem rescaled as the old cvxpy reference did: box -> [-1, 1]^m, data / its largest entry
        c, r = ((lo + hi) / 2, (hi - lo) / 2) if lo is not None else (np.zeros(m), np.ones(m))
        As, bs = A * r, b - A @ c
        sc = max(np.abs(As).max(), np.abs(bs).max())
        v, slack = cp.Variable(m), cp.Variable(k)
        cons = [As / sc @ v + slack >= bs / sc, slack >= 0] + ([v >= -1, v <= 1] if lo is not None else [])
        prob = cp.Problem(cp.Minimize(cp.sum_squares(slack)), cons)
        try:
            prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-13, tol_gap_rel=1e-13, tol_feas=1e-12, max_iter=400)
        except cp.error.SolverError:  # the tight tolerances are not always reachable
            prob.solve(solver=cp.CLARABEL)
        u_theirs = c + r * v.value
        theirs = violation(A, b, np.clip(u_theirs, lo, hi) if lo is not None else u_theirs)
        ours, u_ours = reference_least_violation(A, b, lo, hi)
        assert ours == pytest.approx(violation(A, b, u_ours), rel=1e-12)
        if lo is not None:
            assert np.all(u_ours >= lo) and np.all(u_ours <= hi)
        assert abs(ours - theirs) <= 1e-7 * theirs + 1e-12, (trial, ours, theirs)


def test_reference_qp_on_problems_solved_by_hand():
    """Known minimisers (no cvxpy needed): projection on a half-plane, a box corner, infeasibility."""
    W = np.diag([1.0, 4.0])
    a, b = np.array([1.0, 2.0]), 3.0
    u = reference_qp(W, np.zeros(2), a[None], [b])
    lam = b / (a @ np.linalg.solve(W, a))
    np.testing.assert_allclose(u, lam * np.linalg.solve(W, a), atol=1e-12)
    # reference already feasible: unchanged
    np.testing.assert_allclose(reference_qp(W, [5.0, 5.0], a[None], [b]), [5.0, 5.0])
    # u_0 >= 2 with u in [-1, 1]^2: infeasible
    assert reference_qp(np.eye(2), np.zeros(2), [[1.0, 0.0]], [2.0], -np.ones(2), np.ones(2)) is None
    # minimiser of |u - (2, -3)|^2 on {u_0 + u_1 >= 1.5} in [-1, 1]^2: (1, 0.5), u_0 at its bound
    np.testing.assert_allclose(
        reference_qp(np.eye(2), [2.0, -3.0], [[1.0, 1.0]], [1.5], -np.ones(2), np.ones(2)), [1.0, 0.5], atol=1e-12
    )


def test_reference_least_violation_on_problems_solved_by_hand():
    # u >= 5 and 3 u >= 15 with u in [-1, 1]: V(1) = 16 + 144
    val, u = reference_least_violation([[1.0], [3.0]], [5.0, 15.0], [-1.0], [1.0])
    assert val == pytest.approx(160.0, rel=1e-12) and u == pytest.approx([1.0])
    # u >= 1 and -u >= 1 (no box): minimiser 0, V = 2
    val, u = reference_least_violation([[1.0], [-1.0]], [1.0, 1.0])
    assert val == pytest.approx(2.0, rel=1e-9) and abs(u[0]) < 1e-6
