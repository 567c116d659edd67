"""The CBF-QP by the compiled dual active-set solver of :mod:`c3bf._numba.qp` (numba), for one filter.

Solves, exactly (Goldfarb-Idnani; see :func:`c3bf._numba.qp.solve_qp`),

.. math::

    \\min_u\\ (u - u_{ref})^T W (u - u_{ref})
    \\quad\\text{s.t.}\\quad A u \\ge b,\\quad u_{min} \\le u \\le u_{max},

the problem :class:`c3bf.qp.DaqpDriver` solves, without DAQP's per-call
set-up.  Used by :class:`c3bf.SafetyFilter` for several hard constraints when
numba is installed; without numba (or when the kernel reports an error) the
filter uses DAQP.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from c3bf.qp.least_violation import _compiled_kernels

__all__ = ["ActiveSetDriver", "compiled_available"]


def compiled_available() -> bool:
    """Whether the compiled kernels import (numba installed); imports them on the first call."""
    return _compiled_kernels() is not None


class ActiveSetDriver:
    """Repeated CBF-QPs of one filter (same ``W`` and box) through :func:`c3bf._numba.qp.solve_qp`.

    Parameters
    ----------
    W : ndarray, shape (m, m)
        Symmetric positive-definite weight.
    lo, hi : ndarray, shape (m,), or None
        Box (``+-INF`` or ``+-inf`` for a missing bound), or None.
    """

    def __init__(self, W: np.ndarray, lo: np.ndarray | None, hi: np.ndarray | None) -> None:
        m = W.shape[0]
        self.m = m
        self.W = np.ascontiguousarray(W, dtype=float)
        self.lo = np.full(m, -np.inf) if lo is None else np.ascontiguousarray(lo, dtype=float)
        self.hi = np.full(m, np.inf) if hi is None else np.ascontiguousarray(hi, dtype=float)
        self._kernels = None

    def solve(self, u_ref: list, A: Sequence[Sequence[float]], b: list) -> tuple[list, str] | None:
        """``(u, status)`` with status ``"optimal"`` or ``"infeasible"``; None if the kernel is not
        available or reports an error (the caller then uses DAQP)."""
        kernels = self._kernels
        if kernels is None:
            kernels = self._kernels = _compiled_kernels() or False
        if kernels is False:
            return None
        k, m = len(b), self.m
        u, status = kernels.solve_qp(
            self.W, np.array(u_ref, dtype=float), np.array(A, dtype=float).reshape(k, m), np.array(b, dtype=float),
            self.lo, self.hi, kernels.FEAS_REL, kernels.DEP_TOL, kernels.default_max_iter(k, m),
        )
        if status == kernels.OPTIMAL:
            return u.tolist(), "optimal"
        if status == kernels.INFEASIBLE:
            return u.tolist(), "infeasible"
        return None

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_kernels"] = None  # a module: resolved again after unpickling
        return state
