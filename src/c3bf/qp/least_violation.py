"""Least-violation fallbacks for an infeasible CBF-QP.

When no input in the box meets every constraint ``A_j u >= b_j``, the filter
returns a minimiser of the violation

.. math::

    V(u) = \\sum_j \\max(0,\\ b_j - A_j u)^2
    \\quad\\text{over}\\quad u_{min} \\le u \\le u_{max},

ties broken toward ``u_ref``: :func:`solve_least_violation` (one
large-penalty slack QP through DAQP, with a retry ladder) or
:func:`solve_least_violation_exact` (two exact stages; compiled by
:func:`solve_least_violation_auto` when numba is installed).
"""

from __future__ import annotations

import numpy as np

from c3bf.qp.daqp import solve_daqp
from c3bf.qp.result import INF, QPResult, clip

__all__ = [
    "solve_least_violation",
    "solve_least_violation_exact",
    "solve_least_violation_auto",
    "solve_least_violation_rows",
]


def solve_least_violation(
    W: np.ndarray, u_ref: np.ndarray, A: np.ndarray, b: np.ndarray, lo, hi, penalty: float = 1e8
) -> QPResult:
    """Documented fallback for an infeasible QP: the least-violating input within bounds.

    Minimises ``sum_j max(0, b_j - A_j u)^2`` over the box, with the tracking
    cost ``(u - u_ref)^T W (u - u_ref)`` weighted ``1 / rho`` relative to it
    (it only breaks ties toward ``u_ref``): the slack QP of :func:`solve_daqp`.
    The slack QP is always feasible, but with a large ``rho`` and large
    ``|A_j|`` it is badly conditioned and DAQP may fail on it; then the
    relative weight is lowered step by step (``rho / max|W|`` =
    ``penalty * max(1, max_j |A_j|^2)``, ``penalty``, 1e6, 1e4, 1e2) and the
    first solve that succeeds is returned.  If every one fails, the least
    violating of a few candidate box points (``clip(u_ref)``, the box points
    maximising each ``A_j u``, the box vertices for ``m <= 6``) is returned
    with status ``"error"``.
    """
    wmax = float(np.max(np.abs(W)))
    rows = float(np.max(np.sum(A * A, axis=1))) if A.size else 1.0
    tried = []
    for rel in (penalty * max(1.0, rows), penalty, 1e6, 1e4, 1e2):
        if rel in tried:
            continue
        tried.append(rel)
        res = solve_daqp(W, u_ref, A, b, lo, hi, slack_penalty=rel * wmax)
        if res.status == "optimal":
            return QPResult(res.u, "infeasible", np.maximum(b - A @ res.u, 0.0))
    cands = [clip(u_ref, lo, hi)]
    if lo is not None:
        cands += [np.where(a > 0, hi, np.where(a < 0, lo, cands[0])) for a in A]
        m = u_ref.shape[0]
        if m <= 6:
            for mask in range(1 << m):
                cands.append(np.array([hi[i] if mask >> i & 1 else lo[i] for i in range(m)]))
    viol = [float(np.sum(np.maximum(b - A @ c, 0.0) ** 2)) for c in cands]
    best = cands[int(np.argmin(viol))]
    return QPResult(best, "error", np.maximum(b - A @ best, 0.0))


def _violation(A: np.ndarray, b: np.ndarray, u: np.ndarray) -> float:
    """``V(u) = sum_j max(0, b_j - A_j u)^2``."""
    return float(np.sum(np.maximum(b - A @ u, 0.0) ** 2))


def _exact_line_search(r: np.ndarray, q: np.ndarray, tmax: float) -> float:
    """Exact ``argmin_{0 <= t <= tmax} phi(t)``, ``phi(t) = sum_j max(0, r_j - t q_j)^2``.

    ``phi`` is convex and piecewise quadratic with breakpoints ``t_j = r_j / q_j``;
    ``-phi'(t) / 2 = g(t) = sum_j q_j max(0, r_j - t q_j)`` is non-increasing.
    The first breakpoint where ``g <= 0`` closes the segment that holds the
    root; on it the set ``J`` of positive terms is fixed and the root is
    ``t = sum_J q_j r_j / sum_J q_j^2`` (clamped to the segment).
    """

    if float(q @ np.maximum(r, 0.0)) <= 0.0:
        return 0.0
    if tmax < np.inf and float(q @ np.maximum(r - tmax * q, 0.0)) >= 0.0:
        return float(tmax)
    nz = q != 0.0
    bp = r[nz] / q[nz]
    bp = np.sort(bp[(bp > 0.0) & (bp < tmax)])
    left, right = 0.0, float(tmax)
    if bp.size:
        gb = np.sum(q[None, :] * np.maximum(r[None, :] - bp[:, None] * q[None, :], 0.0), axis=1)
        i = int(np.argmax(gb <= 0.0)) if np.any(gb <= 0.0) else bp.size
        left = float(bp[i - 1]) if i > 0 else 0.0
        right = float(bp[i]) if i < bp.size else float(tmax)
    mid = 0.5 * (left + right) if np.isfinite(right) else left + 1.0 + abs(left)
    J = r - mid * q > 0.0
    den = float(np.sum(q[J] ** 2))
    if den <= 0.0:
        return left
    return min(max(float(np.sum(q[J] * r[J])) / den, left), right)


def _projected_newton(
    As: np.ndarray, bs: np.ndarray, v: np.ndarray, vlo: np.ndarray, vhi: np.ndarray, iters: int
) -> np.ndarray:
    """Minimise ``V(v) = sum_j max(0, bs_j - As_j v)^2`` over ``vlo <= v <= vhi`` from ``v``.

    Projected Newton with bound fixing: at ``v`` let ``J = {j : r_j > 0}``,
    ``r = bs - As v``, gradient ``g = -2 As_J^T r_J``.  A coordinate on its
    lower (upper) bound with ``g_i > 0`` (``g_i < 0``) is fixed; on the free
    coordinates ``F`` the Newton step of the current quadratic piece is the
    minimum-norm least-squares solution of ``As_{J,F} d_F = r_J`` (the
    Gauss-Newton step is exact here since ``V`` is piecewise quadratic).
    Free coordinates whose step leaves the box at once are fixed too and the
    step recomputed; then the exact piecewise-quadratic line search along
    ``d`` up to the first bound.  Stops when the projected gradient vanishes
    (to rounding) or no step changes ``v``.
    """
    m = v.size
    for _ in range(iters):
        r = bs - As @ v
        J = r > 0.0
        if not J.any():
            return v
        AJ, rJ = As[J], r[J]
        g = -2.0 * (AJ.T @ rJ)
        free = ~(((v <= vlo) & (g > 0.0)) | ((v >= vhi) & (g < 0.0)))
        scale = max(1.0, float(rJ @ rJ))
        if not free.any() or np.max(np.abs(np.where(free, g, 0.0)) * np.maximum(1.0, np.abs(v))) <= 1e-15 * scale:
            return v
        while True:
            d = np.zeros(m)
            d[free] = np.linalg.lstsq(AJ[:, free], rJ, rcond=None)[0]
            if float(g @ d) >= 0.0:  # rounding: not a descent direction, use steepest descent
                d = -np.where(free, g, 0.0)
            tm = np.full(m, np.inf)
            np.divide(vhi - v, d, out=tm, where=d > 0.0)
            np.divide(vlo - v, d, out=tm, where=d < 0.0)
            jam = free & (tm <= 0.0)
            if not jam.any():
                break
            free &= ~jam
            if not free.any():
                return v
        tmax = float(np.min(tm))
        t = _exact_line_search(r, As @ d, tmax)
        if t <= 0.0:
            return v
        vn = np.minimum(np.maximum(v + t * d, vlo), vhi)
        if t == tmax:  # land exactly on the bound(s) that stopped the step
            hit = tm <= tmax
            vn[hit] = np.where(d[hit] > 0, vhi[hit], vlo[hit])
        if np.array_equal(vn, v):
            return v
        v = vn
    return v


def _least_violation_two_stage(
    W: np.ndarray, u_ref: np.ndarray, A: np.ndarray, b: np.ndarray, lo: np.ndarray | None, hi: np.ndarray | None
) -> np.ndarray | None:
    """The two-stage fallback of :func:`solve_least_violation`; ``None`` if it cannot produce a point."""
    import daqp

    m, k = u_ref.shape[0], A.shape[0]
    if lo is None:
        lo_, hi_ = np.full(m, -INF), np.full(m, INF)
    else:
        lo_, hi_ = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    has_lo, has_hi = lo_ > -1e29, hi_ < 1e29
    # variables u = c + D v: a finite box becomes [-1, 1]; an unbounded column gets unit norm
    coln = np.sqrt(np.sum(A * A, axis=0))
    fin = has_lo & has_hi
    c = np.where(fin, 0.5 * (lo_ + hi_), 0.0)
    D = np.where(fin, 0.5 * (hi_ - lo_), 1.0 / np.where(coln > 0.0, coln, 1.0))
    D = np.where(D > 0.0, D, 1.0)
    vlo = np.where(has_lo, (lo_ - c) / D, -INF)
    vhi = np.where(has_hi, (hi_ - c) / D, INF)
    As, bs = A * D, b - A @ c
    sig = max(float(np.max(np.abs(bs))), float(np.max(np.abs(As))), 1e-300)
    As, bs = As / sig, bs / sig
    vref = (u_ref - c) / D
    v0 = np.minimum(np.maximum(vref, vlo), vhi)

    # stage 1a: warm start, slack QP min |s|^2 + delta |v - v0|^2, As v + s >= bs, s >= 0, box
    delta = 1e-7
    nv = m + k
    H = np.zeros((nv, nv))
    H[:m, :m] = 2.0 * delta * np.eye(m)
    H[m:, m:] = 2.0 * np.eye(k)
    f = np.zeros(nv)
    f[:m] = -2.0 * delta * v0
    Ac = np.hstack([As, np.eye(k)])
    bu = np.concatenate([vhi, np.full(2 * k, INF)])
    bl = np.concatenate([vlo, np.zeros(k), bs])
    x, _fval, flag, _info = daqp.solve(H, f, Ac, bu, bl, np.zeros(nv + k, dtype=np.int32), primal_tol=1e-12)
    x = np.asarray(x, dtype=float)
    v = np.minimum(np.maximum(x[:m], vlo), vhi) if flag in (1, 2) and np.all(np.isfinite(x[:m])) else v0
    # stage 1b: exact minimiser of V by projected Newton
    v1 = _projected_newton(As, bs, v, vlo, vhi, iters=50 + 5 * (m + k))
    if not np.all(np.isfinite(v1)):
        return None
    u1 = np.minimum(np.maximum(c + D * v1, lo_), hi_)
    V1 = _violation(A, b, u1)
    if not np.isfinite(V1):
        return None

    # stage 2: nearest point to u_ref (W metric) on the optimal face, in the scaled variables v
    r1 = bs - As @ v1
    s = np.maximum(r1, 0.0)
    size = np.abs(bs) + np.abs(As) @ np.abs(v1)
    AJ = As[r1 > 1e-12 * size]
    if AJ.shape[0] >= m:
        # the rows violated at v1 have full column rank: V >= sum_J (b_J - A_J v)^2 near v1, which is strictly
        # convex, so v1 is the only minimiser and there is no tie to break
        sv = np.linalg.svd(AJ, compute_uv=False)
        if sv[-1] > 1e-6 * sv[0]:
            return u1
    rn = np.sqrt(np.sum(As * As, axis=1))
    keep = rn > 0.0  # a zero row is a constant of V
    An = As[keep] / rn[keep, None]
    Wv = D[:, None] * W * D[None, :]
    Hv = np.ascontiguousarray(Wv + Wv.T)
    fv = -(Hv @ vref)
    size = size[keep]
    n2 = int(np.count_nonzero(keep))
    bu2 = np.concatenate([vhi, np.full(n2, INF)])
    sense2 = np.zeros(m + n2, dtype=np.int32)
    for loosen in (1e-13, 1e-11, 1e-9):
        bl2 = np.concatenate([vlo, (bs[keep] - s[keep] - loosen * size) / rn[keep]])
        x2, _fval, flag2, _info = daqp.solve(Hv, fv, np.ascontiguousarray(An), bu2, bl2, sense2, primal_tol=1e-12)
        x2 = np.asarray(x2, dtype=float)
        if flag2 not in (1, 2) or not np.all(np.isfinite(x2)):
            continue
        u2 = np.minimum(np.maximum(c + D * np.minimum(np.maximum(x2[:m], vlo), vhi), lo_), hi_)
        if _violation(A, b, u2) <= V1 * (1.0 + 1e-8):
            return u2
    return u1


def solve_least_violation_exact(
    W: np.ndarray, u_ref: np.ndarray, A: np.ndarray, b: np.ndarray, lo, hi, penalty: float = 1e8
) -> QPResult:
    """Exact, well-conditioned least-violation fallback (``SafetyFilter(fallback="exact")``).

    Same problem as :func:`solve_least_violation`, solved exactly instead of
    through one large-penalty slack QP: it returns a minimiser of the violation

    .. math::

        V(u) = \\sum_j \\max(0,\\ b_j - A_j u)^2
        \\quad\\text{over}\\quad u_{min} \\le u \\le u_{max},

    and among the minimisers (a convex set, not a single point when ``V`` is
    not strictly convex there) the one nearest ``u_ref`` in the ``W`` metric.  Two
    stages, in scaled variables ``u = c + D v`` (a finite box becomes
    ``[-1, 1]^m``; an unbounded coordinate gets a unit-norm column of ``A``;
    ``A, b`` are divided by their largest entry):

    1. ``v1 = argmin V`` over the box: a DAQP warm start on the slack QP
       ``min |s|^2 + 1e-7 |v - v_ref|^2, A v + s >= b, s >= 0`` then an
       exact projected Newton method on ``V`` in the ``m``-dimensional input
       space (bound fixing, exact piecewise-quadratic line search); the slack
       at the minimum is ``s*_j = max(0, b_j - A_j u1)``.
    2. Tie-break (skipped when the rows violated at ``u1`` have full column
       rank, smallest/largest singular value ``> 1e-6``: then ``V`` is
       strictly convex near ``u1`` and ``u1`` is the only minimiser): the
       strictly convex QP
       ``min (u - u_ref)^T W (u - u_ref)`` s.t. ``A_j u >= b_j - s*_j - tau_j``
       and the box, with ``tau_j = eps (|b_j| + |A_j| |u1|)``, ``eps = 1e-13``
       (retried with ``1e-11``, ``1e-9`` if DAQP fails).  Its answer is
       taken if it does not raise ``V`` by more than ``1e-8`` relative to
       ``V(u1)``; otherwise ``u1`` is returned (then the tie-break is only the
       approximate one of the warm start).

    If stage 1 cannot produce a finite point, :func:`solve_least_violation`
    (the penalty ladder and candidate search) is the last resort.

    Accuracy: on 1,064 infeasible test problems (real filter calls up to 50
    obstacles, and ill-conditioned synthetic ones) it matched the best known
    violation to 5e-10 relative and never ended in ``"error"``, where the
    penalty fallback ended in ``"error"`` on 32 (timings: docs/performance.md).

    Parameters
    ----------
    W : ndarray, shape (m, m)
        Positive definite tracking weight.
    u_ref : ndarray, shape (m,)
    A : ndarray, shape (k, m)
    b : ndarray, shape (k,)
    lo, hi : ndarray, shape (m,), or None
        Input bounds (``+-INF`` or ``None`` for none).
    penalty : float
        Passed to the last resort, :func:`solve_least_violation`.

    Returns
    -------
    QPResult
        ``status`` ``"infeasible"`` (the fallback answer) or ``"error"``;
        ``slack = max(0, b - A u)``.  ``u`` is always finite and in the box.
    """
    u_ref = np.asarray(u_ref, dtype=float)
    A = np.asarray(A, dtype=float)
    b = np.asarray(b, dtype=float)
    u = None
    if A.size and np.all(np.isfinite(A)) and np.all(np.isfinite(b)) and np.all(np.isfinite(u_ref)):
        try:
            u = _least_violation_two_stage(W, u_ref, A, b, lo, hi)
        except (np.linalg.LinAlgError, ValueError, FloatingPointError):
            u = None
    if u is not None and np.all(np.isfinite(u)):
        return QPResult(u, "infeasible", np.maximum(b - A @ u, 0.0))
    return solve_least_violation(W, u_ref, A, b, lo, hi, penalty)


def solve_least_violation_rows(
    W: np.ndarray, U: np.ndarray, A: np.ndarray, b: np.ndarray, lo: np.ndarray | None, hi: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`solve_least_violation` for each of ``R`` problems (rows of ``U``, ``A``, ``b``).

    Parameters
    ----------
    W : ndarray, shape (m, m)
    U : ndarray, shape (R, m)
        Reference inputs.
    A : ndarray, shape (R, N, m)
    b : ndarray, shape (R, N)
    lo, hi : ndarray, shape (m,), or None

    Returns
    -------
    u : ndarray, shape (R, m)
    status : ndarray of object (str), shape (R,)
        ``"infeasible"`` (the fallback answer) or ``"error"`` per row.
    """
    R, m = U.shape[0], W.shape[0]
    out = np.empty((R, m))
    status = np.empty(R, dtype=object)
    for i in range(R):
        res = solve_least_violation(W, U[i], A[i], b[i], lo, hi)
        out[i], status[i] = res.u, res.status
    return out, status


_compiled: object = None  # c3bf._numba.qp once imported, False when numba is not available


def _compiled_kernels():
    """The compiled kernels module :mod:`c3bf._numba.qp`, or None without numba (imported on first use)."""
    global _compiled
    if _compiled is None:
        try:
            from c3bf._numba import qp as kernels
        except ImportError:
            kernels = False
        _compiled = kernels
    return _compiled or None


def solve_least_violation_auto(
    W: np.ndarray, u_ref: np.ndarray, A: np.ndarray, b: np.ndarray, lo, hi
) -> QPResult:
    """The exact least-violation fallback (``fallback="exact"``), compiled when numba is installed.

    Same problem and answer as :func:`solve_least_violation_exact` (a
    minimiser of ``V(u) = sum_j max(0, b_j - A_j u)^2`` over the box, the one
    nearest ``u_ref`` in the ``W`` metric), computed by the compiled kernel
    :func:`c3bf._numba.qp.least_violation` when numba imports, else by
    :func:`solve_least_violation_exact`.  The two agree to ``1e-6`` relative in
    ``V`` and ``1e-7`` of the box width in ``u`` (tests/test_fallback.py).  A
    problem the kernel cannot finish (non-finite data, status ``error``) goes
    to :func:`solve_least_violation_exact`.  The first call in a process
    imports numba and loads the kernel from numba's on-disk cache (or compiles
    it when there is no cache yet): a one-off delay.

    Returns
    -------
    QPResult
        ``status`` ``"infeasible"`` (the fallback answer) or ``"error"``;
        ``slack = max(0, b - A u)``; ``u`` finite and in the box.
    """
    kernels = _compiled_kernels()
    if kernels is not None:
        u_ref = np.ascontiguousarray(u_ref, dtype=float)
        A = np.ascontiguousarray(A, dtype=float)
        b = np.ascontiguousarray(b, dtype=float)
        m, k = u_ref.shape[0], b.shape[0]
        if k and np.all(np.isfinite(A)) and np.all(np.isfinite(b)) and np.all(np.isfinite(u_ref)):
            lo_ = np.full(m, -np.inf) if lo is None else np.ascontiguousarray(lo, dtype=float)
            hi_ = np.full(m, np.inf) if hi is None else np.ascontiguousarray(hi, dtype=float)
            u, status = kernels.least_violation(
                np.ascontiguousarray(W, dtype=float), u_ref, A, b, lo_, hi_,
                kernels.FEAS_REL, kernels.DEP_TOL, kernels.default_max_iter(k, m),
            )
            if status == kernels.INFEASIBLE and np.all(np.isfinite(u)):
                return QPResult(u, "infeasible", np.maximum(b - A @ u, 0.0))
    return solve_least_violation_exact(W, u_ref, A, b, lo, hi)
