"""Exact vectorised CBF-QP for two inputs: enumeration of active sets with KKT checks.

For each of ``B`` problems

.. math::

    \\min_u\\ (u - u_{ref})^T W (u - u_{ref})
    \\quad\\text{s.t.}\\quad G u \\ge g \\quad (K \\text{ rows: the CBF rows and the finite box edges}),

with ``u`` in R^2.  The optimum of a strictly convex QP in two variables has
at most two linearly independent active constraints, and a point is optimal
iff it satisfies the KKT conditions (feasible, multipliers ``>= 0``,
``W (u - u_ref) = sum_i lambda_i G_i / 1``).  So the solution is found
exactly by testing, in this order, and keeping the rows still open:

1. ``u_ref`` itself (no active constraint);
2. each single constraint ``i`` active: ``u = u_ref + t_i W^{-1} G_i``,
   ``t_i = (g_i - G_i u_ref) / (G_i W^{-1} G_i)``, valid iff ``t_i >= 0``
   (its multiplier is ``2 t_i``) and it is feasible;
3. each pair ``(i, j)`` active: the vertex ``G_{ij} u = g_{ij}``, valid iff
   both multipliers from ``W (u - u_ref) = [G_i G_j] lambda / 2`` are ``>= 0``
   and it is feasible.

Pruning (exact): a candidate that solves a sub-problem (a relaxation of the
full problem) costs at most ``cost(u*)``; so in stages 2 and 3 only the
candidates of largest cost in their row (ties within 1e-9 kept) are checked
for feasibility.

A problem with no valid candidate has an empty feasible set (returned as
``ok = False``; the caller applies the documented fallback).  Where several
candidates are valid within the tolerances (degenerate problems) the one of
least cost is taken.  At least one constraint active at the optimum is
violated at ``u_ref`` (otherwise ``u* = u_ref``): candidates are generated
only from (row, violated constraint) pairs, so the work per row grows with
``(number violated) x K`` (single) and ``(number violated) x K^2`` (pairs),
not ``K^3``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["solve_two_input"]

#: feasibility tolerance, relative to ``1 + |g_i| + |G_i| |u|``
FEAS_REL = 1e-10
#: a multiplier counts as non-negative above ``-MULT_TOL`` (relative)
MULT_TOL = 1e-10
#: pairs whose rows are parallel within this (relative) determinant are skipped
DET_TOL = 1e-12
#: largest (candidates x K) array built at once
_CHUNK = 4_000_000


class _Rows:
    """Constraint data in (K, B) layout (candidates broadcast along the contiguous axis: faster in NumPy)."""

    def __init__(self, G: np.ndarray, g: np.ndarray) -> None:
        self.G0 = np.ascontiguousarray(G[..., 0].T)
        self.G1 = np.ascontiguousarray(G[..., 1].T)
        self.g = np.ascontiguousarray(g.T)
        self.A0 = np.abs(self.G0)
        self.A1 = np.abs(self.G1)
        self.gl = self.g - FEAS_REL * (1.0 + np.abs(self.g))  # g - (the g part of the tolerance)

    def violated(self, rows: np.ndarray, c0: np.ndarray, c1: np.ndarray) -> np.ndarray:
        """``G u < g - tol`` for candidate ``(c0, c1)`` of each row index in ``rows``: (K, M) bool."""
        lhs = np.take(self.G0, rows, axis=1) * c0 + np.take(self.G1, rows, axis=1) * c1
        lhs += FEAS_REL * (np.take(self.A0, rows, axis=1) * np.abs(c0) + np.take(self.A1, rows, axis=1) * np.abs(c1))
        return lhs < np.take(self.gl, rows, axis=1)


def _fix(c0: np.ndarray, c1: np.ndarray, rows: np.ndarray, fixed: np.ndarray | None) -> None:
    """Put box-row candidates exactly on their bound (in place)."""
    if fixed is None:
        return
    coord = fixed[rows, 0]
    val = fixed[rows, 1]
    m0 = coord == 0
    m1 = coord == 1
    c0[m0] = val[m0]
    c1[m1] = val[m1]


def _pick(nrows: int, owner: np.ndarray, cost: np.ndarray) -> np.ndarray:
    """Index of the least-cost finite candidate of each owner row (-1 where none)."""
    best = np.full(nrows, -1)
    fin = np.flatnonzero(np.isfinite(cost))
    if fin.size == 0:
        return best
    order = fin[np.lexsort((cost[fin], owner[fin]))]
    first = np.ones(order.size, dtype=bool)
    first[1:] = owner[order[1:]] != owner[order[:-1]]
    best[owner[order[first]]] = order[first]
    return best


def _take_best(
    u: np.ndarray,
    data: "_Rows",
    owner: np.ndarray,
    c0: np.ndarray,
    c1: np.ndarray,
    cost: np.ndarray,
    good: np.ndarray,
    step: int,
) -> np.ndarray:
    """Write into ``u`` each row's optimal candidate among ``(owner, c0, c1, cost)``; return the rows found.

    Only the ``good`` candidates of largest cost in their row (ties within 1e-9)
    can be the optimum (each solves a relaxation of the row's problem), so only
    those are checked for feasibility, ``step`` candidates at a time; the
    cheapest feasible one of each row is kept.
    """
    B = u.shape[0]
    c = np.where(good, cost, -np.inf)
    rowmax = np.full(B, -np.inf)
    np.maximum.at(rowmax, owner, c)
    top = good & (c >= rowmax[owner] * (1.0 - 1e-9))
    valid = np.zeros(owner.size, dtype=bool)
    for s0 in range(0, owner.size, step):
        sel = np.flatnonzero(top[s0 : s0 + step]) + s0
        if sel.size:
            valid[sel] = ~np.any(data.violated(owner[sel], c0[sel], c1[sel]), axis=0)
    best = _pick(B, owner, np.where(valid, c, np.inf))
    has = best >= 0
    u[has, 0] = c0[best[has]]
    u[has, 1] = c1[best[has]]
    return has


def solve_two_input(
    Winv: np.ndarray, W: np.ndarray, u_ref: np.ndarray, G: np.ndarray, g: np.ndarray, fixed: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Solve B two-input QPs exactly (see module docstring).

    Parameters
    ----------
    Winv, W : ndarray, shape (2, 2)
        ``W^{-1}`` and ``W`` (symmetric positive definite).
    u_ref : ndarray, shape (B, 2)
    G : ndarray, shape (B, K, 2)
    g : ndarray, shape (B, K)
    fixed : ndarray, shape (K, 2), optional
        For box rows: ``fixed[i] = (coordinate, value)`` so that a candidate
        with row ``i`` active gets exactly the bound value in that coordinate
        (``coordinate = -1`` for CBF rows).

    Returns
    -------
    u : ndarray, shape (B, 2)
        The optimum where ``ok``; ``u_ref`` elsewhere.
    ok : ndarray of bool, shape (B,)
        False where no input meets every constraint.
    """
    B, K = g.shape
    u = np.array(u_ref, dtype=float, copy=True)
    if B == 0 or K == 0:
        return u, np.ones(B, dtype=bool)
    r0, r1 = u[:, 0].copy(), u[:, 1].copy()
    data = _Rows(G, g)
    G0, G1 = data.G0, data.G1  # (K, B)
    lhs = G0 * r0 + G1 * r1
    lhs += FEAS_REL * (data.A0 * np.abs(r0) + data.A1 * np.abs(r1))
    viol = lhs < data.gl  # (K, B)
    ok = ~np.any(viol, axis=0)  # 1. u_ref feasible
    if np.all(ok):
        return u, ok
    (w00, w01), (w10, w11) = Winv
    (W00, W01), (W10, W11) = W
    # 2. one active constraint, which must be violated at u_ref
    jj, ri = np.nonzero(viol)
    a0, a1 = G0[jj, ri], G1[jj, ri]
    d0, d1 = w00 * a0 + w01 * a1, w10 * a0 + w11 * a1
    den = a0 * d0 + a1 * d1
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (data.g[jj, ri] - (a0 * r0[ri] + a1 * r1[ri])) / den
    good = (den > 0) & np.isfinite(t) & (t >= 0)
    t = np.where(good, t, 0.0)
    c0 = r0[ri] + t * d0
    c1 = r1[ri] + t * d1
    _fix(c0, c1, jj, fixed)
    # Only the single candidate(s) of largest cost can be optimal: the optimum u* lies in every
    # half-plane, so each projection c_k costs at most cost(u*); if u* = c_j, c_j has the largest cost.
    step = max(1, _CHUNK // K)
    ok |= _take_best(u, data, ri, c0, c1, t * t * den, good, step)
    if np.all(ok) or K < 2:
        return u, ok
    # violations at the single candidates of the rows still open: (K, M_open), True where unusable
    keep = np.flatnonzero(~ok[ri])
    viol1 = np.ones((K, ri.size), dtype=bool)
    for s0 in range(0, keep.size, step):
        sel = keep[s0 : s0 + step]
        sel = sel[good[sel]]
        if sel.size:
            viol1[:, sel] = data.violated(ri[sel], c0[sel], c1[sel])
    # 3. two active constraints {i, j}: i violated at u_ref and j violated at the projection c_i onto
    #    constraint i (if c_i met j, c_i would solve the {i, j} problem, so lambda_j = 0: stage 2).
    #    Where c_i is unusable (den <= 0) every j is tried.
    sub = viol1[:, keep]
    sub[jj[keep], np.arange(keep.size)] = False
    cj, cand = np.nonzero(sub)
    rows = ri[keep][cand]
    ci = jj[keep][cand]
    A0, A1 = G0[ci, rows], G1[ci, rows]
    C0, C1 = G0[cj, rows], G1[cj, rows]
    det = A0 * C1 - A1 * C0
    nrm = np.sqrt((A0 * A0 + A1 * A1) * (C0 * C0 + C1 * C1))
    usable = np.abs(det) > DET_TOL * nrm
    sdet = np.where(usable, det, 1.0)
    gi, gj = data.g[ci, rows], data.g[cj, rows]
    x0 = (gi * C1 - gj * A1) / sdet
    x1 = (A0 * gj - C0 * gi) / sdet
    _fix(x0, x1, ci, fixed)
    _fix(x0, x1, cj, fixed)
    e0, e1 = x0 - r0[rows], x1 - r1[rows]
    q0, q1 = 2.0 * (W00 * e0 + W01 * e1), 2.0 * (W10 * e0 + W11 * e1)  # = lam_i a_i + lam_j a_j
    lam_i = (q0 * C1 - q1 * C0) / sdet
    lam_j = (A0 * q1 - A1 * q0) / sdet
    lscale = MULT_TOL * (1.0 + (np.abs(q0) + np.abs(q1)) / np.maximum(np.sqrt(nrm), 1e-300))
    good = usable & (lam_i >= -lscale) & (lam_j >= -lscale)
    # a vertex with valid multipliers solves its {i, j} sub-problem, a relaxation of the full one:
    # its cost is at most cost(u*), so only the most expensive such vertex (ties kept) can be u*
    ok |= _take_best(u, data, rows, x0, x1, e0 * (W00 * e0 + W01 * e1) + e1 * (W10 * e0 + W11 * e1), good, step)
    return u, ok
