"""The dedicated two-input exact least violation :func:`c3bf._numba.lv2.least_violation_2`.

It solves the problem of the general-``m`` solver (:func:`c3bf._numba.qp.least_violation_ws_general`, kept as
the reference): a minimiser of ``V(u) = sum_j max(0, b_j - A_j u)^2`` over the box, the one nearest
``u_ref`` in the ``W`` metric among the minimisers.  On thousands of random two-input problems (1-60 rows;
feasible in the box and infeasible; parallel, anti-parallel and near-parallel rows; row norms over 12
decades; rank-one violated sets where the tie-break decides; finite, half-infinite, infinite and
degenerate boxes; inert ``-inf`` and zero rows; diagonal and full ``W``) both give the same status, the
same ``V`` to 1e-9 relative and the same ``u`` to 1e-7 of the problem's scale; a subset agrees with the
NumPy :func:`c3bf.qp.solve_least_violation_exact`.  Known tie-breaks, the error paths and the dispatch of
``least_violation_ws`` (every caller of the compiled fallback gets the two-input solver) are checked
directly.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("numba", reason="the compiled kernels need numba (extra 'fast')")

from c3bf.qp import solve_least_violation_exact  # noqa: E402
from c3bf._numba import lv2  # noqa: E402
from c3bf._numba import qp as nq  # noqa: E402

FREL, DEP = nq.FEAS_REL, nq.DEP_TOL


def _viol(A, b, u) -> float:
    live = b > -np.inf
    return float(np.sum(np.maximum(b[live] - A[live] @ u, 0.0) ** 2))


def _both(W, u_ref, A, b, lo, hi):
    """``(u, status)`` of the two-input solver and of the general one, each on a fresh workspace."""
    K = A.shape[0]
    out = []
    for kernel in (lv2.least_violation_2, nq.least_violation_ws_general):
        fws, iws = nq.lv_workspace(2, K)
        u = np.full(2, np.nan)
        st = kernel(W, u_ref, A, b, lo, hi, FREL, DEP, nq.default_max_iter(K, 2), u, fws, iws)
        out.append((u, int(st)))
    return out


def _random_w(rng, full: bool) -> np.ndarray:
    if full:
        Q = rng.normal(size=(2, 2))
        return Q @ Q.T + 0.2 * np.eye(2)
    return np.diag(rng.uniform(0.1, 5.0, 2))


def _random_box(rng, kind: int):
    lo, hi = -rng.uniform(0.2, 4.0, 2), rng.uniform(0.2, 4.0, 2)
    if kind == 1:  # one coordinate unbounded (both sides)
        i = int(rng.integers(2))
        lo[i], hi[i] = -np.inf, np.inf
    elif kind == 2:  # no box at all
        lo, hi = np.full(2, -np.inf), np.full(2, np.inf)
    elif kind == 3:  # half-infinite coordinates, +-1e30 meaning "none"
        lo[0] = -1e30
        hi[1] = np.inf
    elif kind == 4:  # a fixed coordinate
        i = int(rng.integers(2))
        lo[i] = hi[i] = rng.uniform(-1.0, 1.0)
    return lo, hi


def _random_problem(rng, i: int):
    """One two-input problem; ``i`` cycles through the kinds of rows, boxes and weights."""
    K = int(rng.integers(1, 61)) if i % 5 else int(rng.integers(1, 6))
    W = _random_w(rng, i % 2 == 1)
    lo, hi = _random_box(rng, i % 5 if i % 7 else 0)
    A = rng.normal(size=(K, 2))
    kind = i % 9
    if kind == 1 and K >= 2:  # parallel and anti-parallel copies (rank-one violated sets)
        for j in range(1, K, 2):
            A[j] = A[j - 1] * rng.choice([-3.0, -1.0, 0.5, 2.0])
    elif kind == 2:  # every row along one direction: V is constant along a line, the tie-break decides
        a = rng.normal(size=2)
        A = np.outer(rng.choice([-1.0, 1.0], K) * rng.uniform(0.1, 3.0, K), a)
    elif kind == 3 and K >= 2:  # near-parallel rows
        A[1::2] = A[0:-1:2] * (1.0 + 1e-9 * rng.normal(size=(K // 2, 2)))
    elif kind == 4:  # row norms 1e-6 .. 1e6
        A *= 10.0 ** rng.uniform(-6, 6, (K, 1))
    elif kind == 5:  # column scales over 4 decades
        A *= 10.0 ** rng.uniform(-2, 2, 2)
    # right-hand sides around a random point: infeasible or feasible in the box
    box_lo = np.where(np.isfinite(lo) & (lo > -1e29), lo, -3.0)
    box_hi = np.where(np.isfinite(hi) & (hi < 1e29), hi, 3.0)
    x0 = rng.uniform(box_lo, box_hi)
    spread = np.abs(A).sum(axis=1)
    if i % 4 == 3:  # feasible somewhere in the box (V = 0 on a polygon)
        b = A @ x0 - spread * rng.uniform(0.0, 1.0, K)
    else:
        b = A @ x0 + spread * rng.normal(size=K) * rng.uniform(0.1, 2.0)
    if i % 6 == 5 and K >= 3:  # masked and zero rows
        b[rng.integers(K)] = -np.inf
        j = int(rng.integers(K))
        A[j] = 0.0
        b[j] = rng.choice([-1.0, 0.0, 1.0])
    u_ref = rng.normal(size=2) * 3.0
    return W, u_ref, A, b, lo, hi


def _scale(u_ref, A, b, lo, hi, u) -> float:
    """The size against which ``u`` is compared: the box where finite, else ``|u|``, ``|u_ref|``, 1."""
    fin = np.isfinite(lo) & np.isfinite(hi) & (lo > -1e29) & (hi < 1e29)
    s = [1.0, float(np.max(np.abs(u))), float(np.max(np.abs(u_ref)))]
    if np.any(fin):
        s.append(float(np.max((hi - lo)[fin])))
    return max(s)


def _tiny(A, b, lo, hi) -> float:
    """Absolute slack on ``V``: rounding of the scaled problem, ``(1e-10 sigma)^2``, ``sigma`` the largest term.

    Both solvers stop when the projected gradient of the scaled ``V`` is below ``1e-15``: rows ten decades
    smaller than the largest can stay violated by that much (in units of the largest term).
    """
    live = b > -np.inf
    fin = np.isfinite(lo) & np.isfinite(hi) & (lo > -1e29) & (hi < 1e29)
    half = max([1.0] + [float(np.max(0.5 * (hi - lo)[fin]))] if np.any(fin) else [1.0])
    sig = max(1.0, float(np.max(np.abs(b[live]), initial=0.0)), float(np.max(np.abs(A), initial=0.0)) * half)
    return (1e-10 * sig) ** 2


def _flat(A, b, u, v) -> float:
    """How far (/1e-7) a minimiser moves within the rounding of ``V``: ``sqrt(1e-14 V / lambda_min) / 1e-7``.

    With large residuals ``V`` is flat to rounding over ``|du|^2 lambda_min <= 1e-14 V`` around a unique
    minimiser (``lambda_min`` of ``A_J^T A_J``, ``J`` the violated rows); 0 where the violated rows do not
    have full rank (the tie-break decides there, to the common tolerance).
    """
    live = b > -np.inf
    r = b[live] - A[live] @ u
    AJ = A[live][r > 1e-9 * (np.abs(b[live]) + np.abs(A[live]) @ np.abs(u))]
    if AJ.shape[0] < 2:
        return 0.0
    ev = np.linalg.eigvalsh(AJ.T @ AJ)
    if not ev[0] > 1e-12 * ev[1]:
        return 0.0
    return float(np.sqrt(1e-14 * v / ev[0])) / 1e-7


def test_random_problems_match_the_general_solver():
    rng = np.random.default_rng(20261215)
    worst_v = worst_u = 0.0
    better = 0
    n = 3000
    for i in range(n):
        W, u_ref, A, b, lo, hi = _random_problem(rng, i)
        (u2, s2), (ug, sg) = _both(W, u_ref, A, b, lo, hi)
        assert s2 == sg, f"problem {i}: status {s2} != general {sg}"
        assert np.all(np.isfinite(u2)) and np.all(u2 >= lo) and np.all(u2 <= hi), f"problem {i}: {u2}"
        v2, vg = _viol(A, b, u2), _viol(A, b, ug)
        scale_v = max(vg, 1e-300) if vg > 0.0 else 1.0
        tiny = _tiny(A, b, lo, hi)
        worst_v = max(worst_v, (v2 - vg - tiny) / scale_v)
        assert v2 <= vg * (1.0 + 1e-9) + tiny, f"problem {i}: V {v2!r} above the general solver's {vg!r}"
        if vg <= tiny:  # V = 0 in the box: any point of the polygon, the end of each solver's own stage 1
            assert v2 <= tiny, f"problem {i}: V {v2!r} where the general solver reaches {vg!r}"
            continue
        if v2 < vg * (1.0 - 1e-9) - tiny:
            # a lower V than the reference's: its gradient test stopped it early (rows decades below the
            # largest); then the two u differ legitimately
            better += 1
            continue
        du = float(np.max(np.abs(u2 - ug))) / (_scale(u_ref, A, b, lo, hi, ug) + _flat(A, b, ug, vg))
        worst_u = max(worst_u, du)
        assert du <= 1e-7, f"problem {i}: u {u2} != general {ug} ({du:.3g} of the scale)"
    print(f"worst V {worst_v:.3g}, worst u {worst_u:.3g}, lower V than the reference on {better} of {n}")
    assert worst_v <= 1e-9 and worst_u <= 1e-7
    assert better <= n // 100, f"{better} problems where the general solver stops short: expected a few at most"


def test_filter_problems_match_the_general_solver_and_numpy():
    """The infeasible rows of the batched filter's unicycle problems (as the bench draws them)."""
    from c3bf.bench import _batch_arrays, _problems, make_model
    from c3bf.batch import BatchSafetyFilter

    args = _batch_arrays(_problems("unicycle", 10, 512, seed=1000))
    bf = BatchSafetyFilter(make_model("unicycle"), "c3bf", backend="numba")
    u, info = bf(*args)
    rows = np.nonzero(np.asarray(info.status) == "infeasible")[0]
    assert rows.size > 50
    lo, hi = np.asarray(bf.u_min, float), np.asarray(bf.u_max, float)
    for n, i in enumerate(rows):
        A = info.Lg_h[i]
        b = -(info.Lf_h[i] + bf.gamma * info.h[i])
        (u2, s2), (ug, sg) = _both(bf.W, args[1][i], A, b, lo, hi)
        assert s2 == sg == nq.INFEASIBLE
        np.testing.assert_allclose(u2, ug, rtol=0, atol=1e-9)
        np.testing.assert_allclose(u2, u[i], rtol=0, atol=1e-9)  # the batched kernel dispatches here
        if n % 4 == 0:
            ref = solve_least_violation_exact(bf.W, args[1][i], A, b, lo, hi)
            assert _viol(A, b, u2) <= _viol(A, b, ref.u) * (1 + 1e-9) + 1e-300
            np.testing.assert_allclose(u2, ref.u, rtol=0, atol=1e-7 * float(np.max(hi - lo)))


def test_random_infeasible_problems_match_numpy():
    rng = np.random.default_rng(7)
    checked = 0
    for i in range(400):
        W, u_ref, A, b, lo, hi = _random_problem(rng, i)
        if i % 4 == 3 or i % 6 == 5 or np.any(~np.isfinite(lo)) or np.any(lo == hi):
            continue  # the NumPy solver takes plain boxes and live rows
        (u2, s2), _ = _both(W, u_ref, A, b, lo, hi)
        ref = solve_least_violation_exact(W, u_ref, A, b, lo, hi)
        v2, vr = _viol(A, b, u2), _viol(A, b, ref.u)
        tiny = _tiny(A, b, lo, hi)
        assert v2 <= vr * (1 + 1e-9) + tiny, f"problem {i}: V {v2!r} above NumPy's {vr!r}"
        if vr <= tiny:  # V = 0 in the box: the answer is not defined by the tie-break (see above)
            continue
        np.testing.assert_allclose(u2, ref.u, rtol=0, atol=1e-7 * _scale(u_ref, A, b, lo, hi, ref.u))
        checked += 1
    assert checked > 80


@pytest.mark.parametrize("full_w", [False, True])
def test_tie_break_on_a_line_of_minimisers(full_w):
    """``a.u >= c`` and ``-a.u >= c`` (and a scaled pair): the minimisers are the line ``a.u = 0``.

    Inside a large box the answer is the ``W``-projection of ``u_ref`` on it,
    ``u_ref - W^{-1} a (a.u_ref) / (a^T W^{-1} a)``; the violated rows have rank one, so only the
    tie-break finds it (stage 1 stops at any point of the line).
    """
    rng = np.random.default_rng(11)
    for _ in range(50):
        W = _random_w(rng, full_w)
        a = rng.normal(size=2)
        A = np.array([a, -a, 2.5 * a, -2.5 * a])
        b = np.array([1.0, 1.0, 2.5, 2.5]) * float(np.abs(a).sum())
        u_ref = rng.normal(size=2) * 2.0
        Wi = np.linalg.inv(W)
        expect = u_ref - Wi @ a * (a @ u_ref) / (a @ Wi @ a)
        lo, hi = np.full(2, -50.0), np.full(2, 50.0)
        (u2, s2), (ug, sg) = _both(W, u_ref, A, b, lo, hi)
        assert s2 == sg == nq.INFEASIBLE
        np.testing.assert_allclose(u2, expect, rtol=0, atol=1e-9 * max(1.0, float(np.abs(expect).max())))
        np.testing.assert_allclose(u2, ug, rtol=0, atol=1e-9 * max(1.0, float(np.abs(expect).max())))


def test_tie_break_on_a_segment_at_the_box():
    """``u_0 >= 5`` in ``[-1, 1]^2`` (one violated row): minimisers ``{1} x [-1, 1]``, nearest ``u_ref`` in ``W``."""
    W = np.array([[2.0, 0.6], [0.6, 1.0]])
    A = np.array([[1.0, 0.0], [0.0, 1.0]])
    b = np.array([5.0, -10.0])
    lo, hi = -np.ones(2), np.ones(2)
    for u_ref in (np.array([0.0, 0.3]), np.array([-2.0, -0.8]), np.array([0.5, 4.0])):
        (u2, s2), _ = _both(W, u_ref, A, b, lo, hi)
        u1 = np.clip(u_ref[1] - W[0, 1] * (1.0 - u_ref[0]) / W[1, 1], -1.0, 1.0)
        np.testing.assert_allclose(u2, [1.0, u1], rtol=0, atol=1e-12)
        assert s2 == nq.INFEASIBLE


def test_feasible_in_the_box_matches_the_general_solver():
    """``V = 0`` on a polygon: a point of it, the general solver's (its warm start's: the tie-break QP, whose rows
    are loosened by ``tau``, cannot meet ``V(u2) <= V(u1) (1 + 1e-8)`` with ``V(u1) = 0``)."""
    rng = np.random.default_rng(5)
    for i in range(200):
        W = _random_w(rng, i % 2 == 0)
        K = int(rng.integers(1, 12))
        A = rng.normal(size=(K, 2))
        b = A @ rng.uniform(-0.5, 0.5, 2) - rng.uniform(0.0, 0.5, K)
        lo, hi = -np.ones(2), np.ones(2)
        u_ref = rng.normal(size=2) * 3.0
        (u2, s2), (ug, sg) = _both(W, u_ref, A, b, lo, hi)
        assert s2 == sg == nq.INFEASIBLE
        assert _viol(A, b, u2) <= _tiny(A, b, lo, hi)
        np.testing.assert_allclose(u2, ug, rtol=0, atol=1e-7)


def test_constant_violation_and_bad_data():
    W = np.eye(2)
    lo, hi = -np.ones(2), np.ones(2)
    u_ref = np.array([3.0, -0.25])
    # no live row (masked, zero): V constant, u = clip(u_ref), status infeasible
    A = np.array([[0.0, 0.0], [1.0, 2.0]])
    b = np.array([2.0, -np.inf])
    for (u2, s2), (ug, sg) in [_both(W, u_ref, A, b, lo, hi)]:
        assert s2 == sg == nq.INFEASIBLE
        np.testing.assert_array_equal(u2, [1.0, -0.25])
        np.testing.assert_array_equal(u2, ug)
    # non-finite data, W not positive definite: error, the least violating box candidate, as the general code
    A = np.array([[1.0, 0.5], [-1.0, 0.2], [0.3, -1.0]])
    b = np.array([2.0, 1.5, 1.0])
    cases = [(W, u_ref, np.where(np.arange(6).reshape(3, 2) == 3, np.nan, A), b),
             (W, u_ref, A, np.array([2.0, np.inf, 1.0])),
             (W, np.array([np.nan, 0.0]), A, b),
             (np.array([[1.0, 2.0], [2.0, 1.0]]), u_ref, A, b),
             (np.array([[0.0, 0.0], [0.0, 1.0]]), u_ref, A, b)]
    for Wc, ur, Ac, bc in cases:
        (u2, s2), (ug, sg) = _both(Wc, ur, Ac, bc, lo, hi)
        assert s2 == sg == nq.ERROR
        assert np.all(np.isfinite(u2)) and np.all(u2 >= lo) and np.all(u2 <= hi)
        np.testing.assert_array_equal(u2, ug)


def test_workspace_too_small_is_an_error():
    W, u_ref = np.eye(2), np.zeros(2)
    A = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0]])
    b = np.array([1.0, 1.0, 5.0])
    lo, hi = -np.ones(2), np.ones(2)
    nf, ni = lv2.lv2_work_sizes(3)
    u = np.empty(2)
    assert lv2.least_violation_2(W, u_ref, A, b, lo, hi, FREL, DEP, 100, u, np.empty(nf - 1), np.empty(ni, np.int64)) == 2
    assert lv2.least_violation_2(W, u_ref, A, b, lo, hi, FREL, DEP, 100, u, np.empty(nf), np.empty(ni - 1, np.int64)) == 2
    np.testing.assert_array_equal(u, [0.0, 0.0])  # clip(u_ref)
    # the dispatch keeps the general contract: a workspace too small for (2, K) is an error there too
    fws, iws = nq.lv_workspace(2, 1)
    assert nq.least_violation_ws(W, u_ref, A, b, lo, hi, FREL, DEP, 100, u, fws, iws) == 2


def test_dispatch_reaches_every_entry_point():
    """``least_violation`` / ``_into`` / ``_ws`` / ``_rows`` / ``_checked`` give the two-input solver's answer."""
    rng = np.random.default_rng(3)
    probs = [_random_problem(rng, i) for i in range(40)]
    probs = [p for p in probs if p[2].shape[0] >= 2 and np.all(np.isfinite(p[4])) and not np.any(p[4] == p[5])]
    for W, u_ref, A, b, lo, hi in probs:
        (u2, s2), _ = _both(W, u_ref, A, b, lo, hi)
        K = A.shape[0]
        u, st = nq.least_violation(W, u_ref, A, b, lo, hi, FREL, DEP, nq.default_max_iter(K, 2))
        np.testing.assert_array_equal(u, u2)
        assert st == s2
        u_c, st_c = nq.least_violation_checked(W, u_ref, A, b, lo, hi)
        np.testing.assert_array_equal(u_c, u2)
        U, st_r = nq.least_violation_rows(W, u_ref[None], A[None], b[None], lo, hi, FREL, DEP,
                                          nq.default_max_iter(K, 2))
        np.testing.assert_array_equal(U[0], u2)


def _assert_matches_general(p, label: str) -> None:
    """The assertions of :func:`test_random_problems_match_the_general_solver` for one problem."""
    W, u_ref, A, b, lo, hi = p
    (u2, s2), (ug, sg) = _both(W, u_ref, A, b, lo, hi)
    assert s2 == sg, f"{label}: status {s2} != general {sg}"
    assert np.all(np.isfinite(u2)) and np.all(u2 >= lo) and np.all(u2 <= hi), f"{label}: {u2}"
    v2, vg = _viol(A, b, u2), _viol(A, b, ug)
    tiny = _tiny(A, b, lo, hi)
    assert v2 <= vg * (1.0 + 1e-9) + tiny, f"{label}: V {v2!r} above the general solver's {vg!r}"
    if vg <= tiny:
        assert v2 <= tiny, f"{label}: V {v2!r} where the general solver reaches {vg!r}"
        return
    if v2 < vg * (1.0 - 1e-9) - tiny:
        return  # the reference stopped short (see the random test)
    du = float(np.max(np.abs(u2 - ug))) / (_scale(u_ref, A, b, lo, hi, ug) + _flat(A, b, ug, vg))
    assert du <= 1e-7, f"{label}: u {u2} != general {ug} ({du:.3g} of the scale)"


def _start_case(rng, kind: int):
    """A problem built around the fast path's start, the centre ``c`` of a finite box (``v = 0``).

    ``kind`` 0: rows through ``c`` (the start on their kinks) and violated rows; 1: every row violated at ``c``
    parallel or anti-parallel (a rank-one violated set at the start); 2: ``V = 0`` on a polygon holding ``c``;
    3: ``V = 0`` on a polygon away from ``c``; 4: the minimiser on a vertex or an edge of the box (rows
    pushing outward); 5: a fixed coordinate (``lo_i = hi_i``: the start on the box boundary); 6: one
    coordinate half-infinite (the start is ``clip(u_ref)`` there, often on the bound); 7: a dominant row
    through ``c`` with rows five decades smaller violated (the kink that stops the Newton decrement alone).
    """
    lo = -rng.uniform(0.2, 4.0, 2)
    hi = rng.uniform(0.2, 4.0, 2)
    c = 0.5 * (lo + hi)
    K = int(rng.integers(2, 12))
    A = rng.normal(size=(K, 2))
    b = A @ c + np.abs(A).sum(axis=1) * rng.uniform(0.05, 1.0, K)  # violated at c
    if kind == 0:
        n0 = int(rng.integers(1, K))
        b[:n0] = A[:n0] @ c  # r_j(c) = 0 exactly
    elif kind == 1:
        a = rng.normal(size=2)
        A[: K // 2 + 1] = np.outer(rng.choice([-1.0, 1.0], K // 2 + 1) * rng.uniform(0.3, 3.0, K // 2 + 1), a)
        b = A @ c + np.abs(A).sum(axis=1) * rng.uniform(0.05, 1.0, K)
    elif kind == 2:
        b = A @ c - np.abs(A).sum(axis=1) * rng.uniform(0.0, 0.5, K)
    elif kind == 3:
        x = c + 0.8 * (hi - c) * rng.choice([-1.0, 1.0], 2)
        b = A @ x - np.abs(A).sum(axis=1) * rng.uniform(0.0, 0.1, K)
        b[0] = A[0] @ c + 1e-3  # c itself infeasible
    elif kind == 4:
        out = rng.normal(size=2)
        A = np.abs(rng.normal(size=(K, 2))) * np.sign(out) + 0.1 * rng.normal(size=(K, 2))
        b = A @ hi * 3.0 + rng.uniform(1.0, 5.0, K)
    elif kind == 5:
        i = int(rng.integers(2))
        lo[i] = hi[i] = rng.uniform(-1.0, 1.0)
    elif kind == 6:
        i = int(rng.integers(2))
        lo[i] = -np.inf
        c[i] = 0.0
        b = A @ c + np.abs(A).sum(axis=1) * rng.uniform(0.05, 1.0, K)
    elif kind == 7:
        A[0] = rng.normal(size=2)
        A[1:] *= 1e-5
        b[0] = A[0] @ c
        b[1:] = A[1:] @ c + np.abs(A[1:]).sum(axis=1) * rng.uniform(0.05, 1.0, K - 1)
    W = _random_w(rng, kind % 2 == 1)
    u_ref = np.clip(c + rng.normal(size=2) * 3.0, -50.0, 50.0)
    return W, u_ref, A, b, lo, hi


@pytest.mark.parametrize("kind", range(8))
def test_start_on_kinks_bounds_and_flat_sets_matches_the_general_solver(kind):
    """The fast path starts at the box centre: kinks, rank-one sets, ``V = 0`` and bounds right there."""
    rng = np.random.default_rng(1000 + kind)
    for i in range(150):
        _assert_matches_general(_start_case(rng, kind), f"kind {kind}, problem {i}")


@pytest.mark.parametrize("model", ["bicycle", "point2d"])
def test_planar_filter_problems_match_the_general_solver(model):
    """The infeasible rows of the other planar models' bench problems: the general solver's ``u`` to 1e-9."""
    from c3bf.bench import _batch_arrays, _problems, make_model
    from c3bf.batch import BatchSafetyFilter

    args = _batch_arrays(_problems(model, 10, 384, seed=1000))
    bf = BatchSafetyFilter(make_model(model), "c3bf", backend="numba")
    u, info = bf(*args)
    rows = np.nonzero(np.asarray(info.status) == "infeasible")[0]
    assert rows.size > 30
    lo, hi = np.asarray(bf.u_min, float), np.asarray(bf.u_max, float)
    for i in rows:
        A = info.Lg_h[i]
        b = -(info.Lf_h[i] + bf.gamma * info.h[i])
        (u2, s2), (ug, sg) = _both(bf.W, args[1][i], A, b, lo, hi)
        assert s2 == sg == nq.INFEASIBLE
        np.testing.assert_allclose(u2, ug, rtol=0, atol=1e-9)
        np.testing.assert_allclose(u2, u[i], rtol=0, atol=1e-9)


def _scaled_rows(A, b, lo, hi):
    """The scaled problem of :func:`c3bf._numba.lv2.least_violation_2` for a finite box, laid out in its scratch."""
    c, D = 0.5 * (lo + hi), 0.5 * (hi - lo)
    As, bs = A * D, b - A @ c
    sig = max(1e-300, float(np.abs(As).max()), float(np.abs(bs).max()))
    K = A.shape[0]
    fws = np.zeros(lv2.lv2_work_sizes(K)[0])
    fws[: 2 * K] = (As / sig).ravel()
    fws[2 * K: 3 * K] = bs / sig
    return fws, c, D


@pytest.mark.parametrize("model", ["unicycle", "bicycle"])
def test_fast_path_alone_finds_the_minimiser_on_filter_problems(model):
    """Stage 1's fast path (from the box centre), without the general path it falls back to, on the bench rows.

    A broken fast path is hidden from the answers by that fallback (it stalls, the general path answers),
    so this checks the fast path itself: it does not stall, and its point is the general solver's ``u``.
    """
    from c3bf.bench import _batch_arrays, _problems, make_model
    from c3bf.batch import BatchSafetyFilter

    args = _batch_arrays(_problems(model, 10, 384, seed=1000))
    bf = BatchSafetyFilter(make_model(model), "c3bf", backend="numba")
    u, info = bf(*args)
    rows = np.nonzero(np.asarray(info.status) == "infeasible")[0]
    lo, hi = np.asarray(bf.u_min, float), np.asarray(bf.u_max, float)
    stalls = 0
    for i in rows:
        A = np.ascontiguousarray(info.Lg_h[i])
        b = -(info.Lf_h[i] + bf.gamma * info.h[i])
        K = A.shape[0]
        fws, c, D = _scaled_rows(A, b, lo, hi)
        x0, x1, stalled = lv2._newton_fast2(fws, 0, 2 * K, 3 * K, 6 * K, 8 * K, K, 0.0, 0.0, -1.0, 1.0, -1.0, 1.0,
                                            50 + 5 * (2 + K))
        if stalled:
            stalls += 1
            continue
        (ug, sg), = _both(bf.W, args[1][i], A, b, lo, hi)[1:]
        np.testing.assert_allclose(np.clip(c + D * np.array([x0, x1]), lo, hi), ug, rtol=0, atol=1e-9)
    assert stalls <= rows.size // 50, f"the fast path stalled on {stalls} of {rows.size} rows"
