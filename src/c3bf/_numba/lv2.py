"""The exact least-violating input for two inputs (``m = 2``), compiled (numba).

The same problem, method and return contract as the general-``m`` solver
:func:`c3bf._numba.qp.least_violation_ws_general` (module docstring of :mod:`c3bf._numba.qp`, "The
least-violation problem"), written for two variables so that every step is a closed form on scalars:
a minimiser of

.. math::

    V(u) = \\sum_j \\max(0,\\ b_j - A_j u)^2 \\quad\\text{over}\\quad u_{min} \\le u \\le u_{max},

and among the minimisers the one nearest ``u_ref`` in the ``W`` metric.  In the scaled variables of the
general solver, ``u = c + D v`` (a finite box becomes ``[-1, 1]^2``; an unbounded coordinate gets a
unit-norm column of ``A``; ``A, b`` divided by their largest entry), with the same formulas, so that its
tolerances keep their meaning:

1. ``v1 = argmin V`` by projected Newton from ``clip(v_ref)``.  At ``v``, ``r = b_s - A_s v``, ``J = {r_j >
   0}``; a coordinate on a bound with the gradient ``g = -2 A_J^T r_J`` pushing outward is fixed.  On two
   free coordinates the step solves the normal equations ``(A_J^T A_J) d = A_J^T r_J`` in closed form
   (pivot on the larger column; the Schur complement ``R_11^2 = |a_o - mu a_p|^2`` is recomputed from the
   rows when the one-pass value cancels, and ``R_11 <= 1e-13 R_00`` means rank one: the basic
   least-squares step along the pivot column, as the general solver's pivoted QR); on one free
   coordinate it is ``d_i = (A_J^T r_J)_i / (A_J^T A_J)_{ii}``.  The exact line search of the convex
   piecewise-quadratic ``phi(t) = V(v + t d)`` walks the breakpoints ``r_j / q_j`` (``q = A_s d``) in
   increasing order from ``t = 0`` (one scan per crossed breakpoint, no sort): on each piece the root of
   ``phi'`` is ``sum_P q_j r_j / sum_P q_j^2`` (``P`` the rows positive on the piece).
2. Tie-break, skipped when the rows violated at ``v1`` (``r_j > 1e-12 (|b_j| + |A_j| |v1|)``) number two
   or more and ``sigma_min / sigma_max > 1e-6`` (from the eigenvalues of their 2 x 2 Gram matrix): the
   strictly convex QP ``min (v - v_ref)^T D W D (v - v_ref)`` s.t. ``A_j v >= b_j - s*_j - tau_j`` and the
   box, ``s* = max(0, r(v1))``, ``tau_j = eps (|b_j| + |A_j| |v1|)``, ``eps = 1e-13`` (then ``1e-11``,
   ``1e-9`` if the QP fails), solved by the dual active-set method of Goldfarb and Idnani specialised to
   two variables (at most two active constraints; ``Q``, ``R`` of the active rows in closed form; the
   same most-violated choice, ``feas_rel`` / ``dep_tol`` tests and recomputation of the iterate from the
   active set as :func:`c3bf._numba.qp.solve_qp_ws`); taken if it does not raise ``V`` by more than
   ``1e-8`` relative.

Conventions as :mod:`c3bf._numba.qp`: a bound beyond ``+-1e29`` or infinite is no bound; a row with
``b_j = -inf`` is inert, a zero row a constant of ``V``; status 1 (the fallback answer) or 2 (non-finite
data, ``W`` not positive definite, a failed stage 1: then the least violating of ``clip(u_ref)``, each
row's box maximiser and the four box vertices); ``u`` finite and in the box (``clip(u_ref)`` when ``V`` is
constant).  The module imports nothing from :mod:`c3bf._numba.qp` (which dispatches ``m = 2`` here).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from c3bf._numba import views

__all__ = ["least_violation_2", "lv2_work_sizes"]

OPTIMAL, INFEASIBLE, ERROR = 0, 1, 2

_JIT = dict(cache=True, fastmath=False, error_model="numpy", nogil=True)
#: the helpers are inlined into least_violation_2 (scalars in registers, no array-argument reference counting)
_INL = dict(_JIT, inline="always")


_borrow = views.borrow


@njit(**_INL)
def _unit_row(fws, o):
    """``(d, a / d, b / d)`` for the row ``(a, b) = fws[o], fws[o + 1]`` and ``d = |(a, b)|``: the one-row
    Q R of the active set (``R = d``, ``Q = (a, b) / d``), after a constraint is added or dropped; the caller
    tests ``d > 0``."""
    a = fws[o]
    b = fws[o + 1]
    d = math.sqrt(a * a + b * b)
    return d, a / d, b / d


@njit(**_JIT)
def lv2_work_sizes(K: int) -> tuple[int, int]:
    """Lengths ``(floats, ints)`` of the scratch :func:`least_violation_2` uses for ``K`` rows.

    ``13 K + 20`` floats, ``3 K + 8`` ints: less than the general workspace
    (:func:`c3bf._numba.qp.lv_workspace` with ``m = 2``), which is what callers pass.
    """
    return 13 * K + 20, 3 * K + 8


@njit(**_INL)
def _violation2(A, b, u0, u1):
    """``V(u) = sum_j max(0, b_j - A_j u)^2`` over the non-inert rows."""
    total = 0.0
    for j in range(A.shape[0]):
        if b[j] == -np.inf:
            continue
        s = b[j] - A[j, 0] * u0 - A[j, 1] * u1
        if s > 0.0:
            total += s * s
    return total


@njit(**_INL)
def _clip(x, lo, hi):
    """``min(max(x, lo), hi)`` in the order of the general solver (``lo`` first)."""
    if x < lo:
        x = lo
    if x > hi:
        x = hi
    return x


@njit(**_INL)
def _candidate2(A, b, lo, hi, u_ref, u):
    """Last resort: the least violating of ``clip(u_ref)``, each row's box maximiser and the box vertices."""
    c0 = u_ref[0] if math.isfinite(u_ref[0]) else 0.0
    c1 = u_ref[1] if math.isfinite(u_ref[1]) else 0.0
    best0 = _clip(c0, lo[0], hi[0])
    best1 = _clip(c1, lo[1], hi[1])
    bv = _violation2(A, b, best0, best1)
    for j in range(A.shape[0]):
        a0 = A[j, 0]
        a1 = A[j, 1]
        c0 = hi[0] if a0 > 0.0 else (lo[0] if a0 < 0.0 else best0)
        c1 = hi[1] if a1 > 0.0 else (lo[1] if a1 < 0.0 else best1)
        cv = _violation2(A, b, c0, c1)
        if cv < bv and math.isfinite(cv):
            bv = cv
            best0 = c0
            best1 = c1
    for mask in range(4):
        c0 = hi[0] if mask & 1 else lo[0]
        c1 = hi[1] if mask & 2 else lo[1]
        cv = _violation2(A, b, c0, c1)
        if cv < bv and math.isfinite(cv):
            bv = cv
            best0 = c0
            best1 = c1
    u[0] = best0 if math.isfinite(best0) else 0.0
    u[1] = best1 if math.isfinite(best1) else 0.0


@njit(**_INL)
def _line_search2(fws, oR, oQ, oP, k, tmax, c1, c2):
    """Exact ``argmin_{0 <= t <= tmax} phi(t)``, ``phi(t) = sum_j max(0, r_j - t q_j)^2 + c2 t^2 - 2 c1 t`` (convex).

    ``g(t) = -phi'(t) / 2 = sum_j q_j max(0, r_j - t q_j) + c1 - c2 t`` is non-increasing.  From ``t = 0``
    the pieces between consecutive breakpoints ``r_j / q_j`` are visited in increasing order (the next
    breakpoint by one scan, no sort); on a piece the root of ``g`` is ``(c1 + sum_P q_j r_j) / (c2 +
    sum_P q_j^2)`` (``P`` the rows positive there, read at the middle of the piece); the first piece that
    holds it ends the search.  ``r`` at ``fws[oR:]``, ``q`` at ``fws[oQ:]``, the breakpoints written to
    ``fws[oP:]`` (``k`` each).
    """
    g = c1
    for j in range(k):
        rj = fws[oR + j]
        qj = fws[oQ + j]
        g += qj * (rj if rj > 0.0 else 0.0)
        t = rj / qj if qj != 0.0 else np.inf
        fws[oP + j] = t if (t > 0.0 and t < tmax) else np.inf
    if g <= 0.0:
        return 0.0
    if tmax < np.inf:  # phi non-increasing up to tmax (flat included): tmax, as the general solver
        g = c1 - c2 * tmax
        for j in range(k):
            e = fws[oR + j] - tmax * fws[oQ + j]
            g += fws[oQ + j] * (e if e > 0.0 else 0.0)
        if g >= 0.0:
            return tmax
    left = 0.0
    for _ in range(k + 1):
        right = tmax
        for j in range(k):
            t = fws[oP + j]
            right = min(right, t if t > left else np.inf)
        tm = 0.5 * (left + right) if right < np.inf else left + 1.0 + abs(left)
        s1 = c1
        s2 = c2
        for j in range(k):  # branch-free sums over the rows positive on the piece
            rj = fws[oR + j]
            qj = fws[oQ + j]
            qp = qj if rj - tm * qj > 0.0 else 0.0
            s1 += qp * rj
            s2 += qp * qp
        if not s2 > 0.0:  # no row positive on the piece: phi is flat there
            return left
        t = s1 / s2
        if t <= right:
            return t if t > left else left
        if right >= tmax:
            return tmax
        left = right
    return left


@njit(**_INL)
def _newton_step2(fws, oA, oR, k, G00, G01, G11, h0, h1, delta, e0, e1):
    """Least-squares step ``d`` of ``[A_J; sqrt(delta) I] d = [r_J; e / sqrt(delta)]`` on both coordinates.

    ``J = {r_j > 0}``; the caller passes ``G = A_J^T A_J + delta I`` and ``h = A_J^T r_J + e`` (one pass),
    ``e = -delta (v - v_0)``.  Pivot ``p`` = the larger diagonal of ``G``; the Schur complement
    ``S = G_oo - G_po^2 / G_pp`` (``= R_11^2`` of the pivoted QR) is recomputed from the rows as
    ``sum_J (a_o - mu a_p)^2 + delta (1 + mu^2)``, ``mu = G_po / G_pp``, when it cancels
    (``S <= 1e-8 G_oo``).  ``R_11 <= 1e-13 R_00``: rank one, the basic solution ``d_p = h_p / G_pp``,
    ``d_o = 0`` (as the general solver's pivoted QR).  Returns ``(d0, d1, rank1)``.
    """
    swap = G11 > G00
    if swap:
        Gpp, Goo, hp, ho, ep, eo = G11, G00, h1, h0, e1, e0
    else:
        Gpp, Goo, hp, ho, ep, eo = G00, G11, h0, h1, e0, e1
    if not Gpp > 0.0:
        return 0.0, 0.0, True
    mu = G01 / Gpp
    S = Goo - G01 * mu
    yo = ho - mu * hp
    if not S > 1e-8 * Goo:
        S = delta * (1.0 + mu * mu)
        yo = eo - mu * ep
        for j in range(k):
            rj = fws[oR + j]
            if rj > 0.0:
                a0 = fws[oA + 2 * j]
                a1 = fws[oA + 2 * j + 1]
                e = (a0 - mu * a1) if swap else (a1 - mu * a0)
                S += e * e
                yo += e * rj
    rank1 = not S > 1e-26 * Gpp
    if rank1:
        dp = hp / Gpp
        do = 0.0
    else:
        do = yo / S
        dp = (hp - G01 * do) / Gpp
    if swap:
        return do, dp, rank1
    return dp, do, rank1


@njit(**_INL)
def _residuals2(fws, oA, oB, oR, oRp, k, x0, x1):
    """``r = bs - As x`` into ``fws[oR:]``; returns ``(nJ, |r_J|^2, G00, G01, G11, h0, h1, nC)``.

    ``J = {r_j > 0}``, ``G = A_J^T A_J``, ``h = A_J^T r_J``; ``nC`` counts the rows whose sign (``r_j > 0``
    or not) differs from that of the residuals ``fws[oRp:]`` of the previous point (``oRp = oR``: none).
    """
    nJ = 0
    nC = 0
    rr = 0.0
    G00 = 0.0
    G01 = 0.0
    G11 = 0.0
    h0 = 0.0
    h1 = 0.0
    for j in range(k):
        a0 = fws[oA + 2 * j]
        a1 = fws[oA + 2 * j + 1]
        was = fws[oRp + j] > 0.0
        s = fws[oB + j] - a0 * x0 - a1 * x1
        fws[oR + j] = s
        # branch-free (the sign of s is unpredictable): rows with s <= 0 add zeros
        pos = s > 0.0
        nJ += 1 if pos else 0
        nC += 1 if pos != was else 0
        sp = s if pos else 0.0
        b0 = a0 if pos else 0.0
        b1 = a1 if pos else 0.0
        rr += sp * sp
        G00 += b0 * b0
        G01 += b0 * a1
        G11 += b1 * b1
        h0 += a0 * sp
        h1 += a1 * sp
    return nJ, rr, G00, G01, G11, h0, h1, nC


@njit(**_INL)
def _fixed2(x0, x1, l0, h0, l1, h1, g0, g1):
    """Which coordinates are on a bound with the gradient ``g`` pushing outward (they stay fixed)."""
    fix0 = (x0 <= l0 and g0 > 0.0) or (x0 >= h0 and g0 < 0.0)
    fix1 = (x1 <= l1 and g1 > 0.0) or (x1 >= h1 and g1 < 0.0)
    return fix0, fix1


@njit(**_INL)
def _gmax2(x0, x1, g0, g1, fix0, fix1):
    """``max_i |g_i| max(1, |v_i|)`` over the free coordinates: the size of the projected gradient."""
    gmax = 0.0
    if not fix0:
        gmax = abs(g0) * max(1.0, abs(x0))
    if not fix1:
        gmax = max(gmax, abs(g1) * max(1.0, abs(x1)))
    return gmax


@njit(**_INL)
def _direction2(fws, oA, oR, k, x0, x1, l0, h0, l1, h1, G00, G01, G11, hv0, hv1, delta, e0, e1, g0, g1,
                fix0, fix1):
    """The projected Newton direction ``d``, its steps ``t_i`` to the bounds: ``(d0, d1, t0, t1, stuck, rank1, newton)``.

    On the free coordinates ``d`` solves the normal equations of ``V(v) + delta |v - w|^2`` (``G`` and ``h``
    without ``delta``, ``e = -delta (v - w)``): :func:`_newton_step2` on two, ``d_i = (h + e)_i / (G_ii +
    delta)`` on one; where rounding makes it no descent direction (``g . d >= 0``), steepest descent
    (``newton`` is then False).  A free coordinate whose step leaves the box at once is fixed and ``d``
    recomputed; ``stuck`` when both are fixed; ``rank1`` when the two-coordinate step found the rows of
    rank one.
    """
    rank1 = False
    d0 = 0.0
    d1 = 0.0
    t0 = np.inf
    t1 = np.inf
    while True:
        if not fix0 and not fix1:
            d0, d1, rank1 = _newton_step2(fws, oA, oR, k, G00 + delta, G01, G11 + delta, hv0 + e0, hv1 + e1,
                                          delta, e0, e1)
        elif not fix0:
            d0 = (hv0 + e0) / (G00 + delta) if G00 + delta > 0.0 else 0.0
            d1 = 0.0
        else:
            d0 = 0.0
            d1 = (hv1 + e1) / (G11 + delta) if G11 + delta > 0.0 else 0.0
        newton = g0 * d0 + g1 * d1 < 0.0
        if not newton:  # rounding: not a descent direction, use steepest descent
            d0 = 0.0 if fix0 else -g0
            d1 = 0.0 if fix1 else -g1
        t0 = np.inf
        if d0 > 0.0:
            t0 = (h0 - x0) / d0
        elif d0 < 0.0:
            t0 = (l0 - x0) / d0
        t1 = np.inf
        if d1 > 0.0:
            t1 = (h1 - x1) / d1
        elif d1 < 0.0:
            t1 = (l1 - x1) / d1
        jam = False
        if not fix0 and t0 <= 0.0:
            fix0 = True
            jam = True
        if not fix1 and t1 <= 0.0:
            fix1 = True
            jam = True
        if not jam:
            return d0, d1, t0, t1, False, rank1, newton
        if fix0 and fix1:
            return d0, d1, t0, t1, True, rank1, newton


@njit(**_INL)
def _land2(x0, x1, d0, d1, t, t0, t1, l0, h0, l1, h1):
    """``clip(x + t d)``, exactly on the bound(s) that stop the step when ``t = min(t0, t1)``."""
    n0 = x0 + t * d0
    n1 = x1 + t * d1
    if t == min(t0, t1):
        if t0 <= t:
            n0 = h0 if d0 > 0.0 else l0
        if t1 <= t:
            n1 = h1 if d1 > 0.0 else l1
    return _clip(n0, l0, h0), _clip(n1, l1, h1)


@njit(**_INL)
def _walk2(fws, oA, oR, oT, k, d0, d1, tmax):
    """Exact ``argmin_{0 <= t <= tmax} phi(t)``, ``phi(t) = sum_j max(0, r_j - t q_j)^2``, ``q = As d`` (convex).

    The fast path's line search: one scan of the rows gives the sums ``sum_P q_j r_j``, ``sum_P q_j^2`` of
    the rows ``P`` positive just after ``t = 0`` and, compacted at ``fws[oT:]`` (four entries each), the
    breakpoints ``r_j / q_j`` in ``(0, tmax)`` with the change of the sums there (a row with ``q_j > 0``
    leaves ``P``, one with ``q_j < 0`` enters).  Then the pieces are visited in increasing order (the next
    breakpoint by a scan of the compacted list only), the sums updated as rows cross; on a piece the root
    of ``phi'`` is ``sum_P q_j r_j / sum_P q_j^2``, and the first piece that holds it ends the search
    (``P`` empty: ``phi`` flat, the left end).
    """
    s1 = 0.0
    s2 = 0.0
    nP = 0
    m = 0
    for j in range(k):  # branch-free: every row is written at fws[oT + 4 m], m advances for a breakpoint
        q = fws[oA + 2 * j] * d0 + fws[oA + 2 * j + 1] * d1
        r = fws[oR + j]
        inP = r > 0.0 or (r == 0.0 and q < 0.0)
        qp = q if inP else 0.0
        s1 += qp * r
        s2 += qp * qp
        nP += 1 if inP else 0
        t = r / (q if q != 0.0 else 1.0)
        cross = q != 0.0 and t > 0.0 and t < tmax
        sg = -1.0 if q > 0.0 else 1.0
        o = oT + 4 * m
        fws[o] = t
        fws[o + 1] = sg * q * r
        fws[o + 2] = sg * q * q
        fws[o + 3] = sg
        m += 1 if cross else 0
    left = 0.0
    for _ in range(m + 1):
        right = tmax
        for c in range(m):
            right = min(right, fws[oT + 4 * c])
        if nP <= 0 or not s2 > 0.0:
            return left
        t = s1 / s2
        if t <= right:
            return t if t > left else left
        if right >= tmax:
            return tmax
        for c in range(m):  # the rows crossing at right (ties together), branch-free
            o = oT + 4 * c
            hit = fws[o] == right
            s1 += fws[o + 1] if hit else 0.0
            s2 += fws[o + 2] if hit else 0.0
            nP += (1 if fws[o + 3] > 0.0 else -1) if hit else 0
            fws[o] = np.inf if hit else fws[o]
        left = right
    return left


@njit(**_INL)
def _newton_fast2(fws, oA, oB, oR, oR2, oT, k, x0, x1, l0, h0, l1, h1, iters):
    """Minimise ``V(v)`` over ``l <= v <= h`` from ``v = (x0, x1)``: the fast path of stage 1.

    Projected semi-smooth Newton (:func:`_direction2`, ``delta = 0``) on the rows ``As`` at ``fws[oA:]``,
    ``bs`` at ``fws[oB:]``; residual buffers ``fws[oR:]``, ``fws[oR2:]``, breakpoints at ``fws[oT:]``.
    Each step first tries the full Newton step (cut at the first bound): where no row changes sign between
    the two points (one scan gives the new residuals and that count) ``V`` is one quadratic along ``d``,
    minimal at the full step, which is then kept; else the exact line search :func:`_walk2` along ``d``.
    Stops on the Newton decrement ``d . A_J^T r_J <= 1e-14 |r_J|^2`` (at most ``1e-14`` of ``V`` left on
    the piece, scale free), when no row is violated, or when a step changes nothing.  Returns ``(v0, v1,
    stalled)``: ``stalled`` when a line search made no progress (a kink of ``V``).
    """
    nJ, rr, G00, G01, G11, hv0, hv1, nC = _residuals2(fws, oA, oB, oR, oR, k, x0, x1)
    stalled = False
    for _ in range(iters):
        if nJ == 0:
            break
        g0 = -2.0 * hv0
        g1 = -2.0 * hv1
        fix0, fix1 = _fixed2(x0, x1, l0, h0, l1, h1, g0, g1)
        if fix0 and fix1:
            break
        d0, d1, t0, t1, stuck, rank1, newton = _direction2(fws, oA, oR, k, x0, x1, l0, h0, l1, h1, G00, G01, G11,
                                                           hv0, hv1, 0.0, 0.0, 0.0, g0, g1, fix0, fix1)
        if stuck or (d0 * hv0 + d1 * hv1 <= 1e-14 * rr and _gmax2(x0, x1, g0, g1, fix0, fix1) <= 1e-15 * max(1.0, rr)):
            # the Newton decrement (at most 1e-14 of V left to gain on this piece) and the general solver's
            # projected gradient test; where the rows were of rank one to rounding (the step ignores a
            # direction), the point is left to the general path
            stalled = rank1
            break
        tmax = min(t0, t1)
        t = tmax if tmax < 1.0 else 1.0
        n0, n1 = _land2(x0, x1, d0, d1, t, t0, t1, l0, h0, l1, h1)
        res = _residuals2(fws, oA, oB, oR2, oR, k, n0, n1)
        # kept: a Newton step on which no row changes sign (the minimiser along d), or a full step in the box
        # that lowers V; else the exact line search
        if not ((newton and res[7] == 0) or (tmax > 1.0 and res[1] < rr)):
            t = _walk2(fws, oA, oR, oT, k, d0, d1, tmax)
            if not t > 0.0:
                stalled = True
                break
            n0, n1 = _land2(x0, x1, d0, d1, t, t0, t1, l0, h0, l1, h1)
            res = _residuals2(fws, oA, oB, oR2, oR2, k, n0, n1)
        if n0 == x0 and n1 == x1:
            stalled = t < 1.0
            break
        x0 = n0
        x1 = n1
        nJ, rr, G00, G01, G11, hv0, hv1, nC = res
        oR, oR2 = oR2, oR
    return x0, x1, stalled


@njit(**_INL)
def _projected_newton2(fws, oA, oB, oR, oQ, oP, k, x0, x1, l0, h0, l1, h1, delta, w0, w1, iters):
    """Minimise ``V(v) + delta |v - w|^2`` over ``l <= v <= h`` from ``v = (x0, x1)``, as the general solver.

    ``V(v) = sum_j max(0, bs_j - As_j v)^2``, rows ``As`` at ``fws[oA:]`` (``k x 2``, row-major), ``bs`` at
    ``fws[oB:]``; scratch: the residuals ``fws[oR:]``, ``q`` and the breakpoints at ``fws[oQ:]``,
    ``fws[oP:]``.  The general solver's projected Newton (:func:`_direction2`), then the exact line search
    :func:`_line_search2` along ``d`` up to the first bound.  Stops when the projected gradient vanishes to
    rounding (``max |g_i| max(1, |v_i|) <= 1e-15 max(1, |r_J|^2)``), no row is violated (``delta = 0``),
    or a step changes nothing.  Returns ``(v0, v1)``.
    """
    nJ, rr, G00, G01, G11, hv0, hv1, nC = _residuals2(fws, oA, oB, oR, oR, k, x0, x1)
    for _ in range(iters):
        if nJ == 0 and delta == 0.0:
            break
        e0 = -delta * (x0 - w0)
        e1 = -delta * (x1 - w1)
        g0 = -2.0 * (hv0 + e0)
        g1 = -2.0 * (hv1 + e1)
        fix0, fix1 = _fixed2(x0, x1, l0, h0, l1, h1, g0, g1)
        if (fix0 and fix1) or _gmax2(x0, x1, g0, g1, fix0, fix1) <= 1e-15 * max(1.0, rr):
            break
        d0, d1, t0, t1, stuck, rank1, newton = _direction2(fws, oA, oR, k, x0, x1, l0, h0, l1, h1, G00, G01, G11,
                                                           hv0, hv1, delta, e0, e1, g0, g1, fix0, fix1)
        if stuck:
            break
        tmax = min(t0, t1)
        for j in range(k):
            fws[oQ + j] = fws[oA + 2 * j] * d0 + fws[oA + 2 * j + 1] * d1
        c1 = 0.0
        c2 = 0.0
        if delta > 0.0:
            c1 = e0 * d0 + e1 * d1
            c2 = delta * (d0 * d0 + d1 * d1)
        t = _line_search2(fws, oR, oQ, oP, k, tmax, c1, c2)
        if not t > 0.0:
            break
        n0, n1 = _land2(x0, x1, d0, d1, t, t0, t1, l0, h0, l1, h1)
        if n0 == x0 and n1 == x1:
            break
        x0 = n0
        x1 = n1
        nJ, rr, G00, G01, G11, hv0, hv1, nC = _residuals2(fws, oA, oB, oR, oR, k, x0, x1)
    return x0, x1


@njit(**_INL)
def _qp2(fws, iws, oA, ob, k, oN, oI, W00, W01, W10, W11, xr0, xr1, l0, h0, l1, h1, feas_rel, dep_tol, max_iter):
    """``min (x - x_r)^T W (x - x_r)`` s.t. ``A_j x >= b_j`` (``A`` at ``fws[oA:]``, ``b`` at ``fws[ob:]``), box.

    :func:`c3bf._numba.qp.solve_qp_ws` for two variables: the same Cholesky ``W = L L^T``, normalised rows
    ``N_k x >= beta_k`` (then the finite bounds), ``V_k = L^{-1} N_k``, Goldfarb-Idnani steps with the
    factorisation ``L^{-1} N_A = Q R`` of the (at most two) active rows in closed form.  Returns
    ``(status, x0, x1)`` (0 optimal, 1 infeasible, 2 error).  Scratch: ``N``, ``beta``, ``V`` at
    ``fws[oN:]`` (``5 (k + 4)``), the row sources and active flags at ``iws[oI:]`` (``2 (k + 4)``).
    """
    if not (W00 > 0.0 and math.isfinite(W00)):
        return ERROR, 0.0, 0.0
    L00 = math.sqrt(W00)
    L10 = 0.5 * (W10 + W01) / L00
    s = W11 - L10 * L10
    if not (s > 0.0 and math.isfinite(s)):
        return ERROR, 0.0, 0.0
    L11 = math.sqrt(s)
    if not (math.isfinite(xr0) and math.isfinite(xr1)):
        return ERROR, 0.0, 0.0
    # x_r feasible: it is the optimum
    feasible = not (xr0 < l0 or xr0 > h0 or xr1 < l1 or xr1 > h1)
    if feasible:
        for j in range(k):
            bj = fws[ob + j]
            if bj == -np.inf:
                continue
            t0 = fws[oA + 2 * j] * xr0
            t1 = fws[oA + 2 * j + 1] * xr1
            s = -bj + t0 + t1
            if not s >= -feas_rel * (abs(bj) + abs(t0) + abs(t1)):
                feasible = False
                break
    if feasible:
        return OPTIMAL, xr0, xr1
    P = k + 4
    oBeta = oN + 2 * P
    oV = oN + 3 * P
    oAct = oI + P
    p = 0
    code = OPTIMAL
    for j in range(k):
        bj = fws[ob + j]
        if bj == -np.inf:
            continue
        a0 = fws[oA + 2 * j]
        a1 = fws[oA + 2 * j + 1]
        if not (math.isfinite(bj) and math.isfinite(a0) and math.isfinite(a1)):
            return ERROR, 0.0, 0.0
        amax = max(abs(a0), abs(a1))
        if amax == 0.0:
            if bj > 0.0:
                code = INFEASIBLE
            continue
        e0 = a0 / amax
        e1 = a1 / amax
        nrm = amax * math.sqrt(e0 * e0 + e1 * e1)
        fws[oN + 2 * p] = a0 / nrm
        fws[oN + 2 * p + 1] = a1 / nrm
        fws[oBeta + p] = bj / nrm
        iws[oI + p] = j
        p += 1
    for i in range(2):
        lo_i = l0 if i == 0 else l1
        hi_i = h0 if i == 0 else h1
        for side in range(2):
            if side == 0 and not lo_i > -1e29:
                continue
            if side == 1 and not hi_i < 1e29:
                continue
            sg = 1.0 if side == 0 else -1.0
            fws[oN + 2 * p] = sg if i == 0 else 0.0
            fws[oN + 2 * p + 1] = sg if i == 1 else 0.0
            fws[oBeta + p] = lo_i if side == 0 else -hi_i
            iws[oI + p] = k + i + side * 2
            p += 1
    for c in range(p):
        v0 = fws[oN + 2 * c] / L00
        fws[oV + 2 * c] = v0
        fws[oV + 2 * c + 1] = (fws[oN + 2 * c + 1] - L10 * v0) / L11
    if code != OPTIMAL:
        return code, 0.0, 0.0
    # the dual active set
    for c in range(p):
        iws[oAct + c] = 0
    x0 = xr0
    x1 = xr1
    q = 0
    act0 = -1
    act1 = -1
    lam0 = 0.0
    lam1 = 0.0
    Q00 = 0.0
    Q10 = 0.0
    Q01 = 0.0
    Q11 = 0.0
    R00 = 0.0
    R01 = 0.0
    R11 = 0.0
    r0 = 0.0
    r1 = 0.0
    it = 0
    while True:
        jp = -1
        worst = 0.0
        for c in range(p):
            if iws[oAct + c] != 0:
                continue
            bt = fws[oBeta + c]
            t0 = fws[oN + 2 * c] * x0
            t1 = fws[oN + 2 * c + 1] * x1
            s = -bt + t0 + t1
            tol = abs(bt) + abs(t0) + abs(t1)
            if s < -feas_rel * tol and -s > worst:
                worst = -s
                jp = c
        if jp < 0:
            break
        lamp = 0.0
        while True:
            it += 1
            if it > max_iter:
                return ERROR, 0.0, 0.0
            v0 = fws[oV + 2 * jp]
            v1 = fws[oV + 2 * jp + 1]
            w0 = v0
            w1 = v1
            vn2 = v0 * v0 + v1 * v1
            d10 = 0.0
            d11 = 0.0
            for _ in range(2):  # d1 = Q^T v, w = (I - Q Q^T) v, Gram-Schmidt twice
                if q >= 1:
                    s = Q00 * w0 + Q10 * w1
                    d10 += s
                    w0 -= s * Q00
                    w1 -= s * Q10
                if q >= 2:
                    s = Q01 * w0 + Q11 * w1
                    d11 += s
                    w0 -= s * Q01
                    w1 -= s * Q11
            wn2 = w0 * w0 + w1 * w1
            dependent = q == 2 or wn2 <= dep_tol * dep_tol * vn2
            if q == 2:  # r = R^{-1} d1
                r1 = d11 / R11
                r0 = (d10 - R01 * r1) / R00
            elif q == 1:
                r0 = d10 / R00
            t1s = np.inf
            kdrop = -1
            if q >= 1 and r0 > 0.0:
                t1s = lam0 / r0
                kdrop = 0
            if q >= 2 and r1 > 0.0:
                ratio = lam1 / r1
                if ratio < t1s:
                    t1s = ratio
                    kdrop = 1
            if dependent:
                if kdrop < 0:
                    return INFEASIBLE, 0.0, 0.0
                t = t1s  # step in the dual space only
                full = False
            else:
                s = -fws[oBeta + jp] + fws[oN + 2 * jp] * x0 + fws[oN + 2 * jp + 1] * x1
                t2 = -s / wn2
                if t2 < 0.0:
                    t2 = 0.0
                full = t2 <= t1s
                t = t2 if full else t1s
                z1 = w1 / L11  # z = L^{-T} w
                z0 = (w0 - L10 * z1) / L00
                x0 += t * z0
                x1 += t * z1
            if q >= 1:
                lam0 -= t * r0
            if q >= 2:
                lam1 -= t * r1
            lamp += t
            if full:
                if q == 0:
                    act0 = jp
                    lam0 = lamp
                else:
                    act1 = jp
                    lam1 = lamp
                q += 1
                iws[oAct + jp] = 1
                # Q R of V[act], Gram-Schmidt twice
                R00, Q00, Q10 = _unit_row(fws, oV + 2 * act0)
                if not R00 > 0.0:
                    return ERROR, 0.0, 0.0
                if q == 2:
                    Q01 = fws[oV + 2 * act1]
                    Q11 = fws[oV + 2 * act1 + 1]
                    R01 = 0.0
                    for _ in range(2):
                        s = Q00 * Q01 + Q10 * Q11
                        R01 += s
                        Q01 -= s * Q00
                        Q11 -= s * Q10
                    d = math.sqrt(Q01 * Q01 + Q11 * Q11)
                    if not d > 0.0:
                        return ERROR, 0.0, 0.0
                    R11 = d
                    Q01 /= d
                    Q11 /= d
                # the iterate from the active set: R^T y = b_A - N_A x_r, x = x_r + L^{-T} Q y, lambda = R^{-1} y
                y0 = (fws[oBeta + act0] - fws[oN + 2 * act0] * xr0 - fws[oN + 2 * act0 + 1] * xr1) / R00
                y1 = 0.0
                if q == 2:
                    y1 = (fws[oBeta + act1] - fws[oN + 2 * act1] * xr0 - fws[oN + 2 * act1 + 1] * xr1
                          - R01 * y0) / R11
                    r1 = y1 / R11
                    r0 = (y0 - R01 * r1) / R00
                    lam1 = r1 if r1 > 0.0 else 0.0
                else:
                    r0 = y0 / R00
                lam0 = r0 if r0 > 0.0 else 0.0
                w0 = Q00 * y0 + Q01 * y1 if q == 2 else Q00 * y0
                w1 = Q10 * y0 + Q11 * y1 if q == 2 else Q10 * y0
                z1 = w1 / L11
                z0 = (w0 - L10 * z1) / L00
                x0 = xr0 + z0
                x1 = xr1 + z1
                break
            # drop the constraint whose multiplier reached zero (q >= 1 here)
            if kdrop == 0:
                iws[oAct + act0] = 0
                if q == 2:
                    act0 = act1
                    lam0 = lam1
            else:
                iws[oAct + act1] = 0
            q -= 1
            if q == 1:
                R00, Q00, Q10 = _unit_row(fws, oV + 2 * act0)
                if not R00 > 0.0:
                    return ERROR, 0.0, 0.0
    for c in range(p):  # an active bound holds exactly
        j = iws[oI + c]
        if j >= k and iws[oAct + c] != 0:
            i = (j - k) % 2
            if i == 0:
                x0 = l0 if j - k < 2 else h0
            else:
                x1 = l1 if j - k < 2 else h1
    x0 = _clip(x0, l0, h0)
    x1 = _clip(x1, l1, h1)
    if not (math.isfinite(x0) and math.isfinite(x1)):
        return ERROR, 0.0, 0.0
    return OPTIMAL, x0, x1


@njit(**_JIT)
def least_violation_2(W, u_ref, A, b, lo, hi, feas_rel, dep_tol, max_iter, u, fws, iws):
    """Exact least-violating input for two inputs: :func:`c3bf._numba.qp.least_violation_ws` with ``m = 2``.

    Minimises ``V(u) = sum_j max(0, b_j - A_j u)^2`` over ``lo <= u <= hi``; among the minimisers, the one
    nearest ``u_ref`` in the ``W`` metric (the module docstring gives the method).  Allocates nothing.

    Parameters
    ----------
    W : ndarray, shape (2, 2)
        Positive definite tracking weight (only ``(W + W^T) / 2`` is used).
    u_ref : ndarray, shape (2,)
    A : ndarray, shape (K, 2)
    b : ndarray, shape (K,)
        ``b_j = -inf``: inert row.
    lo, hi : ndarray, shape (2,)
        ``+-inf`` or beyond ``+-1e29``: no bound.
    feas_rel, dep_tol : float
        The tie-break QP's tolerances (:data:`c3bf._numba.qp.FEAS_REL`, :data:`c3bf._numba.qp.DEP_TOL`).
    max_iter : int
        Bound on the tie-break QP's add/drop steps.
    u : ndarray, shape (2,)
        Output, written in place.
    fws, iws : ndarray
        Scratch (float64, int64) of at least :func:`lv2_work_sizes` ``(K)`` entries.

    Returns
    -------
    int
        1 (``infeasible``: the fallback answer) or 2 (``error``: non-finite data, ``W`` not positive
        definite, a failed stage 1 or a workspace too small).  ``u`` is finite and in the box.
    """
    W, u_ref, A, b, lo, hi = _borrow(W), _borrow(u_ref), _borrow(A), _borrow(b), _borrow(lo), _borrow(hi)
    u, fws, iws = _borrow(u), _borrow(fws), _borrow(iws)
    K = A.shape[0]
    lo0 = lo[0]
    lo1 = lo[1]
    hi0 = hi[0]
    hi1 = hi[1]
    ur0 = u_ref[0]
    ur1 = u_ref[1]
    u[0] = _clip(ur0 if math.isfinite(ur0) else 0.0, lo0, hi0)
    u[1] = _clip(ur1 if math.isfinite(ur1) else 0.0, lo1, hi1)
    nf, ni = lv2_work_sizes(K)
    if fws.shape[0] < nf or iws.shape[0] < ni:
        return ERROR
    oA = 0
    oB = 2 * K
    oR = 3 * K
    oQ = 4 * K
    oP = 5 * K
    oS = 6 * K
    oB2 = 7 * K
    oN = 8 * K
    ok = math.isfinite(ur0) and math.isfinite(ur1)
    k = 0
    for j in range(K):  # the non-inert, non-zero rows, their indices at iws[0:k]
        if b[j] == -np.inf:
            continue
        if not math.isfinite(b[j]):
            ok = False
        a0 = A[j, 0]
        a1 = A[j, 1]
        if not (math.isfinite(a0) and math.isfinite(a1)):
            ok = False
        elif a0 != 0.0 or a1 != 0.0:
            iws[k] = j
            k += 1
    if ok:  # W positive definite (its Cholesky factor exists)
        w00 = W[0, 0]
        if not (w00 > 0.0 and math.isfinite(w00)):
            ok = False
        else:
            l10 = 0.5 * (W[1, 0] + W[0, 1]) / math.sqrt(w00)
            s = W[1, 1] - l10 * l10
            if not (s > 0.0 and math.isfinite(s)):
                ok = False
    if not ok:
        _candidate2(A, b, lo, hi, u_ref, u)
        return ERROR
    if k == 0:  # V is constant
        return INFEASIBLE
    # scaled variables u = c + D v
    c0 = 0.0
    c1 = 0.0
    D0 = 1.0
    D1 = 1.0
    vl0 = -np.inf
    vh0 = np.inf
    vl1 = -np.inf
    vh1 = np.inf
    for i in range(2):
        lo_i = lo0 if i == 0 else lo1
        hi_i = hi0 if i == 0 else hi1
        has_lo = lo_i > -1e29
        has_hi = hi_i < 1e29
        if has_lo and has_hi:
            ci = 0.5 * (lo_i + hi_i)
            Di = 0.5 * (hi_i - lo_i)
        else:
            ci = 0.0
            cn = 0.0
            for e in range(k):
                a = A[iws[e], i]
                cn += a * a
            cn = math.sqrt(cn)
            Di = 1.0 / cn if cn > 0.0 else 1.0
        if not Di > 0.0 or not math.isfinite(Di):
            Di = 1.0
        vl = (lo_i - ci) / Di if has_lo else -np.inf
        vh = (hi_i - ci) / Di if has_hi else np.inf
        if i == 0:
            c0, D0, vl0, vh0 = ci, Di, vl, vh
        else:
            c1, D1, vl1, vh1 = ci, Di, vl, vh
    sig = 1e-300
    for e in range(k):
        j = iws[e]
        a0 = A[j, 0] * D0
        a1 = A[j, 1] * D1
        s = b[j] - A[j, 0] * c0 - A[j, 1] * c1
        fws[oA + 2 * e] = a0
        fws[oA + 2 * e + 1] = a1
        fws[oB + e] = s
        sig = max(sig, abs(a0), abs(a1), abs(s))
    isig = 1.0 / sig
    for e in range(k):
        fws[oB + e] *= isig
        fws[oA + 2 * e] *= isig
        fws[oA + 2 * e + 1] *= isig
    vr0 = (ur0 - c0) / D0
    vr1 = (ur1 - c1) / D1
    # stage 1: argmin V from the centre of the box (clipped v = 0), the fast path
    iters = 50 + 5 * (2 + k)
    w0 = _clip(vr0, vl0, vh0)
    w1 = _clip(vr1, vl1, vh1)
    s0 = 0.0 if vl0 > -np.inf and vh0 < np.inf else w0
    s1 = 0.0 if vl1 > -np.inf and vh1 < np.inf else w1
    x0, x1, stalled = _newton_fast2(fws, oA, oB, oR, oS, oN, k, s0, s1, vl0, vh0, vl1, vh1, iters)
    for replica in range(1 if stalled else 0, 2):
        if replica == 1:
            # the minimiser is not unique, or the fast path stalled at a kink: stage 1 as the general solver
            # runs it (first on V + 1e-7 |v - v0|^2, then on V from there, exact line searches), so that its
            # answer when no tie-break is taken (V = 0 in the box) and the acceptance test
            # V(u2) <= V(u1) (1 + 1e-8) are the general solver's
            x0, x1 = _projected_newton2(fws, oA, oB, oR, oQ, oP, k, w0, w1, vl0, vh0, vl1, vh1, 1e-7, w0, w1, iters)
            x0, x1 = _projected_newton2(fws, oA, oB, oR, oQ, oP, k, x0, x1, vl0, vh0, vl1, vh1, 0.0, w0, w1, iters)
        if not (math.isfinite(x0) and math.isfinite(x1)):
            _candidate2(A, b, lo, hi, u_ref, u)
            return ERROR
        u10 = _clip(c0 + D0 * x0, lo0, hi0)
        u11 = _clip(c1 + D1 * x1, lo1, hi1)
        V1 = _violation2(A, b, u10, u11)
        if not math.isfinite(V1):
            _candidate2(A, b, lo, hi, u_ref, u)
            return ERROR
        u[0] = u10
        u[1] = u11
        # stage 2: is the minimiser unique (the violated rows have full column rank)?
        nJ = 0
        G00 = 0.0
        G01 = 0.0
        G11 = 0.0
        for e in range(k):
            a0 = fws[oA + 2 * e]
            a1 = fws[oA + 2 * e + 1]
            bse = fws[oB + e]
            s = bse - a0 * x0 - a1 * x1
            z = abs(bse) + abs(a0) * abs(x0) + abs(a1) * abs(x1)
            fws[oR + e] = s
            fws[oS + e] = z
            if s > 1e-12 * z:
                nJ += 1
                G00 += a0 * a0
                G01 += a0 * a1
                G11 += a1 * a1
        if nJ >= 2:
            # sigma_min^2 / sigma_max^2 = lambda_min / lambda_max of the Gram matrix
            lmax = 0.5 * (G00 + G11 + math.sqrt((G00 - G11) * (G00 - G11) + 4.0 * G01 * G01))
            if lmax > 0.0:
                lmin = (G00 * G11 - G01 * G01) / lmax
                if lmin > 1e-12 * lmax:
                    return INFEASIBLE
    # tie-break: nearest v_ref (metric D W D) on the optimal face
    W00 = D0 * 0.5 * (W[0, 0] + W[0, 0]) * D0
    W01 = D0 * 0.5 * (W[0, 1] + W[1, 0]) * D1
    W10 = D1 * 0.5 * (W[1, 0] + W[0, 1]) * D0
    W11 = D1 * 0.5 * (W[1, 1] + W[1, 1]) * D1
    oI = K
    for attempt in range(3):
        loosen = 1e-13 if attempt == 0 else (1e-11 if attempt == 1 else 1e-9)
        for e in range(k):
            re = fws[oR + e]
            sl = re if re > 0.0 else 0.0
            fws[oB2 + e] = fws[oB + e] - sl - loosen * fws[oS + e]
        st, y0, y1 = _qp2(fws, iws, oA, oB2, k, oN, oI, W00, W01, W10, W11, vr0, vr1, vl0, vh0, vl1, vh1,
                          feas_rel, dep_tol, max_iter)
        if st != OPTIMAL:
            continue
        u20 = _clip(c0 + D0 * y0, lo0, hi0)
        u21 = _clip(c1 + D1 * y1, lo1, hi1)
        if _violation2(A, b, u20, u21) <= V1 * (1.0 + 1e-8):
            u[0] = u20
            u[1] = u21
            return INFEASIBLE
    return INFEASIBLE
