"""Plain-Python-float twins of the small QP solvers, for the filter's fast path.

Same algorithms and formulas as :func:`c3bf.qp.solve_closed_form`; the
inputs are lists of floats (``lo``/``hi`` use ``+-INF = 1e30`` for a missing
bound, or are None for no box), so a call allocates no NumPy array.
"""

from __future__ import annotations

import math

__all__ = ["closed_form_floats"]


def _dot(a: list, b: list) -> float:
    return sum([x * y for x, y in zip(a, b)])


def _clip(u: list, lo: list | None, hi: list | None) -> list:
    if lo is None:
        return list(u)
    return [min(max(x, a), b) for x, a, b in zip(u, lo, hi)]


def closed_form_floats(
    w: list, u_ref: list, a: list, b: float, lo: list | None, hi: list | None
) -> tuple[list, str]:
    """One constraint ``a.u >= b``, diagonal weights ``w``, optional box; exact.

    See :func:`c3bf.qp.solve_closed_form` for the maths: the KKT point is
    ``u(lam) = clip(u_ref + lam W^{-1} a / 2)`` with ``phi(lam) = a.u(lam)``
    piecewise linear and non-decreasing; the multiplier is found on the
    segment between breakpoints where ``phi`` reaches ``b``.  Returns
    ``(u, status)`` with status ``"optimal"`` or ``"infeasible"`` (then ``u``
    is the box point maximising ``a.u``, ties toward ``u_ref``).
    """
    u0 = _clip(u_ref, lo, hi)
    phi0 = _dot(a, u0)
    if phi0 >= b:
        return u0, "optimal"
    d = [ai / wi for ai, wi in zip(a, w)]
    if lo is None:
        den = _dot(a, d)
        if den <= 0.0:
            return u0, "infeasible"
        t = (b - _dot(a, u_ref)) / den
        return [ui + di * t for ui, di in zip(u_ref, d)], "optimal"
    umax = [hi_i if ai > 0 else (lo_i if ai < 0 else u0_i) for ai, lo_i, hi_i, u0_i in zip(a, lo, hi, u0)]
    if _dot(a, umax) < b:
        return umax, "infeasible"
    bps = {0.0}
    for di, ui, lo_i, hi_i in zip(d, u_ref, lo, hi):
        if di > 0:
            bps.add((hi_i - ui) / di)
            bps.add((lo_i - ui) / di)
        elif di < 0:
            bps.add((lo_i - ui) / di)
            bps.add((hi_i - ui) / di)
    ts = sorted(t for t in bps if t >= 0.0 and math.isfinite(t))
    prev_t, prev_phi = 0.0, phi0
    for t in ts[1:] if ts[0] == 0.0 else ts:
        ut = _clip([ui + t * di for ui, di in zip(u_ref, d)], lo, hi)
        phi = _dot(a, ut)
        if phi >= b:
            lam = prev_t + (t - prev_t) * (b - prev_phi) / (phi - prev_phi) if phi > prev_phi else t
            return _clip([ui + lam * di for ui, di in zip(u_ref, d)], lo, hi), "optimal"
        prev_t, prev_phi = t, phi
    return umax, "optimal"


def closed_form_2(w: list, u_ref: list, a: tuple, b: float, lo: list | None, hi: list | None) -> tuple[list, str]:
    """:func:`closed_form_floats` written out for two inputs (same algorithm, same formulas).

    Breakpoints are not de-duplicated (a repeated breakpoint leaves ``phi``
    unchanged, so it cannot change the returned point).
    """
    r0, r1 = u_ref
    a0, a1 = a
    if lo is None:
        v0, v1 = r0, r1
    else:
        l0, l1 = lo
        h0, h1 = hi
        v0 = l0 if r0 < l0 else (h0 if r0 > h0 else r0)
        v1 = l1 if r1 < l1 else (h1 if r1 > h1 else r1)
    phi0 = a0 * v0 + a1 * v1
    if phi0 >= b:
        return [v0, v1], "optimal"
    d0 = a0 / w[0]
    d1 = a1 / w[1]
    if lo is None:
        den = a0 * d0 + a1 * d1
        if den <= 0.0:
            return [v0, v1], "infeasible"
        t = (b - (a0 * r0 + a1 * r1)) / den
        return [r0 + d0 * t, r1 + d1 * t], "optimal"
    m0 = h0 if a0 > 0 else (l0 if a0 < 0 else v0)
    m1 = h1 if a1 > 0 else (l1 if a1 < 0 else v1)
    if a0 * m0 + a1 * m1 < b:
        return [m0, m1], "infeasible"
    if d0 != 0.0:
        ts = [(h0 - r0) / d0, (l0 - r0) / d0]
        if d1 != 0.0:
            ts += [(h1 - r1) / d1, (l1 - r1) / d1]
    elif d1 != 0.0:
        ts = [(h1 - r1) / d1, (l1 - r1) / d1]
    else:
        ts = []
    ts = [t for t in ts if t >= 0.0 and t - t == 0.0]
    ts.sort()
    prev_t, prev_phi = 0.0, phi0
    for t in ts:
        e0 = r0 + t * d0
        e1 = r1 + t * d1
        phi = a0 * (l0 if e0 < l0 else (h0 if e0 > h0 else e0)) + a1 * (l1 if e1 < l1 else (h1 if e1 > h1 else e1))
        if phi >= b:
            lam = prev_t + (t - prev_t) * (b - prev_phi) / (phi - prev_phi) if phi > prev_phi else t
            e0 = r0 + lam * d0
            e1 = r1 + lam * d1
            return [l0 if e0 < l0 else (h0 if e0 > h0 else e0), l1 if e1 < l1 else (h1 if e1 > h1 else e1)], "optimal"
        prev_t, prev_phi = t, phi
    return [m0, m1], "optimal"
