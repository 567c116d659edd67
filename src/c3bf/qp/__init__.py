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

__all__ = ["QPResult", "solve_closed_form", "solve_daqp", "solve_least_violation", "INF"]

INF = 1e30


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
        np.ascontiguousarray(H), f, np.ascontiguousarray(Ac), bupper, blower, sense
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

    Minimises ``sum_j max(0, b_j - A_j u)^2`` over the box (weight ``penalty``
    relative to the tracking cost, which only breaks ties toward ``u_ref``).
    """
    scale = float(np.max(np.abs(W))) * max(1.0, float(np.max(np.sum(A * A, axis=1))))
    res = solve_daqp(W, u_ref, A, b, lo, hi, slack_penalty=penalty * scale)
    if res.status == "optimal":
        return QPResult(res.u, "infeasible", res.slack)
    return QPResult(_clip(u_ref, lo, hi), "error", np.maximum(b - A @ _clip(u_ref, lo, hi), 0.0))
