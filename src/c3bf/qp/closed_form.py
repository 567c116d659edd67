"""The CBF-QP with one constraint and a diagonal weight, solved exactly in closed form.

.. math::

    \\min_u\\ (u - u_{ref})^T W (u - u_{ref})
    \\quad\\text{s.t.}\\quad a^T u \\ge b,\\quad u_{min} \\le u \\le u_{max},
    \\qquad W = \\mathrm{diag}(w).

Without bounds the solution is

.. math::

    u = u_{ref} + W^{-1} a\\, \\frac{\\max(0,\\ b - a^T u_{ref})}{a^T W^{-1} a}.

With bounds the KKT conditions give ``u(t) = clip(u_ref + t W^{-1} a)`` for a
multiplier ``t >= 0`` (``t = lambda / 2``); ``phi(t) = a^T u(t)`` is
continuous, non-decreasing and piecewise linear, with breakpoints where a
coordinate reaches a bound, so ``t`` is found exactly on the segment where
``phi`` crosses ``b`` (first: if the unbounded solution is in the box, it is
the answer).  If ``max_box a^T u < b`` the problem is infeasible and
the least-violating box point (the maximiser of ``a^T u``, coordinates with
``a_i = 0`` at ``clip(u_ref)``) is returned.

One implementation, in Python floats (exact: the same operations as an array
version, without its per-call allocations); :func:`solve_closed_form` is its
NumPy-array entry point.
"""

from __future__ import annotations

import numpy as np

from c3bf.qp.result import QPResult

__all__ = ["closed_form", "solve_closed_form"]


def _phi_den(w: list, u_ref: list, a: list) -> tuple[float, float]:
    """``(a^T u_ref, a^T W^-1 a)``: the ray ``u_ref + t W^-1 a`` meets ``a^T u = b`` at ``t = (b - phi) / den``."""
    phi = 0.0
    den = 0.0
    for ai, wi, ri in zip(a, w, u_ref):
        phi += ai * ri
        den += ai * (ai / wi)
    return phi, den


def closed_form(
    w: list, u_ref: list, a: list, b: float, lo: list | None, hi: list | None
) -> tuple[list, str]:
    """Solve the one-constraint QP of the module docstring exactly.

    Parameters
    ----------
    w : list of float, length m
        Diagonal of ``W`` (all > 0).
    u_ref : list of float, length m
    a : sequence of float, length m
        Constraint row, ``a^T u >= b``.
    b : float
    lo, hi : list of float or None
        Bounds (``+-INF`` for a missing one), or None for no box.

    Returns
    -------
    u : list of float
    status : str
        ``"optimal"`` or ``"infeasible"`` (then ``u`` is the box point maximising ``a^T u``).
    """
    if lo is None:
        phi, den = _phi_den(w, u_ref, a)
        if phi >= b:
            return list(u_ref), "optimal"
        if den <= 0.0:
            return list(u_ref), "infeasible"
        t = (b - phi) / den
        return [ri + (ai / wi) * t for ai, wi, ri in zip(a, w, u_ref)], "optimal"
    u0 = []
    phi0 = 0.0
    for ri, li, hi_i, ai in zip(u_ref, lo, hi, a):
        ui = li if ri < li else (hi_i if ri > hi_i else ri)
        u0.append(ui)
        phi0 += ai * ui
    if phi0 >= b:
        return u0, "optimal"
    # exact shortcut: if the unbounded solution u_ref + t W^-1 a (t >= 0) lies in the box, it meets the
    # KKT conditions of the bounded problem (box multipliers 0), so it is the solution
    phi, den = _phi_den(w, u_ref, a)
    if den > 0.0:
        t = (b - phi) / den
        if t >= 0.0:
            u = [ri + (ai / wi) * t for ai, wi, ri in zip(a, w, u_ref)]
            inside = True
            for ui, li, hi_i in zip(u, lo, hi):
                if ui < li or ui > hi_i:
                    inside = False
                    break
            if inside:
                return u, "optimal"
    # the box point maximising a.u; infeasible if even it misses b
    umax = []
    phimax = 0.0
    for ai, li, hi_i, ui in zip(a, lo, hi, u0):
        e = hi_i if ai > 0.0 else (li if ai < 0.0 else ui)
        umax.append(e)
        phimax += ai * e
    if phimax < b:
        return umax, "infeasible"
    # breakpoints t >= 0 where coordinate i of u_ref + t d (d = W^-1 a) reaches a bound
    d = [ai / wi for ai, wi in zip(a, w)]
    ts = []
    for di, ri, li, hi_i in zip(d, u_ref, lo, hi):
        if di != 0.0:
            t1 = (hi_i - ri) / di
            t2 = (li - ri) / di
            if t1 >= 0.0 and t1 - t1 == 0.0:
                ts.append(t1)
            if t2 >= 0.0 and t2 - t2 == 0.0:
                ts.append(t2)
    ts.sort()  # a repeated breakpoint leaves phi unchanged: no de-duplication needed
    prev_t, prev_phi = 0.0, phi0
    for t in ts:
        phi = 0.0
        for ai, di, ri, li, hi_i in zip(a, d, u_ref, lo, hi):
            e = ri + t * di
            phi += ai * (li if e < li else (hi_i if e > hi_i else e))
        if phi >= b:
            lam = prev_t + (t - prev_t) * (b - prev_phi) / (phi - prev_phi) if phi > prev_phi else t
            out = []
            for di, ri, li, hi_i in zip(d, u_ref, lo, hi):
                e = ri + lam * di
                out.append(li if e < li else (hi_i if e > hi_i else e))
            return out, "optimal"
        prev_t, prev_phi = t, phi
    # phi reaches its maximum at the last breakpoint; b <= max was checked
    return umax, "optimal"


def solve_closed_form(
    w: np.ndarray, u_ref: np.ndarray, a: np.ndarray, b: float, lo: np.ndarray | None, hi: np.ndarray | None
) -> QPResult:
    """:func:`closed_form` on NumPy arrays (``lo``/``hi`` with ``+-INF`` for a missing bound, or None)."""
    u, status = closed_form(
        np.asarray(w, dtype=float).tolist(),
        np.asarray(u_ref, dtype=float).tolist(),
        np.asarray(a, dtype=float).tolist(),
        float(b),
        None if lo is None else np.asarray(lo, dtype=float).tolist(),
        None if hi is None else np.asarray(hi, dtype=float).tolist(),
    )
    return QPResult(np.array(u), status)
