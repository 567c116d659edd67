"""The DAQP driver: the CBF-QP and its slack (relaxed) form through the dual active-set solver DAQP.

DAQP solves ``min 0.5 x^T H x + f^T x`` s.t. ``blower <= [x; A x] <= bupper``.
The CBF-QP

.. math::

    \\min_u\\ (u - u_{ref})^T W (u - u_{ref})
    \\quad\\text{s.t.}\\quad A u \\ge b,\\quad u_{min} \\le u \\le u_{max}

is ``H = 2 W``, ``f = -2 W u_ref``, the box as simple bounds and the rows
``A u >= b``.  The slack form (always feasible) adds ``s >= 0`` with
``A u + s >= b`` and ``rho |s|^2`` to the cost (:func:`slack_qp`).

:func:`solve_daqp` takes NumPy arrays; :class:`DaqpDriver` holds one filter's
constants (``H``, bound vectors per number of rows) for repeated calls with
Python-float data.  Both call DAQP and read its answer through one
function, :func:`_run`.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from c3bf.qp.result import INF, QPResult

__all__ = ["DAQP_PRIMAL_TOL", "DaqpDriver", "slack_qp", "solve_daqp"]

#: DAQP primal feasibility tolerance: below the filter's FEAS_TOL (1e-7 relative) so that a
#: solution DAQP calls optimal also passes the filter's own constraint check (DAQP's default is 1e-6)
DAQP_PRIMAL_TOL = 1e-9


def _run(
    solve, H: np.ndarray, f: np.ndarray, A: np.ndarray, bupper: np.ndarray, blower: np.ndarray, sense: np.ndarray,
    m: int, u_ref: list, lo: list | None, hi: list | None,
) -> tuple[list, str, list]:
    """Call DAQP and read its answer: ``(u, status, x)``; the one place the CBF-QP meets DAQP.

    Solved (exit flag 1 or 2) with a finite ``x``: its first ``m`` entries
    clipped to the box (DAQP meets the bounds to its tolerance), ``"optimal"``;
    otherwise ``clip(u_ref)`` with ``"infeasible"`` (exit flag -1) or ``"error"``.
    ``x`` is DAQP's full primal (``(u, s)`` for the slack QP).
    """
    x, _fval, exitflag, _info = solve(H, f, A, bupper, blower, sense, primal_tol=DAQP_PRIMAL_TOL)
    x = x.tolist()
    if (exitflag == 1 or exitflag == 2) and sum(x) * 0.0 == 0.0:
        u = x[:m]
        status = "optimal"
    else:
        u = list(u_ref)
        status = "infeasible" if exitflag == -1 else "error"
    if lo is not None:
        u = [a if a > l else l for a, l in zip(u, lo)]
        u = [a if a < h else h for a, h in zip(u, hi)]
    return u, status, x


def _bounds(size: int, m: int, lo: np.ndarray | None, hi: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """DAQP's ``(bupper, blower)`` of ``size`` entries: ``lo <= u <= hi`` on the first ``m``, free elsewhere."""
    bupper = np.full(size, INF)
    blower = np.full(size, -INF)
    if lo is not None:
        blower[:m] = lo
        bupper[:m] = hi
    return bupper, blower


def slack_qp(
    W: np.ndarray, u_ref: np.ndarray, A: np.ndarray, b: np.ndarray, lo: np.ndarray | None, hi: np.ndarray | None,
    rho: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """DAQP data ``(H, f, A_c, bupper, blower, sense)`` of the slack QP in ``x = (u, s)``.

    .. math::

        \\min_{u, s}\\ (u - u_{ref})^T W (u - u_{ref}) + \\rho\\, |s|^2
        \\quad\\text{s.t.}\\quad A u + s \\ge b,\\ s \\ge 0,\\ u_{min} \\le u \\le u_{max}.
    """
    m = u_ref.shape[0]
    k = A.shape[0]
    nv = m + k
    H = np.zeros((nv, nv))
    H[:m, :m] = 2.0 * W
    H[m:, m:] = 2.0 * rho * np.eye(k)
    f = np.zeros(nv)
    f[:m] = -2.0 * (W @ u_ref)
    Ac = np.hstack([A, np.eye(k)])
    bupper, blower = _bounds(nv + k, m, lo, hi)
    blower[m:nv] = 0.0
    blower[nv:] = b
    return H, f, np.ascontiguousarray(Ac), bupper, blower, np.zeros(nv + k, dtype=np.int32)


def solve_daqp(
    W: np.ndarray,
    u_ref: np.ndarray,
    A: np.ndarray,
    b: np.ndarray,
    lo: np.ndarray | None,
    hi: np.ndarray | None,
    slack_penalty: float | None = None,
) -> QPResult:
    """The CBF-QP (module docstring) through DAQP, on NumPy arrays.

    With ``slack_penalty = rho`` the slack QP of :func:`slack_qp` (always
    feasible); ``QPResult.slack`` then holds ``s``.
    """
    import daqp  # core dependency; imported here to keep import time low

    m = u_ref.shape[0]
    k = A.shape[0]
    if slack_penalty is None:
        H = np.ascontiguousarray(2.0 * W)
        f = -2.0 * (W @ u_ref)
        bupper, blower = _bounds(m + k, m, lo, hi)
        blower[m:] = b
        Ac = np.ascontiguousarray(A)
        sense = np.zeros(m + k, dtype=np.int32)
    else:
        H, f, Ac, bupper, blower, sense = slack_qp(W, u_ref, A, b, lo, hi, slack_penalty)
    u, status, xl = _run(
        daqp.solve, H, f, Ac, bupper, blower, sense, m, u_ref.tolist(),
        None if lo is None else list(lo), None if hi is None else list(hi),
    )
    slack = None
    if slack_penalty is not None and status == "optimal":
        slack = np.maximum(np.asarray(xl[m:], dtype=float), 0.0)
    return QPResult(np.array(u, dtype=float), status, slack)


class DaqpDriver:
    """DAQP for repeated CBF-QPs of one filter (same ``W`` and box), data as Python floats.

    Holds ``H = 2 W`` and, per number of rows ``k``, the bound vectors (the
    box part filled once; the rows' lower bounds written per call).

    Parameters
    ----------
    W : ndarray, shape (m, m)
    w_diag : ndarray, shape (m,), or None
        Diagonal of ``W`` when it is diagonal (then ``W u_ref`` is formed exactly as ``w_i u_i``).
    lo, hi : ndarray, shape (m,), or None
        Box with ``+-INF`` for a missing bound, or None.
    """

    def __init__(self, W: np.ndarray, w_diag: np.ndarray | None, lo: np.ndarray | None, hi: np.ndarray | None):
        import daqp

        self._solve = daqp.solve
        self.m = W.shape[0]
        self.H = np.ascontiguousarray(2.0 * W)
        self.w = None if w_diag is None else w_diag.tolist()
        self.W_rows = W.tolist()
        self.lo = None if lo is None else lo.tolist()
        self.hi = None if hi is None else hi.tolist()
        self._buffers: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def _bounds(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        buf = self._buffers.get(k)
        if buf is None:
            m = self.m
            bupper = np.full(m + k, INF)
            blower = np.full(m + k, -INF)
            if self.lo is not None:
                blower[:m] = self.lo
                bupper[:m] = self.hi
            buf = self._buffers[k] = (bupper, blower, np.zeros(m + k, dtype=np.int32))
        return buf

    def solve(self, u_ref: list, A: Sequence[Sequence[float]], b: list) -> tuple[list, str]:
        """``(u, status)`` of the CBF-QP with rows ``A u >= b`` (``k = len(b)`` rows of ``m`` floats)."""
        k = len(b)
        m = self.m
        bupper, blower, sense = self._bounds(k)
        blower[m:] = b
        if self.w is not None:  # diagonal W: (W u_ref)_i = w_i u_i exactly
            f = np.array([-2.0 * (wi * ui) for wi, ui in zip(self.w, u_ref)])
        else:
            f = np.array([-2.0 * sum([wij * uj for wij, uj in zip(row, u_ref)]) for row in self.W_rows])
        Ac = np.array(A, dtype=float).reshape(k, m)
        u, status, _x = _run(self._solve, self.H, f, Ac, bupper, blower, sense, m, u_ref, self.lo, self.hi)
        return u, status
