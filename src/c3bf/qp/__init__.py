"""Small dense QP backends behind one signature.

Every backend solves

.. math::

    \\min_u\\ (u - u_{ref})^T W (u - u_{ref})
    \\quad\\text{s.t.}\\quad A u \\ge b,\\quad u_{min} \\le u \\le u_{max},

and returns a :class:`QPResult`.  ``closed_form`` handles one constraint with
a diagonal ``W`` (with or without bounds) exactly; ``daqp`` (the dual
active-set solver DAQP) handles the rest.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "QPResult",
    "solve_closed_form",
    "solve_daqp",
    "solve_least_violation",
    "solve_least_violation_rows",
    "INF",
]

INF = 1e30
#: DAQP primal feasibility tolerance: below the filter's FEAS_TOL (1e-7 relative) so that a
#: solution DAQP calls optimal also passes the filter's own constraint check (DAQP's default is 1e-6)
DAQP_PRIMAL_TOL = 1e-9


@dataclass(frozen=True, slots=True)
class QPResult:
    """Solution of a CBF-QP.

    Attributes
    ----------
    u : ndarray, shape (m,)
    status : str
        ``"optimal"``, ``"infeasible"`` (no ``u`` in the box meets every
        constraint) or ``"error"``.
    slack : ndarray, shape (k,) or None
        Slack of relaxed constraints, ``A u + slack >= b``.
    """

    u: np.ndarray
    status: str
    slack: np.ndarray | None = None


def _clip(u: np.ndarray, lo: np.ndarray | None, hi: np.ndarray | None) -> np.ndarray:
    if lo is None:
        return u
    return np.minimum(np.maximum(u, lo), hi)


def solve_closed_form(
    w: np.ndarray, u_ref: np.ndarray, a: np.ndarray, b: float, lo: np.ndarray | None, hi: np.ndarray | None
) -> QPResult:
    """One constraint ``a.u >= b`` with diagonal weights ``w`` and optional box, exactly.

    Without bounds: ``u = u_ref + W^{-1} a max(0, b - a.u_ref) / (a^T W^{-1} a)``.
    With bounds the KKT conditions give ``u(lam) = clip(u_ref + lam W^{-1} a / 2)``;
    ``phi(lam) = a.u(lam)`` is continuous, non-decreasing and piecewise linear,
    so the multiplier is found exactly on the segment between breakpoints where
    ``phi`` crosses ``b``.  If ``max_box a.u < b`` the problem is infeasible and
    the least-violating box point (maximiser of ``a.u``, ties toward
    ``u_ref``) is returned.
    """
    u0 = _clip(u_ref, lo, hi)
    if float(a @ u0) >= b:
        return QPResult(u0, "optimal")
    d = a / w  # direction of W^{-1} a
    if lo is None:
        den = float(a @ d)
        if den <= 0.0:
            return QPResult(u0, "infeasible")
        return QPResult(u_ref + d * ((b - float(a @ u_ref)) / den), "optimal")
    # breakpoints where a coordinate hits its bound
    with np.errstate(divide="ignore", invalid="ignore"):
        t_hi = np.where(d > 0, (hi - u_ref) / d, np.where(d < 0, (lo - u_ref) / d, np.inf))
        t_lo = np.where(d > 0, (lo - u_ref) / d, np.where(d < 0, (hi - u_ref) / d, -np.inf))
    umax = np.where(a > 0, hi, np.where(a < 0, lo, u0))
    if float(a @ umax) < b:
        return QPResult(umax, "infeasible")
    bps = np.unique(np.concatenate([t_lo[np.isfinite(t_lo)], t_hi[np.isfinite(t_hi)], [0.0]]))
    bps = bps[bps >= 0.0]
    prev_t, prev_phi = 0.0, float(a @ u0)
    for t in bps[1:] if bps[0] == 0.0 else bps:
        ut = _clip(u_ref + t * d, lo, hi)
        phi = float(a @ ut)
        if phi >= b:
            lam = prev_t + (t - prev_t) * (b - prev_phi) / (phi - prev_phi) if phi > prev_phi else t
            return QPResult(_clip(u_ref + lam * d, lo, hi), "optimal")
        prev_t, prev_phi = t, phi
    # phi reaches its maximum at the last breakpoint; b <= max was checked
    return QPResult(umax, "optimal")


def solve_daqp(
    W: np.ndarray,
    u_ref: np.ndarray,
    A: np.ndarray,
    b: np.ndarray,
    lo: np.ndarray | None,
    hi: np.ndarray | None,
    slack_penalty: float | None = None,
) -> QPResult:
    """General case through DAQP (``0.5 u^T H u + f^T u``, ``H = 2W``, ``f = -2 W u_ref``).

    With ``slack_penalty = rho`` the constraints become ``A u + s >= b``,
    ``s >= 0``, and ``rho |s|^2`` is added to the cost (always feasible).
    """
    import daqp  # core dependency; imported here to keep import time low

    m = u_ref.shape[0]
    k = A.shape[0]
    if slack_penalty is None:
        H = 2.0 * W
        f = -2.0 * (W @ u_ref)
        Ac = A
        nv = m
    else:
        nv = m + k
        H = np.zeros((nv, nv))
        H[:m, :m] = 2.0 * W
        H[m:, m:] = 2.0 * slack_penalty * np.eye(k)
        f = np.zeros(nv)
        f[:m] = -2.0 * (W @ u_ref)
        Ac = np.hstack([A, np.eye(k)])
    bl_box = np.full(nv, -INF)
    bu_box = np.full(nv, INF)
    if lo is not None:
        bl_box[:m] = lo
        bu_box[:m] = hi
    if slack_penalty is not None:
        bl_box[m:] = 0.0
    bupper = np.concatenate([bu_box, np.full(k, INF)])
    blower = np.concatenate([bl_box, b])
    sense = np.zeros(nv + k, dtype=np.int32)
    x, _fval, exitflag, _info = daqp.solve(
        np.ascontiguousarray(H), f, np.ascontiguousarray(Ac), bupper, blower, sense, primal_tol=DAQP_PRIMAL_TOL
    )
    x = np.asarray(x, dtype=float)
    if exitflag in (1, 2) and np.all(np.isfinite(x)):
        u = _clip(x[:m], lo, hi)
        return QPResult(u, "optimal", None if slack_penalty is None else np.maximum(x[m:], 0.0))
    if exitflag == -1:
        return QPResult(_clip(u_ref, lo, hi), "infeasible")
    return QPResult(_clip(u_ref, lo, hi), "error")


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
    cands = [_clip(u_ref, lo, hi)]
    if lo is not None:
        cands += [np.where(a > 0, hi, np.where(a < 0, lo, cands[0])) for a in A]
        m = u_ref.shape[0]
        if m <= 6:
            for mask in range(1 << m):
                cands.append(np.array([hi[i] if mask >> i & 1 else lo[i] for i in range(m)]))
    viol = [float(np.sum(np.maximum(b - A @ c, 0.0) ** 2)) for c in cands]
    best = cands[int(np.argmin(viol))]
    return QPResult(best, "error", np.maximum(b - A @ best, 0.0))


def solve_least_violation_rows(
    W: np.ndarray, U: np.ndarray, A: np.ndarray, b: np.ndarray, lo: np.ndarray | None, hi: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`c3bf.qp.solve_least_violation` for each row, DAQP called directly on reused buffers.

    The first attempt builds exactly the slack QP that ``solve_least_violation``
    builds first (same ``H``, ``f``, constraints, same ``rho``); a row where it
    fails goes through ``solve_least_violation`` itself (its retries).
    """
    import daqp

    R, N, m = A.shape
    nv = m + N
    H = np.zeros((nv, nv))
    H[:m, :m] = 2.0 * W
    Ac = np.zeros((N, nv))
    Ac[:, m:] = np.eye(N)
    bupper = np.full(nv + N, INF)
    blower = np.full(nv + N, -INF)
    if lo is not None:
        blower[:m] = lo
        bupper[:m] = hi
    blower[m:nv] = 0.0
    sense = np.zeros(nv + N, dtype=np.int32)
    wmax = float(np.max(np.abs(W)))
    rows_n2 = np.max(np.sum(A * A, axis=2), axis=1)
    F = -2.0 * (U @ W.T)
    out = np.empty((R, m))
    status = np.empty(R, dtype=object)
    diag = np.arange(m, nv)
    for i in range(R):
        rho = 1e8 * max(1.0, float(rows_n2[i])) * wmax
        H[diag, diag] = 2.0 * rho
        Ac[:, :m] = A[i]
        blower[nv:] = b[i]
        f = np.zeros(nv)
        f[:m] = F[i]
        x, _fval, exitflag, _info = daqp.solve(H, f, Ac, bupper, blower, sense)
        if exitflag in (1, 2) and np.all(np.isfinite(x)):
            xu = x[:m]
            out[i] = xu if lo is None else np.minimum(np.maximum(xu, lo), hi)
            status[i] = "infeasible"
        else:
            res = solve_least_violation(W, U[i], A[i], b[i], lo, hi)
            out[i], status[i] = res.u, res.status
    return out, status
