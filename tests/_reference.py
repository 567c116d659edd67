"""Independent reference solvers for the tests (numpy and scipy only; no cvxpy, no c3bf).

* :func:`reference_qp` solves the CBF-QP

  .. math:: \\min_u (u - u_{ref})^T W (u - u_{ref}) \\quad \\text{s.t.}\\quad A u \\ge b,\\;
            u_{min} \\le u \\le u_{max}

  exactly, by enumerating active sets: for every set ``S`` of at most ``m``
  linearly independent constraints (rows of ``A`` and finite bounds) it solves the
  KKT system ``W (u - u_ref) = G_S^T lam``, ``G_S u = h_S`` and keeps the ``u`` that is
  primal feasible with ``lam >= 0``.  ``W`` positive definite makes the minimiser
  unique and the KKT conditions sufficient, and some independent active set always
  carries its multipliers, so the enumeration is exact (``O(C(k + 2m, m))`` small
  solves: meant for ``m <= 4`` and a dozen constraints).
* :func:`reference_least_violation` minimises the violation
  ``V(u) = sum_i max(0, b_i - A_i u)^2`` over the box (or over ``R^m``) with
  ``scipy.optimize``: L-BFGS-B on the box rescaled to ``[-1, 1]^m`` from several
  starts, each answer polished by the exact bounded least-squares problem of its
  violated rows (``scipy.optimize.lsq_linear``), the best kept.

Both are independent of the code under test: they share no routine with c3bf.qp.
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy.optimize import lsq_linear, minimize

__all__ = ["reference_qp", "reference_least_violation", "violation"]


def _constraints(A, b, lo, hi, m):
    """All constraints as ``G u >= h``: the rows of ``A``, then the finite bounds."""
    rows, rhs = [np.atleast_2d(np.asarray(A, dtype=float)).reshape(-1, m)], [np.asarray(b, dtype=float).reshape(-1)]
    eye = np.eye(m)
    if lo is not None:
        lo = np.broadcast_to(np.asarray(lo, dtype=float), (m,))
        keep = np.isfinite(lo)
        rows.append(eye[keep])
        rhs.append(lo[keep])
    if hi is not None:
        hi = np.broadcast_to(np.asarray(hi, dtype=float), (m,))
        keep = np.isfinite(hi)
        rows.append(-eye[keep])
        rhs.append(-hi[keep])
    return np.vstack(rows), np.concatenate(rhs)


def reference_qp(W, u_ref, A, b, lo=None, hi=None, tol: float = 1e-9) -> np.ndarray | None:
    """The exact minimiser of the CBF-QP (see module docstring), or ``None`` if it is infeasible.

    Parameters
    ----------
    W : array_like, shape (m, m)
        Positive-definite weight.
    u_ref : array_like, shape (m,)
    A : array_like, shape (k, m)
    b : array_like, shape (k,)
    lo, hi : array_like, shape (m,), optional
        Input bounds (``+-inf`` entries are absent bounds).
    tol : float
        Relative tolerance of the primal and dual feasibility tests.
    """
    W = np.asarray(W, dtype=float)
    u_ref = np.asarray(u_ref, dtype=float).reshape(-1)
    m = u_ref.size
    G, h = _constraints(A, b, lo, hi, m)
    scale = 1.0 + np.abs(G).sum(axis=1) * (1.0 + np.abs(u_ref).max()) + np.abs(h)
    Wu = W @ u_ref
    for size in range(0, min(m, G.shape[0]) + 1):
        for S in itertools.combinations(range(G.shape[0]), size):
            GS = G[list(S)]
            if size and np.linalg.matrix_rank(GS) < size:
                continue
            K = np.zeros((m + size, m + size))
            K[:m, :m] = W
            K[:m, m:] = -GS.T
            K[m:, :m] = GS
            sol = np.linalg.solve(K, np.concatenate([Wu, h[list(S)]]))
            u, lam = sol[:m], sol[m:]
            if np.all(G @ u - h >= -tol * scale) and np.all(lam >= -tol * (1.0 + np.abs(lam).max(initial=0.0))):
                return u
    return None


def violation(A, b, u) -> float:
    """``V(u) = sum_i max(0, b_i - A_i u)^2``."""
    r = np.asarray(b, dtype=float) - np.asarray(A, dtype=float) @ np.asarray(u, dtype=float)
    return float(np.sum(np.maximum(r, 0.0) ** 2))


def reference_least_violation(A, b, lo=None, hi=None) -> tuple[float, np.ndarray]:
    """``(min V, argmin)`` of ``V(u) = sum max(0, b - A u)^2`` over ``lo <= u <= hi`` (``None``: no bound).

    An independent minimisation with scipy.optimize (see module docstring): the value
    is an upper bound of the minimum, equal to it up to the solvers' tolerances.
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    b = np.asarray(b, dtype=float).reshape(-1)
    m = A.shape[1]
    lo = np.full(m, -np.inf) if lo is None else np.broadcast_to(np.asarray(lo, dtype=float), (m,)).copy()
    hi = np.full(m, np.inf) if hi is None else np.broadcast_to(np.asarray(hi, dtype=float), (m,)).copy()
    boxed = np.isfinite(lo) & np.isfinite(hi)
    # u = c + r v: a finite box becomes [-1, 1]; unbounded coordinates keep their scale
    c, r = np.zeros(m), np.ones(m)
    c[boxed], r[boxed] = (lo[boxed] + hi[boxed]) / 2.0, (hi[boxed] - lo[boxed]) / 2.0
    As, bs = A * r, b - A @ c
    sc = max(float(np.abs(As).max(initial=0.0)), float(np.abs(bs).max(initial=0.0)), 1e-300)
    As, bs = As / sc, bs / sc
    vlo = np.where(np.isfinite(lo), (lo - c) / r, -np.inf)
    vhi = np.where(np.isfinite(hi), (hi - c) / r, np.inf)

    def fun(v):
        res = np.maximum(bs - As @ v, 0.0)
        return float(res @ res), -2.0 * As.T @ res

    def polish(v):
        """Exact bounded least squares on the rows violated at ``v`` (repeated while that set changes)."""
        for _ in range(5):
            act = bs - As @ v > 0.0
            if not act.any():
                return v
            sol = lsq_linear(As[act], bs[act], bounds=(vlo, vhi), method="bvls", tol=1e-15)
            v_new = np.clip(sol.x, vlo, vhi)
            if np.array_equal(bs - As @ v_new > 0.0, act):
                return v_new
            v = v_new
        return v

    starts = [np.clip(np.zeros(m), vlo, vhi), np.clip(np.linalg.lstsq(As, bs, rcond=None)[0], vlo, vhi)]
    starts.append(np.clip(np.where(np.isfinite(vhi), vhi, 1.0) * np.sign(As.T @ bs), vlo, vhi))
    bounds = list(zip(np.where(np.isfinite(vlo), vlo, None), np.where(np.isfinite(vhi), vhi, None)))
    best_val, best_v = np.inf, starts[0]
    for v0 in starts:
        opt = minimize(fun, v0, jac=True, method="L-BFGS-B", bounds=bounds,
                       options={"ftol": 1e-16, "gtol": 1e-14, "maxiter": 20000, "maxcor": 30})
        for v in (np.clip(opt.x, vlo, vhi), polish(np.clip(opt.x, vlo, vhi))):
            val = fun(v)[0]
            if val < best_val:
                best_val, best_v = val, v
    u = np.clip(c + r * best_v, lo, hi)
    return violation(A, b, u), u
