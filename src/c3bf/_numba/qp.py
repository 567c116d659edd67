"""Compiled dense QP and exact least-violation solvers (numba), for small inputs ``m`` (tuned for ``m <= 4``).

Two problems, in the notation of :mod:`c3bf.qp`.

**The CBF-QP** (:func:`solve_qp`), strictly convex:

.. math::

    \\min_u\\ (u - u_{ref})^T W (u - u_{ref})
    \\quad\\text{s.t.}\\quad A u \\ge b \\ (K \\text{ rows}),\\quad u_{min} \\le u \\le u_{max}.

Solved by the dual active-set method of Goldfarb and Idnani: start from the
unconstrained minimum ``u_ref``; repeatedly take the most violated constraint
``p`` (rows normalised to unit length, so the violation is a distance) and
move along the primal direction ``z = L^{-T} (I - Q Q^T) L^{-1} n_p`` and the
dual direction ``r = R^{-1} Q^T L^{-1} n_p``, where ``W = L L^T`` and
``L^{-1} N_A = Q R`` is the thin QR factorisation of the active rows.  The
full step ``t_2 = -s_p(u) / |(I - Q Q^T) L^{-1} n_p|^2`` makes ``p`` active;
the partial step ``t_1 = min_{r_j > 0} lambda_j / r_j`` drops the active
constraint whose multiplier reaches zero first.  If ``n_p`` depends on the
active rows (``z = 0``) and no ``r_j > 0``, no ``u`` meets every constraint:
status 1 (infeasible).  After each full step the iterate is recomputed from
the active set (the equality-constrained optimum
``u = u_ref + L^{-T} Q R^{-T} (b_A - N_A u_ref)``, multipliers
``lambda = R^{-1} R^{-T} (b_A - N_A u_ref)``), so rounding does not
accumulate along the iterations.  Work per iteration: ``O(m K)`` for the
constraint scan plus ``O(m^3)`` for the factorisation.  The iteration count is
bounded (``max_iter``); running out gives status 2 (error).

**The least-violation problem** (:func:`least_violation`), the fallback for
an infeasible CBF-QP, the same problem as
:func:`c3bf.qp.solve_least_violation_exact`: a minimiser of

.. math::

    V(u) = \\sum_j \\max(0,\\ b_j - A_j u)^2
    \\quad\\text{over}\\quad u_{min} \\le u \\le u_{max},

and among the minimisers the one nearest ``u_ref`` in the ``W`` metric.  In
scaled variables ``u = c + D v`` (a finite box becomes ``[-1, 1]^m``; an
unbounded coordinate gets a unit-norm column of ``A``; ``A, b`` divided by
their largest entry):

1. ``v1 = argmin V``: projected Newton with bound fixing and exact
   piecewise-quadratic line search, first on ``V(v) + 1e-7 |v - v_ref|^2``
   (the slack QP of :mod:`c3bf.qp` with the slack eliminated, strictly
   convex), then on ``V`` itself from there.  The Newton step on the free
   coordinates ``F`` is the least-squares solution of
   ``A_{J,F} d_F = r_J`` (``J`` the violated rows) by Householder QR with
   column pivoting.
2. Tie-break (skipped when the violated rows have full column rank,
   ``sigma_min / sigma_max > 1e-6`` by one-sided Jacobi; then the minimiser
   is unique): :func:`solve_qp`
   with ``W_v = D W D`` and the rows ``A_j v >= b_j - s*_j - tau_j``,
   ``s* = max(0, b - A v1)``, ``tau_j = eps (|b_j| + |A_j| |v1|)``,
   ``eps = 1e-13`` (then ``1e-11``, ``1e-9`` if the QP fails); taken if it
   does not raise ``V`` by more than ``1e-8`` relative.

Two inputs (``m = 2``, the planar models) go to :mod:`c3bf._numba.lv2`, the same method and tolerances
written on scalars (closed-form 2 x 2 Newton steps, a breakpoint walk instead of the sorted line search, a
two-variable Goldfarb-Idnani tie-break); :func:`least_violation_ws_general` is the general code for any ``m``.

Conventions shared by every kernel: a bound beyond ``+-1e29`` (``c3bf.qp.INF``)
or infinite is no bound; a row with ``b_j = -inf`` is inert (masked
obstacles), and so is a zero row with ``b_j <= 0`` (a zero row with ``b_j > 0``
makes the QP infeasible); status codes are those of ``c3bf.filter.Status``
(0 optimal, 1 infeasible, 2 error).  The returned ``u`` is always finite and in
the box: ``clip(u_ref)`` when the QP is infeasible or fails (``clip(0)`` if
``u_ref`` is not finite).  Tolerances are arguments (no globals are read, so
cached compilations never hold stale values).

Three forms of each kernel: ``solve_qp`` / ``least_violation`` return
``(u, status)``; ``*_into`` write ``u`` into the caller's array;
``*_ws`` also take a reusable workspace (:func:`qp_workspace`,
:func:`lv_workspace`, sized for ``(m, K_max)``) and allocate nothing, for
calls inside compiled row loops.  ``*_rows`` run rows in parallel;
``*_checked`` validate NumPy input and raise ``C3BFInputError``.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np
from numba import njit, prange
from numpy.typing import ArrayLike

from c3bf._numba import lv2 as _lv2
from c3bf._numba.views import view as _view
from c3bf.errors import C3BFInputError

__all__ = [
    "OPTIMAL",
    "INFEASIBLE",
    "ERROR",
    "FEAS_REL",
    "DEP_TOL",
    "solve_qp",
    "solve_qp_into",
    "solve_qp_ws",
    "solve_qp_lws",
    "qp_workspace",
    "least_violation",
    "least_violation_into",
    "least_violation_ws",
    "least_violation_ws_general",
    "lv_workspace",
    "solve_qp_rows",
    "least_violation_rows",
    "solve_qp_checked",
    "least_violation_checked",
    "solve_qp_rows_checked",
    "least_violation_rows_checked",
    "default_max_iter",
]

#: status codes, the values of ``c3bf.filter.Status``
OPTIMAL, INFEASIBLE, ERROR = 0, 1, 2
#: a constraint counts as violated when ``A_j u - b_j < -FEAS_REL (|b_j| + |A_j| |u|)``
FEAS_REL = 1e-12
#: a row depends on the active rows when its component orthogonal to them is below ``DEP_TOL`` of its norm
#: (in the ``W^{-1}`` metric)
DEP_TOL = 1e-10

_JIT = dict(cache=True, fastmath=False, error_model="numpy", nogil=True)
_JIT_PAR = dict(_JIT, parallel=True)
_INL = dict(_JIT, inline="always")


def default_max_iter(k: int, m: int) -> int:
    """Iteration bound of the active-set method: ``10 (K + 2 m) + 50`` (add or drop steps)."""
    return 10 * (k + 2 * m) + 50


# ---------------------------------------------------------------------------------------------------------
# small dense linear algebra


@njit(**_JIT)
def _cholesky(W, L):
    """``L`` lower triangular with ``L L^T = (W + W^T) / 2``; False if not positive definite."""
    m = W.shape[0]
    for i in range(m):
        for j in range(m):
            L[i, j] = 0.0
    for j in range(m):
        s = W[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not (s > 0.0 and math.isfinite(s)):
            return False
        d = math.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, m):
            t = 0.5 * (W[i, j] + W[j, i])
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / d
    return True


@njit(**_INL)
def _forward(L, a, out):
    """Solve ``L out = a`` (``L`` lower triangular)."""
    m = L.shape[0]
    for i in range(m):
        s = a[i]
        for k in range(i):
            s -= L[i, k] * out[k]
        out[i] = s / L[i, i]


@njit(**_INL)
def _backward_t(L, a, out):
    """Solve ``L^T out = a`` (``L`` lower triangular)."""
    m = L.shape[0]
    for i in range(m - 1, -1, -1):
        s = a[i]
        for k in range(i + 1, m):
            s -= L[k, i] * out[k]
        out[i] = s / L[i, i]


@njit(**_INL)
def _factor(V, act, q, Q, R):
    """Thin QR of ``M = [V[act[0]], ..., V[act[q-1]]]`` (m x q), Gram-Schmidt applied twice; False if singular."""
    m = V.shape[1]
    for c in range(q):
        for i in range(m):
            Q[i, c] = V[act[c], i]
        for e in range(q):
            R[e, c] = 0.0
        for _ in range(2):
            for e in range(c):
                s = 0.0
                for i in range(m):
                    s += Q[i, e] * Q[i, c]
                R[e, c] += s
                for i in range(m):
                    Q[i, c] -= s * Q[i, e]
        s = 0.0
        for i in range(m):
            s += Q[i, c] * Q[i, c]
        d = math.sqrt(s)
        if not d > 0.0:
            return False
        R[c, c] = d
        for i in range(m):
            Q[i, c] /= d
    return True


@njit(**_JIT)
def _lstsq(M, y, nr, nc, rank_tol, x, piv):
    """Basic least-squares solution of ``M[:nr, :nc] x = y[:nr]``; returns the numerical rank.

    Householder QR with column pivoting (largest remaining column first);
    the factorisation stops at the first ``|R_kk| <= rank_tol |R_00|`` and the
    remaining unknowns are set to zero.  ``M`` and ``y`` are overwritten.
    """
    for c in range(nc):
        piv[c] = c
        x[c] = 0.0
    rank = 0
    r00 = 0.0
    for k in range(min(nr, nc)):
        best = k
        bn = -1.0
        for c in range(k, nc):
            s = 0.0
            for i in range(k, nr):
                s += M[i, c] * M[i, c]
            if s > bn:
                bn = s
                best = c
        if best != k:
            for i in range(nr):
                t = M[i, k]
                M[i, k] = M[i, best]
                M[i, best] = t
            t2 = piv[k]
            piv[k] = piv[best]
            piv[best] = t2
        alpha = math.sqrt(bn)
        if k == 0:
            r00 = alpha
        if not alpha > rank_tol * r00 or alpha == 0.0:
            break
        x0 = M[k, k]
        sgn = 1.0 if x0 >= 0.0 else -1.0
        vk = x0 + sgn * alpha
        vtv = vk * vk
        for i in range(k + 1, nr):
            vtv += M[i, k] * M[i, k]
        M[k, k] = -sgn * alpha
        for c in range(k + 1, nc):
            s = vk * M[k, c]
            for i in range(k + 1, nr):
                s += M[i, k] * M[i, c]
            f = 2.0 * s / vtv
            M[k, c] -= f * vk
            for i in range(k + 1, nr):
                M[i, c] -= f * M[i, k]
        s = vk * y[k]
        for i in range(k + 1, nr):
            s += M[i, k] * y[i]
        f = 2.0 * s / vtv
        y[k] -= f * vk
        for i in range(k + 1, nr):
            y[i] -= f * M[i, k]
        rank += 1
    for k in range(rank - 1, -1, -1):  # R z = (Q^T y)[:rank], z stored in y
        s = y[k]
        for c in range(k + 1, rank):
            s -= M[k, c] * y[c]
        y[k] = s / M[k, k]
    for k in range(rank):
        x[piv[k]] = y[k]
    return rank


@njit(**_JIT)
def _singular_ratio(M, nr, nc):
    """``sigma_min / sigma_max`` of ``M[:nr, :nc]`` (``nr >= nc``) by one-sided Jacobi; ``M`` is overwritten.

    Column pairs are rotated until orthogonal (Hestenes); the column norms are then the singular values
    (to rounding relative to ``sigma_max``, ample for the ``1e-6`` test).  ``O(nr nc^2)`` per sweep.
    """
    for _ in range(40):
        off = 0.0
        for a in range(nc - 1):
            for c in range(a + 1, nc):
                alpha = 0.0
                beta = 0.0
                gamma = 0.0
                for i in range(nr):
                    alpha += M[i, a] * M[i, a]
                    beta += M[i, c] * M[i, c]
                    gamma += M[i, a] * M[i, c]
                den = math.sqrt(alpha) * math.sqrt(beta)
                if not den > 0.0 or abs(gamma) <= 1e-15 * den:
                    continue
                if abs(gamma) / den > off:
                    off = abs(gamma) / den
                zeta = (beta - alpha) / (2.0 * gamma)
                t = (1.0 if zeta >= 0.0 else -1.0) / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                cs = 1.0 / math.sqrt(1.0 + t * t)
                sn = cs * t
                for i in range(nr):
                    x = M[i, a]
                    y = M[i, c]
                    M[i, a] = cs * x - sn * y
                    M[i, c] = sn * x + cs * y
        if off <= 1e-15:
            break
    smax = 0.0
    smin = np.inf
    for c in range(nc):
        s = 0.0
        for i in range(nr):
            s += M[i, c] * M[i, c]
        s = math.sqrt(s)
        if s > smax:
            smax = s
        if s < smin:
            smin = s
    return smin / smax if smax > 0.0 else 0.0


# ---------------------------------------------------------------------------------------------------------
# the strictly convex QP


@njit(**_JIT)
def _fallback_point(u_ref, lo, hi, u):
    """``clip(u_ref)`` (``clip(0)`` where ``u_ref`` is not finite) into ``u``."""
    for i in range(u_ref.shape[0]):
        x = u_ref[i] if math.isfinite(u_ref[i]) else 0.0
        if x < lo[i]:
            x = lo[i]
        if x > hi[i]:
            x = hi[i]
        u[i] = x


@njit(**_INL)
def _constraint_rows(A, b, lo, hi, L, N, beta, V, src, scale):
    """Normalised constraints ``N_k u >= beta_k`` (the rows of ``A`` then the finite bounds); ``(p, code)``.

    ``src_k`` is the row of ``A`` (``K + i`` for ``u_i >= lo_i``, ``K + m + i`` for ``u_i <= hi_i``);
    ``scale_k = |A_j|``.  ``code`` 1: a zero row with ``b_j > 0``; 2: non-finite data.  The rows
    ``V_k = L^{-1} N_k`` are not formed here: :func:`_active_set` forms the row of a constraint when it
    first enters (most rows never do), by the same :func:`_forward`.
    """
    K, m = A.shape
    p = 0
    code = OPTIMAL
    for j in range(K):
        bj = b[j]
        if bj == -np.inf:
            continue
        finite = math.isfinite(bj)
        amax = 0.0
        for i in range(m):
            a = A[j, i]
            if not math.isfinite(a):
                finite = False
            elif abs(a) > amax:
                amax = abs(a)
        if not finite:
            return p, ERROR
        if amax == 0.0:
            if bj > 0.0:
                code = INFEASIBLE
            continue
        ss = 0.0
        for i in range(m):
            t = A[j, i] / amax
            ss += t * t
        nrm = amax * math.sqrt(ss)
        for i in range(m):
            N[p, i] = A[j, i] / nrm
        beta[p] = bj / nrm
        src[p] = j
        scale[p] = nrm
        p += 1
    for i in range(m):
        for side in range(2):
            if side == 0 and not lo[i] > -1e29:
                continue
            if side == 1 and not hi[i] < 1e29:
                continue
            for e in range(m):
                N[p, e] = 0.0
            N[p, i] = 1.0 if side == 0 else -1.0
            beta[p] = lo[i] if side == 0 else -hi[i]
            src[p] = K + i + side * m
            scale[p] = 1.0
            p += 1
    return p, code


@njit(**_INL)
def _feasible_reference(u_ref, A, b, lo, hi, feas_rel):
    """``u_ref`` in the box and meeting every row to the tolerance of :func:`_active_set` (then it is the optimum).

    Non-finite rows answer False (the full path reports them).
    """
    m = u_ref.shape[0]
    for i in range(m):
        if u_ref[i] < lo[i] or u_ref[i] > hi[i]:
            return False
    for j in range(A.shape[0]):
        if b[j] == -np.inf:
            continue
        s = -b[j]
        tol = abs(b[j])
        for i in range(m):
            t = A[j, i] * u_ref[i]
            s += t
            tol += abs(t)
        if not s >= -feas_rel * tol:  # also False for NaN
            return False
    return True


@njit(**_INL)
def _most_violated(N, beta, p, x, active, feas_rel):
    """The inactive constraint ``k`` of largest violation ``beta_k - N_k x`` among those violated beyond
    ``feas_rel (|beta_k| + sum_i |N_ki x_i|)`` (-1: none); for ``m = 3, 4`` the sums written out, in the same
    order as the loop (the same bits)."""
    m = x.shape[0]
    jp = -1
    worst = 0.0
    if m == 3:
        x0, x1, x2 = x[0], x[1], x[2]
        for k in range(p):
            if active[k] != 0:
                continue
            s = -beta[k]
            tol = abs(beta[k])
            t = N[k, 0] * x0
            s += t
            tol += abs(t)
            t = N[k, 1] * x1
            s += t
            tol += abs(t)
            t = N[k, 2] * x2
            s += t
            tol += abs(t)
            if s < -feas_rel * tol and -s > worst:
                worst = -s
                jp = k
        return jp
    if m == 4:
        x0, x1, x2, x3 = x[0], x[1], x[2], x[3]
        for k in range(p):
            if active[k] != 0:
                continue
            s = -beta[k]
            tol = abs(beta[k])
            t = N[k, 0] * x0
            s += t
            tol += abs(t)
            t = N[k, 1] * x1
            s += t
            tol += abs(t)
            t = N[k, 2] * x2
            s += t
            tol += abs(t)
            t = N[k, 3] * x3
            s += t
            tol += abs(t)
            if s < -feas_rel * tol and -s > worst:
                worst = -s
                jp = k
        return jp
    for k in range(p):
        if active[k] != 0:
            continue
        s = -beta[k]
        tol = abs(beta[k])
        for i in range(m):
            t = N[k, i] * x[i]
            s += t
            tol += abs(t)
        if s < -feas_rel * tol and -s > worst:
            worst = -s
            jp = k
    return jp


@njit(**_INL)
def _active_set(L, u_ref, N, beta, V, p, feas_rel, dep_tol, max_iter, x, lam_out, active, act, lam, Q, R, d1, w, z,
                r, y, vdone):
    """Goldfarb-Idnani on prepared constraints (see the module docstring); returns the status.

    On success ``x`` is the optimum, ``lam_out[k]`` the multiplier of constraint ``k`` for the cost
    ``(1/2) (u - u_ref)^T W (u - u_ref)`` and ``active[k]`` (0/1) whether it is in the final active set.
    Scratch: ``act`` (m,) int, ``lam`` (m + 1,), ``Q``, ``R`` (m, m), ``d1``, ``w``, ``z``, ``r``, ``y`` (m,),
    ``vdone`` (p,) int.

    ``V_k = L^{-1} N_k`` is formed when constraint ``k`` is first chosen (``vdone``).  Adding a constraint
    appends its column to the QR factors, ``Q[:, q] = w / |w|``, ``R[:q, q] = Q^T v``, ``R[q, q] = |w|``,
    from the ``w = (I - Q Q^T) v`` and ``Q^T v`` of the step (Gram-Schmidt twice): the operations
    :func:`_factor` performs for the last column, so the factors are those of :func:`_factor` bit for bit;
    a drop refactors with :func:`_factor`.
    """
    m = u_ref.shape[0]
    for k in range(p):
        active[k] = 0
        lam_out[k] = 0.0
        vdone[k] = 0
    for i in range(m):
        x[i] = u_ref[i]
    q = 0
    it = 0
    while True:
        # 1. the most violated constraint (unit rows: the violation is a distance)
        jp = _most_violated(N, beta, p, x, active, feas_rel)
        if jp < 0:
            for c in range(q):
                lam_out[act[c]] = lam[c]
            return OPTIMAL
        if vdone[jp] == 0:
            _forward(L, N[jp], V[jp])
            vdone[jp] = 1
        lamp = 0.0
        while True:
            it += 1
            if it > max_iter:
                return ERROR
            v = V[jp]
            # d1 = Q^T v and w = (I - Q Q^T) v, Gram-Schmidt twice
            vn2 = 0.0
            for i in range(m):
                w[i] = v[i]
                vn2 += v[i] * v[i]
            for c in range(q):
                d1[c] = 0.0
            for _ in range(2):
                for c in range(q):
                    s = 0.0
                    for i in range(m):
                        s += Q[i, c] * w[i]
                    d1[c] += s
                    for i in range(m):
                        w[i] -= s * Q[i, c]
            wn2 = 0.0
            for i in range(m):
                wn2 += w[i] * w[i]
            dependent = q == m or wn2 <= dep_tol * dep_tol * vn2
            for c in range(q - 1, -1, -1):  # r = R^{-1} d1
                s = d1[c]
                for e in range(c + 1, q):
                    s -= R[c, e] * r[e]
                r[c] = s / R[c, c]
            t1 = np.inf
            kdrop = -1
            for c in range(q):
                if r[c] > 0.0:
                    ratio = lam[c] / r[c]
                    if ratio < t1:
                        t1 = ratio
                        kdrop = c
            if dependent:
                if kdrop < 0:
                    return INFEASIBLE
                t = t1  # step in the dual space only
                full = False
            else:
                s = -beta[jp]
                for i in range(m):
                    s += N[jp, i] * x[i]
                t2 = -s / wn2
                if t2 < 0.0:
                    t2 = 0.0
                full = t2 <= t1
                t = t2 if full else t1
                _backward_t(L, w, z)
                for i in range(m):
                    x[i] += t * z[i]
            for c in range(q):
                lam[c] -= t * r[c]
            lamp += t
            if full:
                act[q] = jp
                lam[q] = lamp
                dn = math.sqrt(wn2)  # the new QR column (what _factor computes for it)
                if not dn > 0.0:
                    return ERROR
                for e in range(q):
                    R[e, q] = d1[e]
                R[q, q] = dn
                for i in range(m):
                    Q[i, q] = w[i] / dn
                q += 1
                active[jp] = 1
                # recompute the iterate from the active set: R^T y = b_A - N_A u_ref, u = u_ref + L^{-T} Q y
                for c in range(q):
                    k = act[c]
                    s = beta[k]
                    for i in range(m):
                        s -= N[k, i] * u_ref[i]
                    for e in range(c):
                        s -= R[e, c] * y[e]
                    y[c] = s / R[c, c]
                for c in range(q - 1, -1, -1):  # lambda = R^{-1} y
                    s = y[c]
                    for e in range(c + 1, q):
                        s -= R[c, e] * r[e]
                    r[c] = s / R[c, c]
                for c in range(q):
                    lam[c] = r[c] if r[c] > 0.0 else 0.0
                for i in range(m):
                    s = 0.0
                    for c in range(q):
                        s += Q[i, c] * y[c]
                    w[i] = s
                _backward_t(L, w, z)
                for i in range(m):
                    x[i] = u_ref[i] + z[i]
                break
            # drop the constraint whose multiplier reached zero
            active[act[kdrop]] = 0
            for c in range(kdrop, q - 1):
                act[c] = act[c + 1]
                lam[c] = lam[c + 1]
            q -= 1
            if not _factor(V, act, q, Q, R):
                return ERROR


@njit(**_JIT)
def _qp_work_sizes(m, K):
    """Lengths ``(floats, ints)`` of the workspace of :func:`solve_qp_ws`."""
    pmax = K + 2 * m
    return 3 * m * m + 2 * pmax * m + 3 * pmax + 7 * m + 1, 3 * pmax + m



@njit(**_JIT)
def qp_workspace(m, K):
    """Workspace ``(fws, iws)`` of :func:`solve_qp_ws` for ``m`` inputs and up to ``K`` rows (reusable)."""
    nf, ni = _qp_work_sizes(m, K)
    return np.empty(nf), np.empty(ni, dtype=np.int64)


@njit(**_JIT)
def solve_qp_ws(W, u_ref, A, b, lo, hi, feas_rel, dep_tol, max_iter, u, mult, fws, iws):
    """:func:`solve_qp_into` on a caller's workspace (:func:`qp_workspace`): no allocation; returns the status.

    A workspace too small for ``(m, K)`` gives status 2 (error).  The Cholesky factor ``W = L L^T`` is
    formed here (in the workspace); :func:`solve_qp_lws` takes it from the caller.
    """
    m = u_ref.shape[0]
    K = A.shape[0]
    _fallback_point(u_ref, lo, hi, u)
    for j in range(K):
        mult[j] = 0.0
    nf, ni = _qp_work_sizes(m, K)
    if fws.shape[0] < nf or iws.shape[0] < ni:
        return ERROR
    for i in range(m):
        if not math.isfinite(u_ref[i]):
            return ERROR
    L = _view(fws, 0, (m, m))
    if not _cholesky(W, L):
        return ERROR
    return _solve_factored(L, u_ref, A, b, lo, hi, feas_rel, dep_tol, max_iter, u, mult, fws, iws, False)


@njit(**_JIT)
def solve_qp_lws(L, u_ref, A, b, lo, hi, feas_rel, dep_tol, max_iter, u, mult, fws, iws, ref_checked):
    """:func:`solve_qp_ws` with the Cholesky factor ``L`` of ``(W + W^T) / 2`` given (:func:`_cholesky`, which
    must have succeeded): the same answer bit for bit, for callers solving many QPs with one ``W``.

    ``ref_checked``: the caller has found ``u_ref`` not feasible by :func:`_feasible_reference` (the test
    is then not repeated).
    """
    m = u_ref.shape[0]
    K = A.shape[0]
    _fallback_point(u_ref, lo, hi, u)
    for j in range(K):
        mult[j] = 0.0
    nf, ni = _qp_work_sizes(m, K)
    if fws.shape[0] < nf or iws.shape[0] < ni:
        return ERROR
    for i in range(m):
        if not math.isfinite(u_ref[i]):
            return ERROR
    return _solve_factored(L, u_ref, A, b, lo, hi, feas_rel, dep_tol, max_iter, u, mult, fws, iws, ref_checked)


@njit(**_INL)
def _solve_factored(L, u_ref, A, b, lo, hi, feas_rel, dep_tol, max_iter, u, mult, fws, iws, ref_checked):
    """The QP after the checks of :func:`solve_qp_ws` (``u = clip(u_ref)``, ``mult = 0``, finite ``u_ref``,
    workspace large enough) with ``L`` the Cholesky factor of ``W``: the early exit at a feasible ``u_ref``,
    the normalised rows, :func:`_active_set`, the multipliers and the clip to the box."""
    m = u_ref.shape[0]
    K = A.shape[0]
    if not ref_checked and _feasible_reference(u_ref, A, b, lo, hi, feas_rel):
        for i in range(m):
            u[i] = u_ref[i]
        return OPTIMAL
    pmax = K + 2 * m
    o = m * m  # fws[:m * m] holds L in solve_qp_ws
    N = _view(fws, o, (pmax, m))
    o += pmax * m
    V = _view(fws, o, (pmax, m))
    o += pmax * m
    beta = fws[o:o + pmax]
    o += pmax
    scale = fws[o:o + pmax]
    o += pmax
    lam_c = fws[o:o + pmax]
    o += pmax
    Q = _view(fws, o, (m, m))
    o += m * m
    R = _view(fws, o, (m, m))
    o += m * m
    lam = fws[o:o + m + 1]
    o += m + 1
    x = fws[o:o + m]
    d1 = fws[o + m:o + 2 * m]
    w = fws[o + 2 * m:o + 3 * m]
    z = fws[o + 3 * m:o + 4 * m]
    r = fws[o + 4 * m:o + 5 * m]
    y = fws[o + 5 * m:o + 6 * m]
    src = iws[0:pmax]
    active = iws[pmax:2 * pmax]
    vdone = iws[2 * pmax:3 * pmax]
    act = iws[3 * pmax:3 * pmax + m]
    p, code = _constraint_rows(A, b, lo, hi, L, N, beta, V, src, scale)
    if code != OPTIMAL:
        return code
    for c in range(m + 1):
        lam[c] = 0.0
    for i in range(m):
        r[i] = 0.0
        y[i] = 0.0
        d1[i] = 0.0
    status = _active_set(L, u_ref, N, beta, V, p, feas_rel, dep_tol, max_iter, x, lam_c, active, act, lam, Q, R,
                         d1, w, z, r, y, vdone)
    if status != OPTIMAL:
        return status
    for k in range(p):
        if active[k] == 0:  # lam_c[k] = 0: mult[j] stays 0
            continue
        j = src[k]
        if j < K:
            mult[j] = 2.0 * lam_c[k] / scale[k]
        else:  # an active bound holds exactly
            i = (j - K) % m
            x[i] = lo[i] if j - K < m else hi[i]
    for i in range(m):
        xi = x[i]
        if xi < lo[i]:
            xi = lo[i]
        if xi > hi[i]:
            xi = hi[i]
        if not math.isfinite(xi):
            _fallback_point(u_ref, lo, hi, u)
            for j in range(K):
                mult[j] = 0.0
            return ERROR
        x[i] = xi
    for i in range(m):
        u[i] = x[i]
    return OPTIMAL


@njit(**_JIT)
def solve_qp_into(W, u_ref, A, b, lo, hi, feas_rel, dep_tol, max_iter, u, mult):
    """:func:`solve_qp` writing ``u`` (m,) and the multipliers ``mult`` (K,) in place; returns the status.

    ``mult_j >= 0`` is the multiplier of row ``j`` for the cost ``(u - u_ref)^T W (u - u_ref)``
    (stationarity ``2 W (u - u_ref) = A^T mult + (bound multipliers)``), 0 for inactive and inert rows
    and whenever the status is not 0.  Allocates its workspace; :func:`solve_qp_ws` does not.
    """
    fws, iws = qp_workspace(u_ref.shape[0], A.shape[0])
    return solve_qp_ws(W, u_ref, A, b, lo, hi, feas_rel, dep_tol, max_iter, u, mult, fws, iws)


@njit(**_JIT)
def solve_qp(W, u_ref, A, b, lo, hi, feas_rel, dep_tol, max_iter):
    """Strictly convex QP ``min (u - u_ref)^T W (u - u_ref)`` s.t. ``A u >= b``, ``lo <= u <= hi``.

    Goldfarb-Idnani dual active set (module docstring).

    Parameters
    ----------
    W : ndarray, shape (m, m)
        Symmetric positive definite (only ``(W + W^T) / 2`` is used).
    u_ref : ndarray, shape (m,)
    A : ndarray, shape (K, m)
    b : ndarray, shape (K,)
        ``b_j = -inf``: inert row.
    lo, hi : ndarray, shape (m,)
        ``+-inf`` or beyond ``+-1e29``: no bound.
    feas_rel : float
        Relative feasibility tolerance (:data:`FEAS_REL`).
    dep_tol : float
        Linear-dependence tolerance (:data:`DEP_TOL`).
    max_iter : int
        Bound on add/drop steps (:func:`default_max_iter`).

    Returns
    -------
    u : ndarray, shape (m,)
        The optimum if ``status == 0``, else ``clip(u_ref)``.
    status : int
        0 optimal, 1 infeasible, 2 error.
    """
    u = np.empty(u_ref.shape[0])
    mult = np.empty(A.shape[0])
    status = solve_qp_into(W, u_ref, A, b, lo, hi, feas_rel, dep_tol, max_iter, u, mult)
    return u, status


# ---------------------------------------------------------------------------------------------------------
# least violation


@njit(**_JIT)
def _violation(A, b, u):
    """``V(u) = sum_j max(0, b_j - A_j u)^2`` over the non-inert rows."""
    total = 0.0
    for j in range(A.shape[0]):
        if b[j] == -np.inf:
            continue
        s = b[j]
        for i in range(A.shape[1]):
            s -= A[j, i] * u[i]
        if s > 0.0:
            total += s * s
    return total


@njit(**_JIT)
def _phi_slope(r, q, k, t, c1, c2):
    """``g(t) = -phi'(t) / 2 = sum_j q_j max(0, r_j - t q_j) + c1 - c2 t``."""
    g = c1 - c2 * t
    for j in range(k):
        e = r[j] - t * q[j]
        if e > 0.0:
            g += q[j] * e
    return g


@njit(**_JIT)
def _sift_down(a, start, end):
    """Restore the max-heap property of ``a[start:end]`` below ``start``."""
    root = start
    while True:
        child = 2 * root + 1
        if child >= end:
            return
        if child + 1 < end and a[child] < a[child + 1]:
            child += 1
        if a[root] < a[child]:
            t = a[root]
            a[root] = a[child]
            a[child] = t
            root = child
        else:
            return


@njit(**_JIT)
def _heapsort(a, n):
    """Sort ``a[:n]`` ascending in place, ``O(n log n)`` without allocation."""
    for start in range(n // 2 - 1, -1, -1):
        _sift_down(a, start, n)
    for end in range(n - 1, 0, -1):
        t = a[0]
        a[0] = a[end]
        a[end] = t
        _sift_down(a, 0, end)


@njit(**_JIT)
def _line_search(r, q, k, tmax, c1, c2, bp):
    """Exact ``argmin_{0 <= t <= tmax} phi(t)``, ``phi(t) = sum_j max(0, r_j - t q_j)^2 + c2 t^2 - 2 c1 t``.

    ``phi`` is convex and piecewise quadratic with breakpoints ``r_j / q_j``;
    ``g = -phi' / 2`` is non-increasing, so the segment between breakpoints
    holding its root is found by bisection over the sorted breakpoints
    (``O(k log k)``), and on
    it the root is ``(c1 + sum_J q_j r_j) / (c2 + sum_J q_j^2)`` (``J`` the
    positive terms), clamped to the segment.
    """
    if _phi_slope(r, q, k, 0.0, c1, c2) <= 0.0:
        return 0.0
    if tmax < np.inf and _phi_slope(r, q, k, tmax, c1, c2) >= 0.0:
        return tmax
    nb = 0
    for j in range(k):
        if q[j] != 0.0:
            t = r[j] / q[j]
            if t > 0.0 and t < tmax:
                bp[nb] = t
                nb += 1
    _heapsort(bp, nb)
    a, e = 0, nb  # smallest index with g(bp) <= 0
    while a < e:
        mid = (a + e) // 2
        if _phi_slope(r, q, k, bp[mid], c1, c2) <= 0.0:
            e = mid
        else:
            a = mid + 1
    left = bp[a - 1] if a > 0 else 0.0
    right = bp[a] if a < nb else tmax
    tm = 0.5 * (left + right) if right < np.inf else left + 1.0 + abs(left)
    s1 = c1
    s2 = c2
    for j in range(k):
        if r[j] - tm * q[j] > 0.0:
            s1 += q[j] * r[j]
            s2 += q[j] * q[j]
    if not s2 > 0.0:
        return left
    t = s1 / s2
    if t < left:
        t = left
    if t > right:
        t = right
    return t


@njit(**_JIT)
def _projected_newton(As, bs, k, v, vlo, vhi, v0, delta, iters, r, q, g, d, tm, free, M, y, sol, piv, fidx, bp,
                      vn):
    """Minimise ``V(v) + delta |v - v0|^2`` over ``vlo <= v <= vhi`` from ``v`` (in place).

    ``V(v) = sum_j max(0, bs_j - As_j v)^2``.  At ``v``: ``r = bs - As v``,
    ``J = {r_j > 0}``, gradient ``g = -2 As_J^T r_J + 2 delta (v - v0)``.  A
    coordinate on a bound with the gradient pushing outward is fixed; on the
    free coordinates the Newton step of the current quadratic piece is the
    least-squares solution of ``[As_{J,F}; sqrt(delta) I] d_F = [r_J;
    -sqrt(delta) (v - v0)_F]``.  Coordinates whose step leaves the box at once
    are fixed too and the step recomputed; then the exact line search along
    ``d`` up to the first bound.  Stops when the projected gradient vanishes
    (to rounding) or a step changes nothing.  Scratch: ``r``, ``q``, ``bp`` (k,); ``g``, ``d``, ``tm``,
    ``sol``, ``vn`` (m,); ``free``, ``piv``, ``fidx`` (m,) int; ``M`` (k + m, m); ``y`` (k + m,).
    """
    m = v.shape[0]
    sd = math.sqrt(delta)
    for _ in range(iters):
        nJ = 0
        rr = 0.0
        for j in range(k):
            s = bs[j]
            for i in range(m):
                s -= As[j, i] * v[i]
            r[j] = s
            if s > 0.0:
                nJ += 1
                rr += s * s
        if nJ == 0 and delta == 0.0:
            return
        for i in range(m):
            s = 2.0 * delta * (v[i] - v0[i])
            for j in range(k):
                if r[j] > 0.0:
                    s -= 2.0 * As[j, i] * r[j]
            g[i] = s
        nf = 0
        gmax = 0.0
        for i in range(m):
            fixed = (v[i] <= vlo[i] and g[i] > 0.0) or (v[i] >= vhi[i] and g[i] < 0.0)
            free[i] = 0 if fixed else 1
            if not fixed:
                nf += 1
                gi = abs(g[i]) * max(1.0, abs(v[i]))
                if gi > gmax:
                    gmax = gi
        if nf == 0 or gmax <= 1e-15 * max(1.0, rr):
            return
        while True:
            nf = 0
            for i in range(m):
                if free[i] != 0:
                    fidx[nf] = i
                    nf += 1
            nr = 0
            for j in range(k):
                if r[j] > 0.0:
                    for c in range(nf):
                        M[nr, c] = As[j, fidx[c]]
                    y[nr] = r[j]
                    nr += 1
            if delta > 0.0:
                for c in range(nf):
                    for e in range(nf):
                        M[nr, e] = 0.0
                    M[nr, c] = sd
                    y[nr] = -sd * (v[fidx[c]] - v0[fidx[c]])
                    nr += 1
            _lstsq(M, y, nr, nf, 1e-13, sol, piv)
            for i in range(m):
                d[i] = 0.0
            for c in range(nf):
                d[fidx[c]] = sol[c]
            gd = 0.0
            for i in range(m):
                gd += g[i] * d[i]
            if not gd < 0.0:  # rounding: not a descent direction, use steepest descent
                for i in range(m):
                    d[i] = -g[i] if free[i] != 0 else 0.0
            jam = False
            for i in range(m):
                t = np.inf
                if d[i] > 0.0:
                    t = (vhi[i] - v[i]) / d[i]
                elif d[i] < 0.0:
                    t = (vlo[i] - v[i]) / d[i]
                tm[i] = t
                if free[i] != 0 and t <= 0.0:
                    free[i] = 0
                    jam = True
            if not jam:
                break
            nf = 0
            for i in range(m):
                if free[i] != 0:
                    nf += 1
            if nf == 0:
                return
        tmax = np.inf
        for i in range(m):
            if tm[i] < tmax:
                tmax = tm[i]
        for j in range(k):
            s = 0.0
            for i in range(m):
                s += As[j, i] * d[i]
            q[j] = s
        c1 = 0.0
        c2 = 0.0
        if delta > 0.0:
            for i in range(m):
                c1 -= delta * (v[i] - v0[i]) * d[i]
                c2 += delta * d[i] * d[i]
        t = _line_search(r, q, k, tmax, c1, c2, bp)
        if not t > 0.0:
            return
        same = True
        for i in range(m):
            x = v[i] + t * d[i]
            if t == tmax and tm[i] <= tmax:  # land exactly on the bound(s) that stopped the step
                x = vhi[i] if d[i] > 0.0 else vlo[i]
            if x < vlo[i]:
                x = vlo[i]
            if x > vhi[i]:
                x = vhi[i]
            if x != v[i]:
                same = False
            vn[i] = x
        if same:
            return
        for i in range(m):
            v[i] = vn[i]


@njit(**_JIT)
def _least_violating_candidate(A, b, lo, hi, u_ref, u, best, c):
    """Last resort: the least violating of ``clip(u_ref)``, each row's box maximiser and (m <= 6) the vertices.

    Scratch ``best``, ``c`` (m,).
    """
    m = u_ref.shape[0]
    K = A.shape[0]
    _fallback_point(u_ref, lo, hi, best)
    bv = _violation(A, b, best)
    for j in range(K):
        for i in range(m):
            a = A[j, i]
            c[i] = hi[i] if a > 0.0 else (lo[i] if a < 0.0 else best[i])
        cv = _violation(A, b, c)
        if cv < bv and math.isfinite(cv):
            bv = cv
            best[:] = c
    if m <= 6:
        for mask in range(1 << m):
            for i in range(m):
                c[i] = hi[i] if (mask >> i) & 1 else lo[i]
            cv = _violation(A, b, c)
            if cv < bv and math.isfinite(cv):
                bv = cv
                best[:] = c
    for i in range(m):
        u[i] = best[i] if math.isfinite(best[i]) else 0.0


@njit(**_JIT)
def least_violation_ws(W, u_ref, A, b, lo, hi, feas_rel, dep_tol, max_iter, u, fws, iws):
    """:func:`least_violation_into` on a caller's workspace (:func:`lv_workspace`): no allocation.

    Returns the status (1, or 2 on failure or a workspace too small for ``(m, K)``).  Two inputs go to the
    dedicated solver :func:`c3bf._numba.lv2.least_violation_2` (same problem and contract), others to
    :func:`least_violation_ws_general`.
    """
    if u_ref.shape[0] == 2:
        nf, ni = _lv_work_sizes(2, A.shape[0])
        if fws.shape[0] >= nf and iws.shape[0] >= ni:
            return _lv2.least_violation_2(W, u_ref, A, b, lo, hi, feas_rel, dep_tol, max_iter, u, fws, iws)
    return least_violation_ws_general(W, u_ref, A, b, lo, hi, feas_rel, dep_tol, max_iter, u, fws, iws)


@njit(**_JIT)
def least_violation_ws_general(W, u_ref, A, b, lo, hi, feas_rel, dep_tol, max_iter, u, fws, iws):
    """:func:`least_violation_ws` for any ``m`` (projected Newton with pivoted QR, tie-break by :func:`solve_qp_ws`).

    Returns the status (1, or 2 on failure or a workspace too small for ``(m, K)``).  The reference of the
    two-input solver's tests (:mod:`c3bf._numba.lv2`).
    """
    m = u_ref.shape[0]
    K = A.shape[0]
    _fallback_point(u_ref, lo, hi, u)
    nf, ni = _lv_work_sizes(m, K)
    if fws.shape[0] < nf or iws.shape[0] < ni:
        return ERROR
    qf, qi = _qp_work_sizes(m, K)
    qfws = fws[:qf]
    qiws = iws[:qi]
    o = qf
    L = fws[o:o + m * m].reshape((m, m))
    o += m * m
    Wv = fws[o:o + m * m].reshape((m, m))
    o += m * m
    As = fws[o:o + K * m].reshape((K, m))
    o += K * m
    Mr = fws[o:o + K * m].reshape((K, m))
    o += K * m
    Mn = fws[o:o + (K + m) * m].reshape((K + m, m))
    o += (K + m) * m
    yn = fws[o:o + K + m]
    o += K + m
    bs = fws[o + 0 * K:o + 1 * K]
    r1 = fws[o + 1 * K:o + 2 * K]
    size = fws[o + 2 * K:o + 3 * K]
    b2 = fws[o + 3 * K:o + 4 * K]
    mult = fws[o + 4 * K:o + 5 * K]
    qn = fws[o + 5 * K:o + 6 * K]
    bpn = fws[o + 6 * K:o + 7 * K]
    o += 7 * K
    cc = fws[o + 0 * m:o + 1 * m]
    D = fws[o + 1 * m:o + 2 * m]
    vlo = fws[o + 2 * m:o + 3 * m]
    vhi = fws[o + 3 * m:o + 4 * m]
    vref = fws[o + 4 * m:o + 5 * m]
    v0 = fws[o + 5 * m:o + 6 * m]
    v = fws[o + 6 * m:o + 7 * m]
    u1 = fws[o + 7 * m:o + 8 * m]
    x2 = fws[o + 8 * m:o + 9 * m]
    u2 = fws[o + 9 * m:o + 10 * m]
    best = fws[o + 10 * m:o + 11 * m]
    cand = fws[o + 11 * m:o + 12 * m]
    gn = fws[o + 12 * m:o + 13 * m]
    dn = fws[o + 13 * m:o + 14 * m]
    tmn = fws[o + 14 * m:o + 15 * m]
    soln = fws[o + 15 * m:o + 16 * m]
    vnn = fws[o + 16 * m:o + 17 * m]
    o = qi
    keep = iws[o:o + K]
    o += K
    freen = iws[o + 0 * m:o + 1 * m]
    pivn = iws[o + 1 * m:o + 2 * m]
    fidxn = iws[o + 2 * m:o + 3 * m]
    ok = True
    for i in range(m):
        if not math.isfinite(u_ref[i]):
            ok = False
    k = 0
    for j in range(K):
        if b[j] == -np.inf:
            continue
        if not math.isfinite(b[j]):
            ok = False
        nz = False
        for i in range(m):
            if not math.isfinite(A[j, i]):
                ok = False
            elif A[j, i] != 0.0:
                nz = True
        if nz:
            keep[k] = j
            k += 1
    if ok:
        ok = _cholesky(W, L)
    if not ok:
        _least_violating_candidate(A, b, lo, hi, u_ref, u, best, cand)
        return ERROR
    if k == 0:  # V is constant
        return INFEASIBLE
    # scaled variables u = c + D v
    for i in range(m):
        has_lo = lo[i] > -1e29
        has_hi = hi[i] < 1e29
        if has_lo and has_hi:
            cc[i] = 0.5 * (lo[i] + hi[i])
            D[i] = 0.5 * (hi[i] - lo[i])
        else:
            cc[i] = 0.0
            cn = 0.0
            for e in range(k):
                cn += A[keep[e], i] * A[keep[e], i]
            cn = math.sqrt(cn)
            D[i] = 1.0 / cn if cn > 0.0 else 1.0
        if not D[i] > 0.0 or not math.isfinite(D[i]):
            D[i] = 1.0
        vlo[i] = (lo[i] - cc[i]) / D[i] if has_lo else -np.inf
        vhi[i] = (hi[i] - cc[i]) / D[i] if has_hi else np.inf
    sig = 1e-300
    for e in range(k):
        j = keep[e]
        s = b[j]
        for i in range(m):
            As[e, i] = A[j, i] * D[i]
            s -= A[j, i] * cc[i]
            if abs(As[e, i]) > sig:
                sig = abs(As[e, i])
        bs[e] = s
        if abs(s) > sig:
            sig = abs(s)
    for e in range(k):
        bs[e] /= sig
        for i in range(m):
            As[e, i] /= sig
    for i in range(m):
        vref[i] = (u_ref[i] - cc[i]) / D[i]
        x = vref[i]
        if x < vlo[i]:
            x = vlo[i]
        if x > vhi[i]:
            x = vhi[i]
        v0[i] = x
        v[i] = x
    # stage 1: argmin V, warm-started on V + delta |v - v0|^2
    iters = 50 + 5 * (m + k)
    _projected_newton(As, bs, k, v, vlo, vhi, v0, 1e-7, iters, r1, qn, gn, dn, tmn, freen, Mn, yn,
                      soln, pivn, fidxn, bpn, vnn)
    _projected_newton(As, bs, k, v, vlo, vhi, v0, 0.0, iters, r1, qn, gn, dn, tmn, freen, Mn, yn,
                      soln, pivn, fidxn, bpn, vnn)
    for i in range(m):
        if not math.isfinite(v[i]):
            _least_violating_candidate(A, b, lo, hi, u_ref, u, best, cand)
            return ERROR
        x = cc[i] + D[i] * v[i]
        if x < lo[i]:
            x = lo[i]
        if x > hi[i]:
            x = hi[i]
        u1[i] = x
    V1 = _violation(A, b, u1)
    if not math.isfinite(V1):
        _least_violating_candidate(A, b, lo, hi, u_ref, u, best, cand)
        return ERROR
    for i in range(m):
        u[i] = u1[i]
    # stage 2: nearest point to u_ref (W metric) on the optimal face
    nJ = 0
    for e in range(k):
        s = bs[e]
        z = abs(bs[e])
        for i in range(m):
            s -= As[e, i] * v[i]
            z += abs(As[e, i]) * abs(v[i])
        r1[e] = s
        size[e] = z
        if s > 1e-12 * z:
            nJ += 1
    if nJ >= m:
        # the violated rows have full column rank: V is strictly convex near v1, the minimiser is unique
        n = 0
        for e in range(k):
            if r1[e] > 1e-12 * size[e]:
                for i in range(m):
                    Mr[n, i] = As[e, i]
                n += 1
        if _singular_ratio(Mr, nJ, m) > 1e-6:
            return INFEASIBLE
    for i in range(m):
        for e in range(m):
            Wv[i, e] = D[i] * 0.5 * (W[i, e] + W[e, i]) * D[e]
    for attempt in range(3):
        loosen = 1e-13 if attempt == 0 else (1e-11 if attempt == 1 else 1e-9)
        for e in range(k):
            s = r1[e] if r1[e] > 0.0 else 0.0
            b2[e] = bs[e] - s - loosen * size[e]
        st = solve_qp_ws(Wv, vref, As[:k], b2[:k], vlo, vhi, feas_rel, dep_tol, max_iter, x2, mult[:k], qfws,
                         qiws)
        if st != OPTIMAL:
            continue
        for i in range(m):
            x = cc[i] + D[i] * x2[i]
            if x < lo[i]:
                x = lo[i]
            if x > hi[i]:
                x = hi[i]
            u2[i] = x
        if _violation(A, b, u2) <= V1 * (1.0 + 1e-8):
            for i in range(m):
                u[i] = u2[i]
            return INFEASIBLE
    return INFEASIBLE


@njit(**_JIT)
def _lv_work_sizes(m, K):
    """Lengths ``(floats, ints)`` of the workspace of :func:`least_violation_ws` (it holds a QP workspace)."""
    qf, qi = _qp_work_sizes(m, K)
    return qf + 2 * m * m + 2 * K * m + (K + m) * m + (K + m) + 7 * K + 17 * m, qi + K + 3 * m



@njit(**_JIT)
def lv_workspace(m, K):
    """Workspace ``(fws, iws)`` of :func:`least_violation_ws` for ``m`` inputs and up to ``K`` rows (reusable)."""
    nf, ni = _lv_work_sizes(m, K)
    return np.empty(nf), np.empty(ni, dtype=np.int64)


@njit(**_JIT)
def least_violation_into(W, u_ref, A, b, lo, hi, feas_rel, dep_tol, max_iter, u):
    """:func:`least_violation` writing ``u`` (m,) in place; returns the status (1, or 2 on failure).

    Allocates its workspace; :func:`least_violation_ws` does not.
    """
    fws, iws = lv_workspace(u_ref.shape[0], A.shape[0])
    return least_violation_ws(W, u_ref, A, b, lo, hi, feas_rel, dep_tol, max_iter, u, fws, iws)


@njit(**_JIT)
def least_violation(W, u_ref, A, b, lo, hi, feas_rel, dep_tol, max_iter):
    """Exact least-violating input (module docstring; as :func:`c3bf.qp.solve_least_violation_exact`): ``(u, status)``.

    Minimises ``V(u) = sum_j max(0, b_j - A_j u)^2`` over ``lo <= u <= hi``, ties broken toward ``u_ref`` in
    the ``W`` metric.  Arguments as :func:`solve_qp` (``max_iter`` is the tie-break QP's).  Status 1
    (``infeasible``: the fallback answer) or 2 (``error``: non-finite data or a failed stage 1; then the least
    violating of a few box points).  ``u`` is finite and in the box.
    """
    u = np.empty(u_ref.shape[0])
    status = least_violation_into(W, u_ref, A, b, lo, hi, feas_rel, dep_tol, max_iter, u)
    return u, status


# ---------------------------------------------------------------------------------------------------------
# rows in parallel


@njit(**_JIT_PAR)
def solve_qp_rows(W, U, A, b, lo, hi, feas_rel, dep_tol, max_iter):
    """:func:`solve_qp` for each row: ``U`` (R, m), ``A`` (R, K, m), ``b`` (R, K); ``W``, ``lo``, ``hi`` shared.

    Returns ``(u (R, m), status (R,) int8)``; chunks of rows run in parallel (``prange``), one workspace each.
    """
    R, m = U.shape
    K = A.shape[1]
    out = np.empty((R, m))
    status = np.empty(R, dtype=np.int8)
    chunk = 32
    for c in prange((R + chunk - 1) // chunk):
        fws, iws = qp_workspace(m, K)
        mult = np.empty(K)
        for i in range(c * chunk, min(R, (c + 1) * chunk)):
            status[i] = solve_qp_ws(W, U[i], A[i], b[i], lo, hi, feas_rel, dep_tol, max_iter, out[i], mult, fws,
                                    iws)
    return out, status


@njit(**_JIT_PAR)
def least_violation_rows(W, U, A, b, lo, hi, feas_rel, dep_tol, max_iter):
    """:func:`least_violation` for each row (shapes as :func:`solve_qp_rows`): ``(u (R, m), status (R,) int8)``."""
    R, m = U.shape
    K = A.shape[1]
    out = np.empty((R, m))
    status = np.empty(R, dtype=np.int8)
    chunk = 8
    for c in prange((R + chunk - 1) // chunk):
        fws, iws = lv_workspace(m, K)
        for i in range(c * chunk, min(R, (c + 1) * chunk)):
            status[i] = least_violation_ws(W, U[i], A[i], b[i], lo, hi, feas_rel, dep_tol, max_iter, out[i], fws,
                                           iws)
    return out, status


# ---------------------------------------------------------------------------------------------------------
# validated entry points (NumPy arrays in, NumPy arrays out)


def _float_array(name: str, value: ArrayLike, shape: tuple, allow_neg_inf: bool = False) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise C3BFInputError(f"{name}: expected a float array of shape {shape}, got {type(value).__name__}") from exc
    if arr.shape != shape:
        raise C3BFInputError(f"{name}: expected shape {shape}, got {arr.shape}")
    bad = np.isnan(arr) | (arr == np.inf) | ((arr == -np.inf) & (not allow_neg_inf))
    if bad.any():
        what = "finite values or -inf (inert row)" if allow_neg_inf else "finite values"
        raise C3BFInputError(f"{name}: expected {what}, got {arr[bad].flat[0]!r}")
    return np.ascontiguousarray(arr)


def _check_common(W, m: int, lo, hi) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if m < 1:
        raise C3BFInputError(f"u_ref: expected at least one input, got {m}")
    W = _float_array("W", W, (m, m))
    Ws = 0.5 * (W + W.T)
    eig = np.linalg.eigvalsh(Ws)
    if not eig[0] > 1e-14 * max(abs(eig[-1]), 1e-300):
        raise C3BFInputError(f"W: expected a symmetric positive definite matrix, got eigenvalues {eig}")
    if lo is None:
        lo_ = np.full(m, -np.inf)
    else:
        lo_ = np.asarray(lo, dtype=float)
        if lo_.shape != (m,) or np.isnan(lo_).any() or (lo_ == np.inf).any():
            raise C3BFInputError(f"lo: expected shape ({m},) without NaN or +inf, got {lo_!r}")
    if hi is None:
        hi_ = np.full(m, np.inf)
    else:
        hi_ = np.asarray(hi, dtype=float)
        if hi_.shape != (m,) or np.isnan(hi_).any() or (hi_ == -np.inf).any():
            raise C3BFInputError(f"hi: expected shape ({m},) without NaN or -inf, got {hi_!r}")
    if np.any(lo_ > hi_):
        raise C3BFInputError(f"lo, hi: expected lo <= hi, got lo={lo_}, hi={hi_}")
    return W, np.ascontiguousarray(lo_), np.ascontiguousarray(hi_)


def _check_problem(W, u_ref, A, b, lo, hi):
    u_ref = np.asarray(u_ref, dtype=float)
    if u_ref.ndim != 1:
        raise C3BFInputError(f"u_ref: expected shape (m,), got {u_ref.shape}")
    m = u_ref.shape[0]
    W, lo_, hi_ = _check_common(W, m, lo, hi)
    u_ref = _float_array("u_ref", u_ref, (m,))
    A = np.asarray(A, dtype=float)
    if A.ndim != 2 or A.shape[1] != m:
        raise C3BFInputError(f"A: expected shape (K, {m}), got {A.shape}")
    k = A.shape[0]
    A = _float_array("A", A, (k, m))
    b = _float_array("b", b, (k,), allow_neg_inf=True)
    return W, u_ref, A, b, lo_, hi_


def _check_rows(W, U, A, b, lo, hi):
    U = np.asarray(U, dtype=float)
    if U.ndim != 2:
        raise C3BFInputError(f"U: expected shape (R, m), got {U.shape}")
    R, m = U.shape
    W, lo_, hi_ = _check_common(W, m, lo, hi)
    U = _float_array("U", U, (R, m))
    A = np.asarray(A, dtype=float)
    if A.ndim != 3 or A.shape[0] != R or A.shape[2] != m:
        raise C3BFInputError(f"A: expected shape ({R}, K, {m}), got {A.shape}")
    A = _float_array("A", A, A.shape)
    b = _float_array("b", b, A.shape[:2], allow_neg_inf=True)
    return W, U, A, b, lo_, hi_


def _validated(kernel: Any, check: Callable, W: ArrayLike, U: ArrayLike, A: ArrayLike, b: ArrayLike, lo: Any, hi: Any,
               feas_rel: float, dep_tol: float, max_iter: int | None) -> Any:
    """``kernel`` on the input as ``check`` validates it (one problem or rows of problems; the row count of
    ``A`` is its second-to-last axis), ``max_iter`` defaulting to :func:`default_max_iter`: the one body of
    the four ``*_checked`` entry points, whose signatures are parallel so that each documents itself."""
    W, U, A, b, lo_, hi_ = check(W, U, A, b, lo, hi)
    it = default_max_iter(A.shape[-2], U.shape[-1]) if max_iter is None else int(max_iter)
    return kernel(W, U, A, b, lo_, hi_, float(feas_rel), float(dep_tol), it)


def solve_qp_checked(
    W: ArrayLike,
    u_ref: ArrayLike,
    A: ArrayLike,
    b: ArrayLike,
    lo: ArrayLike | None = None,
    hi: ArrayLike | None = None,
    *,
    feas_rel: float = FEAS_REL,
    dep_tol: float = DEP_TOL,
    max_iter: int | None = None,
) -> tuple[np.ndarray, int]:
    """The CBF-QP ``min (u - u_ref)^T W (u - u_ref)`` s.t. ``A u >= b``, ``lo <= u <= hi``, validated.

    Parameters
    ----------
    W : array_like, shape (m, m)
        Symmetric positive definite tracking weight.
    u_ref : array_like, shape (m,)
        Reference input.
    A : array_like, shape (K, m)
    b : array_like, shape (K,)
        Rows ``A_j u >= b_j``; ``b_j = -inf`` marks an inert (masked) row.
    lo, hi : array_like, shape (m,), optional
        Input bounds; None, ``+-inf`` or beyond ``+-1e29`` for none.
    feas_rel, dep_tol, max_iter
        Tolerances and iteration bound of :func:`solve_qp` (defaults :data:`FEAS_REL`, :data:`DEP_TOL`,
        :func:`default_max_iter`).

    Returns
    -------
    u : ndarray, shape (m,)
        The optimum (status 0), else ``clip(u_ref)``; always finite and in the box.
    status : int
        0 optimal, 1 infeasible, 2 error (``c3bf.filter.Status`` values).

    Raises
    ------
    C3BFInputError
        On a shape mismatch, NaN or +inf data, ``W`` not symmetric positive definite or ``lo > hi``.
    """
    u, status = _validated(solve_qp, _check_problem, W, u_ref, A, b, lo, hi, feas_rel, dep_tol, max_iter)
    return u, int(status)


def least_violation_checked(
    W: ArrayLike,
    u_ref: ArrayLike,
    A: ArrayLike,
    b: ArrayLike,
    lo: ArrayLike | None = None,
    hi: ArrayLike | None = None,
    *,
    feas_rel: float = FEAS_REL,
    dep_tol: float = DEP_TOL,
    max_iter: int | None = None,
) -> tuple[np.ndarray, int]:
    """The least-violating input ``argmin V(u) = sum_j max(0, b_j - A_j u)^2`` over the box, validated.

    Among the minimisers, the one nearest ``u_ref`` in the ``W`` metric (module docstring).  Parameters as
    :func:`solve_qp_checked` (``max_iter`` bounds the tie-break QP).

    Returns
    -------
    u : ndarray, shape (m,)
        Finite and in the box; ``slack = max(0, b - A u)`` is the caller's to compute.
    status : int
        1 (infeasible: the fallback answer) or 2 (error: stage 1 failed; the least violating of a few box
        points).

    Raises
    ------
    C3BFInputError
        As :func:`solve_qp_checked`.
    """
    u, status = _validated(least_violation, _check_problem, W, u_ref, A, b, lo, hi, feas_rel, dep_tol, max_iter)
    return u, int(status)


def solve_qp_rows_checked(
    W: ArrayLike,
    U: ArrayLike,
    A: ArrayLike,
    b: ArrayLike,
    lo: ArrayLike | None = None,
    hi: ArrayLike | None = None,
    *,
    feas_rel: float = FEAS_REL,
    dep_tol: float = DEP_TOL,
    max_iter: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`solve_qp_checked` for ``R`` problems sharing ``W`` and the box, rows in parallel.

    Parameters
    ----------
    W : array_like, shape (m, m)
    U : array_like, shape (R, m)
        Reference inputs.
    A : array_like, shape (R, K, m)
    b : array_like, shape (R, K)
        Pad problems with fewer rows with ``b = -inf`` (inert).
    lo, hi, feas_rel, dep_tol, max_iter
        As :func:`solve_qp_checked`.

    Returns
    -------
    u : ndarray, shape (R, m)
    status : ndarray of int8, shape (R,)
    """
    return _validated(solve_qp_rows, _check_rows, W, U, A, b, lo, hi, feas_rel, dep_tol, max_iter)


def least_violation_rows_checked(
    W: ArrayLike,
    U: ArrayLike,
    A: ArrayLike,
    b: ArrayLike,
    lo: ArrayLike | None = None,
    hi: ArrayLike | None = None,
    *,
    feas_rel: float = FEAS_REL,
    dep_tol: float = DEP_TOL,
    max_iter: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`least_violation_checked` for ``R`` problems (shapes as :func:`solve_qp_rows_checked`).

    Returns
    -------
    u : ndarray, shape (R, m)
    status : ndarray of int8, shape (R,)
    """
    return _validated(least_violation_rows, _check_rows, W, U, A, b, lo, hi, feas_rel, dep_tol, max_iter)


@njit(**_JIT)
def closed_form_into(w, u_ref, a, b, lo, hi, u, ts):
    """:func:`c3bf.qp.closed_form.closed_form` compiled (same operations, same order): writes ``u``.

    ``min (u - u_ref)^T diag(w) (u - u_ref)`` s.t. ``a^T u >= b``, ``lo <= u <= hi`` (``+-inf`` for a
    missing bound): ``u(t) = clip(u_ref + t W^{-1} a)`` with the multiplier ``t >= 0`` found on the
    segment of the piecewise-linear ``phi(t) = a^T u(t)`` that crosses ``b``.  Returns OPTIMAL, or
    INFEASIBLE with the box point maximising ``a^T u``.  Scratch ``ts`` (2 m,).
    """
    m = u_ref.shape[0]
    phi0 = 0.0
    for i in range(m):
        ri = u_ref[i]
        ui = lo[i] if ri < lo[i] else (hi[i] if ri > hi[i] else ri)
        u[i] = ui
        phi0 += a[i] * ui
    if phi0 >= b:
        return OPTIMAL
    phi = 0.0
    den = 0.0
    for i in range(m):
        phi += a[i] * u_ref[i]
        den += a[i] * (a[i] / w[i])
    if den > 0.0:
        t = (b - phi) / den
        if t >= 0.0:
            inside = True
            for i in range(m):
                e = u_ref[i] + (a[i] / w[i]) * t
                if e < lo[i] or e > hi[i]:
                    inside = False
            if inside:
                for i in range(m):
                    u[i] = u_ref[i] + (a[i] / w[i]) * t
                return OPTIMAL
    phimax = 0.0
    for i in range(m):  # u holds clip(u_ref)
        e = hi[i] if a[i] > 0.0 else (lo[i] if a[i] < 0.0 else u[i])
        phimax += a[i] * e
    if phimax < b:
        for i in range(m):
            u[i] = hi[i] if a[i] > 0.0 else (lo[i] if a[i] < 0.0 else u[i])
        return INFEASIBLE
    nt = 0
    for i in range(m):
        di = a[i] / w[i]
        if di != 0.0:
            t1 = (hi[i] - u_ref[i]) / di
            t2 = (lo[i] - u_ref[i]) / di
            if t1 >= 0.0 and t1 - t1 == 0.0:
                ts[nt] = t1
                nt += 1
            if t2 >= 0.0 and t2 - t2 == 0.0:
                ts[nt] = t2
                nt += 1
    ts[:nt].sort()
    prev_t = 0.0
    prev_phi = phi0
    for k in range(nt):
        t = ts[k]
        phi = 0.0
        for i in range(m):
            e = u_ref[i] + t * (a[i] / w[i])
            phi += a[i] * (lo[i] if e < lo[i] else (hi[i] if e > hi[i] else e))
        if phi >= b:
            lam = prev_t + (t - prev_t) * (b - prev_phi) / (phi - prev_phi) if phi > prev_phi else t
            for i in range(m):
                e = u_ref[i] + lam * (a[i] / w[i])
                u[i] = lo[i] if e < lo[i] else (hi[i] if e > hi[i] else e)
            return OPTIMAL
        prev_t = t
        prev_phi = phi
    for i in range(m):
        u[i] = hi[i] if a[i] > 0.0 else (lo[i] if a[i] < 0.0 else u[i])
    return OPTIMAL
