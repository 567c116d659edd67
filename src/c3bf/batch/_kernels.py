"""Compiled (numba) kernels of the batched filter; optional (extra ``fast``).

Imported only by :mod:`c3bf.batch.filter` (and, for the reference-point
kinematics, :mod:`c3bf._numba.sim`) when numba is importable.  Each kernel computes, row by row and in the same floating
point operations, exactly what the NumPy backend computes:

* reference-point kinematics of the model (``model_kind``: UNICYCLE with
  offset ``l``, BICYCLE small-slip with ``l_r`` including the ``B_p`` beta
  term, POINT2D), as the models' ``point``;
* ``h``, ``dh/dp``, ``dh/dv`` and flags of the barrier (``barrier_kind``:
  C3BF, HOCBF (``k1``), HO_SQRT (``k``), ELLIPSE, HORIZON (``tau``, or
  ``-v_max`` for the per-obstacle default horizon)), as the barriers'
  ``value_and_grad`` (same tangent-length band / inside extension, same
  ``SPEED_EPS`` regularisation, same flags);
* ``L_f h = <dh/dp, v> - <dh/dv, a_0>``, ``L_g h = -dh/dp^T B_p - dh/dv^T B_v``
  and the ``no_input`` flag, as :meth:`BatchSafetyFilter._lie`;
* the two-variable QP by the same active-set enumeration as
  :func:`c3bf.qp.enumeration.solve_two_input` (same tolerances, same pruning, same
  tie-breaking order), then the clip to the bounds and, for one obstacle and
  diagonal ``W``, the closed form's infeasible fallback.  Rows still
  infeasible are left to the caller (least-violation QP, DAQP).

Tolerances and regularisation constants are passed in (``consts``) rather
than read as globals, so cached compilations never hold stale values.
``error_model="numpy"``: a division by zero gives inf/NaN as in NumPy (the
enumeration discards such candidates) instead of raising.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange, set_parallel_chunksize

from c3bf._numba import qp as compiled_qp
from c3bf._numba import views
from c3bf.batch.filter import BarrierKind, ModelKind
from c3bf.filter import Status
from c3bf._numba import limits as compiled_limits
from c3bf.filter.info import ACTIVE_TOL, LG_NOISE_REL, MAGNITUDE_MAX, MODIFIED_TOL
from c3bf.qp.scaling import ROW_SCALE_MAX

# kinematics and barrier codes (values of c3bf.batch.filter.ModelKind / BarrierKind)
UNICYCLE = int(ModelKind.UNICYCLE)
BICYCLE = int(ModelKind.BICYCLE)
POINT2D = int(ModelKind.POINT2D)
C3BF = int(BarrierKind.C3BF)
HOCBF = int(BarrierKind.HOCBF)
HO_SQRT = int(BarrierKind.HO_SQRT)
ELLIPSE = int(BarrierKind.ELLIPSE)
HORIZON = int(BarrierKind.HORIZON)

# status codes written to ``code`` (values of :class:`c3bf.filter.Status`)
OPTIMAL = int(Status.OPTIMAL)
INFEASIBLE = int(Status.INFEASIBLE)
ERROR = int(Status.ERROR)
RELAXED = int(Status.RELAXED)
#: internal code, never reported: the row still needs the caller's QP (least violation, or the slack QP)
NEEDS_CALLER_QP = 4

# indices into ``consts``
(_BAND, _LOW2, _SEPS, _NOIN, _FREL, _MTOL, _DTOL, _FTOL, _LV_FREL, _LV_DEP, _RHO, _TAU_MIN, _TAU_FACTOR,
 _SOFT, _BLEND) = range(15)

_JIT = dict(cache=True, fastmath=False, error_model="numpy", nogil=True)
#: row helpers are inlined into the batch loops (no per-call reference counting of ~30 array arguments)
_INL = dict(_JIT, inline="always")
#: iteration bound of the compiled QPs, the one formula of c3bf._numba.qp
_lv_max_iter = njit(**_INL)(compiled_qp.default_max_iter)
#: the dense QP's test "u_ref in the box and meeting every row" (then u_ref is its answer), inlined
_feasible_reference = njit(**_INL)(compiled_qp._feasible_reference.py_func)


#: the views without reference counting (c3bf._numba.views), under the names the kernels use
_borrow, _keep = views.borrow, views.keep


@njit(**_INL)
def point(model_kind, model_param, x):
    """Reference-point kinematics as the model's ``point``, flattened for one state ``x``.

    Returns ``(px, py, wx, wy, a0x, a0y, Bv00, Bv01, Bv10, Bv11, Bp00, Bp01, Bp10, Bp11, has_bp)``:
    position ``p_v``, velocity ``v_v``, drift acceleration ``a_0``, ``B_v`` and ``B_p`` (input maps of
    ``dv_v/dt`` and ``dp_v/dt``), with ``dv_v/dt = a_0 + B_v u`` (notes section 2).
    """
    if model_kind == UNICYCLE:
        l = model_param
        th, v, w = x[2], x[3], x[4]
        c, s = math.cos(th), math.sin(th)
        return (x[0] + l * c, x[1] + l * s, v * c - l * w * s, v * s + l * w * c,
                -v * w * s - l * w * w * c, v * w * c - l * w * w * s,
                c, -l * s, s, l * c, 0.0, 0.0, 0.0, 0.0, False)
    if model_kind == BICYCLE:
        th, v = x[2], x[3]
        c, s = math.cos(th), math.sin(th)
        k = v * v / model_param
        return (x[0], x[1], v * c, v * s, 0.0, 0.0, c, -k * s, s, k * c, 0.0, -v * s, 0.0, v * c, True)
    return (x[0], x[1], x[2], x[3], 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, False)


@njit(**_INL)
def scale_row(G, g, j, m, Gs, gs):
    """Row ``j`` of ``G u >= g`` into ``Gs, gs``, divided by a power of two near its size when it is larger than
    ``ROW_SCALE_MAX`` (the rule of :func:`c3bf.qp.scaling.rescale_rows`; the scaling itself is exact)."""
    s = abs(g[j])
    for q in range(m):
        if abs(G[j, q]) > s:
            s = abs(G[j, q])
    f = 1.0
    if s > ROW_SCALE_MAX and math.isfinite(s):
        f = math.ldexp(1.0, -math.frexp(s)[1])
    for q in range(m):
        Gs[j, q] = G[j, q] * f
    gs[j] = g[j] * f


@njit(**_INL)
def cone_terms(q, vv, r, consts):
    """``(s, ds/dq, flags)`` from ``q = |p|^2 - r^2`` and ``|v|^2``: the tangent length of
    :func:`c3bf.barriers.base.tangent_length` and the flags of :func:`c3bf.barriers.cone.cone_terms`."""
    delta = consts[_BAND] * r
    fdelta = delta if delta >= 1e-9 else 1e-9
    d2 = fdelta * fdelta
    if q >= d2:
        s = math.sqrt(q)
        ds = 0.5 / s
    elif q >= 0.0:
        t = (q - d2) / d2
        s = fdelta * (1.0 + 0.5 * t - 0.5 * t * t)
        ds = (0.5 - t) / fdelta
    else:
        s = 1.5 * q / fdelta
        ds = 1.5 / fdelta
    flags = 1 if vv < consts[_LOW2] else 0  # FLAG_LOW_SPEED
    if q < delta * delta:
        flags |= 2 if q <= 0.0 else 4  # FLAG_INSIDE, FLAG_BOUNDARY_BAND
    return s, ds, flags


@njit(**_INL)
def speed_term(p0, p1, v0, v1, r, s, ds, consts):
    """``(psi, psi_p0, psi_p1, psi_v0, psi_v1)``: the regularised speed of the cone barriers and its gradients,
    as :func:`c3bf.barriers.base.speed_term` (same branches, same operations) for one planar pair."""
    eps = consts[_SEPS]
    t = math.sqrt(v0 * v0 + v1 * v1)
    if eps == 0.0 or t >= (1.0 + consts[_BLEND]) * eps:  # away from rest: psi = |v| - eps
        return t - eps, 0.0, 0.0, v0 / t, v1 / t
    soft = consts[_SOFT]
    a = eps / (1.0 + math.sqrt(1.0 + soft * soft))
    dl = soft * a
    d2 = dl * dl
    n2 = p0 * p0 + p1 * p1
    inv = 1.0 / n2 if n2 > 0.0 else 0.0
    si = -s * inv
    e0 = si * p0 - r * inv * p1  # the cone's right-edge direction
    e1 = si * p1 + r * inv * p0
    ae0, ae1 = a * e0, a * e1
    w0, w1 = v0 + ae0, v1 + ae1
    nw = math.sqrt((w0 * w0 + w1 * w1) + d2)
    ne = math.sqrt((ae0 * ae0 + ae1 * ae1) + d2)
    psi0 = nw - ne
    u0, u1 = w0 / nw, w1 / nw
    y0, y1 = u0 - ae0 / ne, u1 - ae1 / ne
    k = 2.0 * (ds * (p0 * y0 + p1 * y1) + (e0 * y0 + e1 * y1))
    g0 = (-s * y0 + r * y1) - k * p0
    g1 = (-s * y1 - r * y0) - k * p1
    x = (t - eps) / (consts[_BLEND] * eps)
    x = 0.0 if x < 0.0 else (1.0 if x > 1.0 else x)
    lam = x * x * (3.0 - 2.0 * x)
    dlam = 6.0 * x * (1.0 - x) / (consts[_BLEND] * eps)
    far = t - eps
    cp = (1.0 - lam) * a * inv
    cu = lam + (far - psi0) * dlam
    n0, n1 = (v0 / t, v1 / t) if lam > 0.0 else (0.0, 0.0)
    return psi0 + lam * (far - psi0), cp * g0, cp * g1, (1.0 - lam) * u0 + cu * n0, (1.0 - lam) * u1 + cu * n1


@njit(**_INL)
def speed_term_nd(p, v, r, s, ds, consts, sp, sv):
    """:func:`speed_term` in any dimension ``d``: returns ``psi``, writes ``psi_p``, ``psi_v`` into ``sp``, ``sv``."""
    d = p.shape[0]
    eps = consts[_SEPS]
    vv = 0.0
    for k in range(d):
        vv += v[k] * v[k]
    t = math.sqrt(vv)
    if eps == 0.0 or t >= (1.0 + consts[_BLEND]) * eps:  # away from rest: psi = |v| - eps
        for k in range(d):
            sp[k] = 0.0
            sv[k] = v[k] / t
        return t - eps
    soft = consts[_SOFT]
    a = eps / (1.0 + math.sqrt(1.0 + soft * soft))
    dl = soft * a
    d2 = dl * dl
    n2 = 0.0
    for k in range(d):
        n2 += p[k] * p[k]
    inv = 1.0 / n2 if n2 > 0.0 else 0.0
    si = -s * inv
    for k in range(d):
        sp[k] = si * p[k]  # e (the cone's right-edge direction), in sp for now
    sp[0] -= r * inv * p[1]
    sp[1] += r * inv * p[0]
    ww = 0.0
    ee = 0.0
    for k in range(d):
        ww += (v[k] + a * sp[k]) * (v[k] + a * sp[k])
        ee += (a * sp[k]) * (a * sp[k])
    nw = math.sqrt(ww + d2)
    ne = math.sqrt(ee + d2)
    psi0 = nw - ne
    py = 0.0
    ey = 0.0
    for k in range(d):
        sv[k] = (v[k] + a * sp[k]) / nw  # u_1, in sv for now
        yk = sv[k] - (a * sp[k]) / ne
        py += p[k] * yk
        ey += sp[k] * yk
    kk = 2.0 * (ds * py + ey)
    x = (t - eps) / (consts[_BLEND] * eps)
    x = 0.0 if x < 0.0 else (1.0 if x > 1.0 else x)
    lam = x * x * (3.0 - 2.0 * x)
    dlam = 6.0 * x * (1.0 - x) / (consts[_BLEND] * eps)
    far = t - eps
    cp = (1.0 - lam) * a * inv
    cu = lam + (far - psi0) * dlam
    y0 = sv[0] - (a * sp[0]) / ne
    y1 = sv[1] - (a * sp[1]) / ne
    for k in range(d):
        yk = sv[k] - (a * sp[k]) / ne
        gk = -s * yk
        if k == 0:
            gk += r * y1
        elif k == 1:
            gk -= r * y0
        sp[k] = cp * (gk - kk * p[k])
        nk = v[k] / t if lam > 0.0 else 0.0
        sv[k] = (1.0 - lam) * sv[k] + cu * nk
    return psi0 + lam * (far - psi0)


@njit(**_INL)
def horizon(barrier_param, r, consts):
    """``tau`` (s) of :meth:`c3bf.barriers.horizon.HorizonC3BF.horizon`: ``barrier_param`` if > 0, else
    ``max(TAU_MIN, TAU_FACTOR r / v_max)`` with ``v_max = -barrier_param``."""
    if barrier_param > 0.0:
        return barrier_param
    return max(consts[_TAU_MIN], consts[_TAU_FACTOR] * r / -barrier_param)


@njit(**_INL)
def horizon_terms(barrier_param, r, consts, pv, vv, speed, s, kp, kv):
    """Beyond-horizon term of ``c3bf-horizon``: ``(active, k, yp, yv, tau)`` (``yp, yv``: ``y+``'s gradient factors).

    ``w = -<p, v> - tau |v|^2``; where ``w > 0`` the barrier adds ``w k`` with ``k = w / D``,
    ``D = y+ - <p, v> + eps r`` (:mod:`c3bf.barriers.horizon`).
    """
    tau = horizon(barrier_param, r, consts)
    w = -pv - tau * vv
    if not w > 0.0:
        return False, 0.0, 0.0, 0.0, tau
    y = speed * s
    if y > 0.0:
        yp, yv = kp, kv
    else:
        y, yp, yv = 0.0, 0.0, 0.0
    return True, w / (y - pv + consts[_SEPS] * r), yp, yv, tau


@njit(**_INL)
def barrier(barrier_kind, barrier_param, p0, p1, v0, v1, r, ax0, ax1, consts):
    """``(h, hp0, hp1, hv0, hv1, flags)`` of one (robot, obstacle) pair, as the barrier's ``value_and_grad``.

    ``p = c - p_v``, ``v`` relative velocity, ``r`` enclosing radius, ``ax`` semi-axes (ellipse);
    C3BF ``h = <p, v> + |v| s`` with ``s = sqrt(|p|^2 - r^2)`` (notes section 1).
    """
    if barrier_kind == ELLIPSE:
        z0 = p0 / ax0
        z1 = p1 / ax1
        h = (z0 * z0 + z1 * z1) - 1.0
        return h, 2.0 * z0 / ax0, 2.0 * z1 / ax1, 0.0, 0.0, 2 if h <= 0.0 else 0
    pp = p0 * p0 + p1 * p1
    vv = v0 * v0 + v1 * v1
    pv = p0 * v0 + p1 * v1
    q = pp - r * r
    s, ds, flags = cone_terms(q, vv, r, consts)
    if barrier_kind == C3BF or barrier_kind == HORIZON:
        speed, sp0, sp1, sv0, sv1 = speed_term(p0, p1, v0, v1, r, s, ds, consts)
        kp = 2.0 * speed * ds
        yp0, yp1, yv0, yv1 = kp * p0 + s * sp0, kp * p1 + s * sp1, s * sv0, s * sv1  # dy/dp, dy/dv, y = psi s
        h, hp0, hp1, hv0, hv1 = pv + speed * s, v0 + yp0, v1 + yp1, p0 + yv0, p1 + yv1
        if barrier_kind == HORIZON:  # closest approach beyond the horizon: + w^2 / D (barriers/horizon.py)
            act, k, yp, yv, tau = horizon_terms(barrier_param, r, consts, pv, vv, speed, s, 1.0, 1.0)
            if act:  # yp = yv = 1 outside the obstacle, 0 inside (y+ = 0)
                h += (-pv - tau * vv) * k
                hp0 += k * (-2.0 * v0 - k * (yp * yp0 - v0))
                hp1 += k * (-2.0 * v1 - k * (yp * yp1 - v1))
                hv0 += k * (-2.0 * p0 - (4.0 * tau) * v0 - k * (yv * yv0 - p0))
                hv1 += k * (-2.0 * p1 - (4.0 * tau) * v1 - k * (yv * yv1 - p1))
        return h, hp0, hp1, hv0, hv1, flags
    if barrier_kind == HOCBF:  # h = psi_1
        k2 = 2.0 * barrier_param
        return (2.0 * pv + barrier_param * (pp - r * r), 2.0 * v0 + k2 * p0, 2.0 * v1 + k2 * p1, 2.0 * p0, 2.0 * p1,
                flags & ~1)
    kp = 2.0 * barrier_param * ds  # HO_SQRT
    return pv + barrier_param * s, v0 + kp * p0, v1 + kp * p1, p0, p1, flags & ~1


@njit(**_INL)
def _lhs(G, k, c0, c1, frel):
    """``G_k c + FEAS_REL (|G_k0| |c0| + |G_k1| |c1|)``: the left side of the enumeration's feasibility test."""
    lhs = G[k, 0] * c0 + G[k, 1] * c1
    lhs += frel * (abs(G[k, 0]) * abs(c0) + abs(G[k, 1]) * abs(c1))
    return lhs


@njit(**_INL)
def _violated(G, gl, K, k, c0, c1, frel):
    """Row ``k`` violated at ``(c0, c1)``; ``gl = g - FEAS_REL (1 + |g|)`` (as ``enumeration._Rows.violated``)."""
    return _lhs(G, k, c0, c1, frel) < gl[k]


@njit(**_INL)
def _any_violated(G, gl, K, c0, c1, frel):
    for k in range(K):
        if _violated(G, gl, K, k, c0, c1, frel):
            return True
    return False


@njit(**_INL)
def _best_candidate(cs, n, rowmax, G, gl, K, frel):
    """Index of the cheapest feasible candidate among the valid ones of largest cost (ties 1e-9), or -1.

    ``cs[m] = (u0, u1, cost, valid)``; as in :func:`c3bf.qp.enumeration._take_best`.
    """
    thr = rowmax * (1.0 - 1e-9)
    best = -1
    bcost = np.inf
    for m in range(n):
        if cs[m, 3] > 0.0 and cs[m, 2] >= thr:
            if not _any_violated(G, gl, K, cs[m, 0], cs[m, 1], frel) and cs[m, 2] < bcost:
                best = m
                bcost = cs[m, 2]
    return best


#: iteration bound of the planar dual active-set method (each iteration adds one row; a row ends in 1-4)
GI_MAX_ITER = 8
#: how a row of :func:`solve_two_input_gi` ended: u_ref feasible, a stage-2 candidate, the dual
#: active-set method's verified pair, its infeasibility certificate, and the ways it hands the row to the
#: enumeration's stage 3 (no valid stage-2 start, ends with one active row, iteration cap, a dependent or
#: degenerate step, a Farkas vector without margin, a pair failing the verification)
(OUT_REF, OUT_ONE, OUT_PAIR, OUT_CERTIFIED, OUT_NO_START, OUT_SINGLE, OUT_CAP, OUT_DEGENERATE, OUT_NO_MARGIN,
 OUT_UNVERIFIED, OUT_K1) = range(11)


@njit(**_INL)
def _vertex(G, g, fixc, fixv, ci, cj, r0, r1, W00, W01, W10, W11, mtol, dtol):
    """The enumeration's stage-3 candidate of the pair ``(ci, cj)``: ``G_{ci} x = g_{ci}``, ``G_{cj} x = g_{cj}``.

    Returns ``(x0, x1, cost, good, usable, lam_i, lam_j, lscale)``: the vertex by Cramer's rule
    ``x = [g_i C_1 - g_j A_1, A_0 g_j - C_0 g_i] / det`` (``A = G_{ci}``, ``C = G_{cj}``), box rows'
    coordinates put on their bound (``cj``'s after ``ci``'s, as ``enumeration._fix``), the multipliers of
    ``2 W (x - u_ref) = lam_i A + lam_j C``, ``good`` = ``|det| > DET_TOL |A| |C|`` and both multipliers
    ``>= -lscale``, and the cost ``(x - u_ref)^T W (x - u_ref)``: the same floating point operations as
    :func:`c3bf.qp.enumeration.solve_two_input`.  Swapping ``ci`` and ``cj`` gives the same ``x``, cost
    and validity bit for bit (``det`` and both numerators change sign exactly; two box rows fixing the same
    coordinate are parallel, never usable).
    """
    A0, A1 = G[ci, 0], G[ci, 1]
    C0, C1 = G[cj, 0], G[cj, 1]
    det = A0 * C1 - A1 * C0
    nrm = math.sqrt((A0 * A0 + A1 * A1) * (C0 * C0 + C1 * C1))
    usable = abs(det) > dtol * nrm
    sdet = det if usable else 1.0
    gi, gj = g[ci], g[cj]
    x0 = (gi * C1 - gj * A1) / sdet
    x1 = (A0 * gj - C0 * gi) / sdet
    fci = fixc[ci]
    fcj = fixc[cj]
    x0 = fixv[ci] if fci == 0 else x0
    x1 = fixv[ci] if fci == 1 else x1
    x0 = fixv[cj] if fcj == 0 else x0
    x1 = fixv[cj] if fcj == 1 else x1
    e0, e1 = x0 - r0, x1 - r1
    q0 = 2.0 * (W00 * e0 + W01 * e1)
    q1 = 2.0 * (W10 * e0 + W11 * e1)
    lam_i = (q0 * C1 - q1 * C0) / sdet
    lam_j = (A0 * q1 - A1 * q0) / sdet
    sn = math.sqrt(nrm)
    lscale = mtol * (1.0 + (abs(q0) + abs(q1)) / (1e-300 if 1e-300 > sn else sn))  # max(sn, 1e-300)
    good = usable & (lam_i >= -lscale) & (lam_j >= -lscale)
    cost = e0 * (W00 * e0 + W01 * e1) + e1 * (W10 * e0 + W11 * e1)
    return x0, x1, cost, good, usable, lam_i, lam_j, lscale


@njit(**_INL)
def solve_two_input_row(r0, r1, G, g, K, fixc, fixv, Winv, W, consts, gl, vi, cs, viol1, xs, pij):
    """One row of :func:`c3bf.qp.enumeration.solve_two_input`: ``(u0, u1, ok)``.

    The same answer as the enumeration, bit for bit: stages 1-2 are its own; a row that reaches its
    stage 3 is first solved by the dual active-set method of :func:`solve_two_input_gi`, whose answer is
    the enumeration's own candidate for the active pair it ends at (or its proof that no candidate passes),
    and otherwise by the enumeration's stage 3.  Scratch: ``gl`` (K,), ``vi`` (K,) int, ``cs`` (K, 4),
    ``viol1`` (K, K) bool, ``xs`` (K * K, 4), ``pij`` (K * K, 2) int.
    """
    u0, u1, ok, _out, _nit, _ndrop = solve_two_input_gi(r0, r1, G, g, K, fixc, fixv, Winv, W, consts, gl, vi, cs,
                                                        viol1, xs, pij, GI_MAX_ITER)
    return u0, u1, ok


@njit(**_INL)
def solve_two_input_gi(r0, r1, G, g, K, fixc, fixv, Winv, W, consts, gl, vi, cs, viol1, xs, pij, max_iter):
    """:func:`solve_two_input_row` with its diagnostics: ``(u0, u1, ok, outcome, iterations, drops)``.

    Stage 1 (``u_ref`` feasible) and stage 2 (one active row ``j`` violated at ``u_ref``,
    ``u = u_ref + t_j W^{-1} G_j``, ``t_j = (g_j - G_j u_ref) / (G_j W^{-1} G_j) >= 0``) are the
    enumeration's.  Where stage 2 finds no feasible candidate, :func:`_dual_active_set` (at most
    ``max_iter`` added rows) either ends at an active pair whose enumeration candidate it verifies
    (``OUT_PAIR``), or proves with margin that no candidate passes every row (``OUT_CERTIFIED``,
    ``ok = False``); any other outcome runs the enumeration's stage 3 (every pair ``(i, j)``, ``i``
    violated at ``u_ref`` and ``j`` violated at ``i``'s stage-2 candidate), the reference and fallback.
    ``outcome`` is one of the ``OUT_*`` codes; ``iterations`` and ``drops`` count the dual method's added
    and dropped rows.
    """
    frel = consts[_FREL]
    for k in range(K):
        gl[k] = g[k] - frel * (1.0 + abs(g[k]))
    nv = 0
    for k in range(K):  # 1. u_ref (the violated rows listed without a branch)
        vi[nv] = k
        nv += _violated(G, gl, K, k, r0, r1, frel)
    if nv == 0:
        return r0, r1, True, OUT_REF, 0, 0
    w00, w01, w10, w11 = Winv[0, 0], Winv[0, 1], Winv[1, 0], Winv[1, 1]
    W00, W01, W10, W11 = W[0, 0], W[0, 1], W[1, 0], W[1, 1]
    rowmax = -np.inf
    start = -1
    for m in range(nv):  # 2. one active constraint (violated at u_ref)
        j = vi[m]
        a0, a1 = G[j, 0], G[j, 1]
        d0 = w00 * a0 + w01 * a1
        d1 = w10 * a0 + w11 * a1
        den = a0 * d0 + a1 * d1
        t = (g[j] - (a0 * r0 + a1 * r1)) / den
        good = den > 0 and math.isfinite(t) and t >= 0
        if not good:
            t = 0.0
        c0 = r0 + t * d0
        c1 = r1 + t * d1
        if fixc[j] == 0:
            c0 = fixv[j]
        elif fixc[j] == 1:
            c1 = fixv[j]
        cost = t * t * den if good else -np.inf
        cs[m, 0] = c0
        cs[m, 1] = c1
        cs[m, 2] = cost
        cs[m, 3] = 1.0 if good else 0.0
        if cost > rowmax:
            rowmax = cost
            start = m
    best = _best_candidate(cs, nv, rowmax, G, gl, K, frel)
    if best >= 0:
        return cs[best, 0], cs[best, 1], True, OUT_ONE, 0, 0
    if K < 2:
        return r0, r1, False, OUT_K1, 0, 0
    mtol, dtol = consts[_MTOL], consts[_DTOL]
    out, nit, ndrop = OUT_NO_START, 0, 0
    if start >= 0:
        out, x0, x1, nit, ndrop = _dual_active_set(r0, r1, G, g, gl, K, fixc, fixv, Winv, W, frel, mtol, dtol, vi,
                                                   cs, nv, start, pij, xs, max_iter)
        if out == OUT_PAIR:
            return x0, x1, True, out, nit, ndrop
        if out == OUT_CERTIFIED:
            return r0, r1, False, out, nit, ndrop
    for m in range(nv):  # 3. two active constraints
        if cs[m, 3] > 0.0:
            c0, c1 = cs[m, 0], cs[m, 1]
            for k in range(K):
                viol1[m, k] = _violated(G, gl, K, k, c0, c1, frel)
        else:
            for k in range(K):
                viol1[m, k] = True
        viol1[m, vi[m]] = False
    # the enumeration's pairs in its order (cj, then the violated row), listed without a branch: the
    # vertex loop below then has no data-dependent branch either (the test of each pair was mispredicted
    # about half the time, and the vertices' long division chains could not overlap)
    npair = 0
    for cj in range(K):
        for m in range(nv):
            pij[npair, 0] = vi[m]
            pij[npair, 1] = cj
            npair += viol1[m, cj]
    for n in range(npair):
        x0, x1, cost, good, _u, _li, _lj, _ls = _vertex(G, g, fixc, fixv, pij[n, 0], pij[n, 1], r0, r1,
                                                        W00, W01, W10, W11, mtol, dtol)
        xs[n, 0] = x0
        xs[n, 1] = x1
        xs[n, 2] = cost if good else -np.inf
        xs[n, 3] = 1.0 if good else 0.0
    rowmax = -np.inf
    for n in range(npair):
        c = xs[n, 2]
        rowmax = c if c > rowmax else rowmax
    best = _best_candidate(xs, npair, rowmax, G, gl, K, frel)
    if best >= 0:
        return xs[best, 0], xs[best, 1], True, out, nit, ndrop
    return r0, r1, False, out, nit, ndrop


@njit(**_INL)
def _single_ok(G, gl, K, frel, cs, rowpos, k, p, q):
    """Row ``k``'s stage-2 candidate exists (``k`` violated at ``u_ref``, ``t_k >= 0``) and meets rows ``p``, ``q``."""
    m = rowpos[k, 0]
    if m < 0 or cs[m, 3] <= 0.0:
        return False
    c0, c1 = cs[m, 0], cs[m, 1]
    return not (_violated(G, gl, K, p, c0, c1, frel) or (q >= 0 and _violated(G, gl, K, q, c0, c1, frel)))


@njit(**_INL)
def _in_enumeration(G, gl, K, frel, cs, rowpos, i, j):
    """The pair ``(i, j)`` is one the enumeration's stage 3 computes: ``i`` violated at ``u_ref`` and ``j``
    violated at ``i``'s stage-2 candidate (or that candidate invalid)."""
    m = rowpos[i, 0]
    if m < 0:
        return False
    return cs[m, 3] <= 0.0 or _violated(G, gl, K, j, cs[m, 0], cs[m, 1], frel)


@njit(**_INL)
def _box_bound(G, gl, fixc, K, frel, d):
    """``C_d``: a bound on ``|c_d|`` of every ``c`` passing the enumeration's test on the box rows of coordinate ``d``.

    A box row ``a c_d >= g`` passes only where ``|c_d| <= max(0, -gl / (|a| (1 - f)))`` on its side (``c_d < 0``
    for a lower row, ``a > 0``; ``c_d > 0`` for an upper row), ``gl = g - f (1 + |g|)``, ``f = FEAS_REL``;
    ``inf`` without a row on each side.
    """
    lo = np.inf
    hi = np.inf
    for k in range(K):
        if fixc[k] == d and G[k, 1 - d] == 0.0 and G[k, d] != 0.0:
            m = max(0.0, -gl[k] / (abs(G[k, d]) * (1.0 - frel)))
            if G[k, d] > 0.0:
                lo = min(lo, m)
            else:
                hi = min(hi, m)
    return max(lo, hi) * (1.0 + 1e-9)


@njit(**_INL)
def _farkas_margin(G, g, gl, fixc, K, frel, k1, y1, k2, y2, k3, y3):
    """A Farkas vector ``y >= 0`` on rows ``k1, k2, k3`` proves, with margin, that no input passes every row.

    Any ``c`` that passes the enumeration's test on every row, ``G_k c + f (|G_k0| |c_0| + |G_k1| |c_1|)
    >= g_k - f (1 + |g_k|)`` (``f = FEAS_REL``), passes the box rows, so ``|c_d| <= C_d``
    (:func:`_box_bound`).  Summing ``y_k`` times the test,
    ``e.c + f sum_k y_k |G_k|.|c| >= s - f sum_k y_k (1 + |g_k|)`` with ``e = y^T G``, ``s = y^T g``; so no
    such ``c`` exists when ``s > tol = f sum_k y_k (1 + |g_k| + |G_k0| C_0 + |G_k1| C_1) + |e_0| C_0 +
    |e_1| C_1``.  Required here: ``s > 2 tol`` (the factor absorbs the rounding of the tests and of these
    sums, relative ``1e-15``, against ``f = 1e-10``).  ``False`` without a finite box in each coordinate.
    """
    cb0 = _box_bound(G, gl, fixc, K, frel, 0)
    cb1 = _box_bound(G, gl, fixc, K, frel, 1)
    if not (math.isfinite(cb0) and math.isfinite(cb1)):
        return False
    e0 = y1 * G[k1, 0] + y2 * G[k2, 0] + y3 * G[k3, 0]
    e1 = y1 * G[k1, 1] + y2 * G[k2, 1] + y3 * G[k3, 1]
    s = y1 * g[k1] + y2 * g[k2] + y3 * g[k3]
    tol = abs(e0) * cb0 + abs(e1) * cb1
    tol += frel * (y1 * (1.0 + abs(g[k1]) + abs(G[k1, 0]) * cb0 + abs(G[k1, 1]) * cb1)
                   + y2 * (1.0 + abs(g[k2]) + abs(G[k2, 0]) * cb0 + abs(G[k2, 1]) * cb1)
                   + y3 * (1.0 + abs(g[k3]) + abs(G[k3, 0]) * cb0 + abs(G[k3, 1]) * cb1))
    return s > 2.0 * tol


@njit(**_INL)
def _dependent_y(G, p, k):
    """``y_p >= 0`` with ``y_p G_p + G_k`` smallest (``G_k`` against ``G_p``; 0 unless they point apart)."""
    pp = G[p, 0] * G[p, 0] + G[p, 1] * G[p, 1]
    y = -(G[p, 0] * G[k, 0] + G[p, 1] * G[k, 1]) / pp
    return y if y > 0.0 else 0.0  # NaN (a zero row p) -> 0


@njit(**_INL)
def _pair_guard(G, g, Winv, K, frel, p, q, x0, x1, lp, lq):
    """No other pair's vertex can beat the verified vertex ``x*`` of ``(p, q)`` within the tolerances.

    A candidate ``c`` cheaper than ``x*`` that passes rows ``p`` and ``q`` within ``eps_p``, ``eps_q``
    (the feasibility tolerance, plus ``x*``'s own residual on them) has, from ``f(c) - f(x*) =
    lam_p G_p (c - x*) + lam_q G_q (c - x*) + |c - x*|_W^2``, ``|c - x*|_W^2 <= D^2 = lam_p eps_p +
    lam_q eps_q``; a vertex with a row ``k`` outside ``{p, q}`` active then has ``G_k x* - g_k <=
    |G_k|_{W^{-1}} D`` (plus its own residual, allowed ``1e-9 (1 + |g_k| + |G_k| |x*|)``).  True when every
    other row is slacker than that at ``x*`` (a third row through the vertex, a duplicate of an active row:
    False, and the enumeration decides).
    """
    ep = 2.0 * frel * (1.0 + abs(g[p]) + abs(G[p, 0]) * abs(x0) + abs(G[p, 1]) * abs(x1)) \
        + abs(G[p, 0] * x0 + G[p, 1] * x1 - g[p])
    eq = 2.0 * frel * (1.0 + abs(g[q]) + abs(G[q, 0]) * abs(x0) + abs(G[q, 1]) * abs(x1)) \
        + abs(G[q, 0] * x0 + G[q, 1] * x1 - g[q])
    d2 = max(lp, 0.0) * ep + max(lq, 0.0) * eq
    w00, w01, w10, w11 = Winv[0, 0], Winv[0, 1], Winv[1, 0], Winv[1, 1]
    for k in range(K):
        if k == p or k == q:
            continue
        a0, a1 = G[k, 0], G[k, 1]
        sl = (a0 * x0 + a1 * x1 - g[k]) - 1e-9 * (1.0 + abs(g[k]) + abs(a0) * abs(x0) + abs(a1) * abs(x1))
        nk2 = a0 * (w00 * a0 + w01 * a1) + a1 * (w10 * a0 + w11 * a1)
        if not (sl > 0.0 and sl * sl > 4.0 * d2 * nk2):
            return False
    return True


@njit(**_INL)
def _dual_active_set(r0, r1, G, g, gl, K, fixc, fixv, Winv, W, frel, mtol, dtol, vi, cs, nv, start, rowpos,
                     inv, max_iter):
    """Two-variable dual active-set method (Goldfarb-Idnani in the ``W`` metric) on a row past stage 2.

    Solves ``min (u - u_ref)^T W (u - u_ref)`` s.t. ``G u >= g`` from the dual feasible point
    ``c_p``, the stage-2 candidate of largest cost (row ``p`` active, multiplier ``2 t_p >= 0``): each
    iteration adds the most violated row ``k`` (largest ``(gl_k - lhs_k) / (|G_k0| + |G_k1|)`` under the
    enumeration's test) and moves to the optimum of the rows ``A + {k}`` (``|A| <= 2``), which has ``k``
    active: one of ``{k}`` (``c_k``), ``{k, p}`` for ``p`` in ``A`` (the enumeration's vertex, valid
    multipliers, meeting the other row of ``A``), the valid one of largest cost; rows of ``A`` left out are
    dropped.  The cost rises strictly at every step, so no active set repeats.  Where none exists the rows
    ``A + {k}`` have no common point and their Farkas vector (``y_k = 1``, ``y_A`` from ``y_A^T G_A =
    -G_k``) is checked by :func:`_farkas_margin`.

    Returns ``(outcome, x0, x1, iterations, drops)``: ``OUT_PAIR`` when it ends (no row violated) at a
    pair ``(i, j)`` whose enumeration candidate (:func:`_vertex`, the same bits) is valid, feasible under
    the enumeration's test, one that the enumeration's stage 3 computes (:func:`_in_enumeration`), and
    clear of every other row (:func:`_pair_guard`); in exact arithmetic that vertex is the unique optimum,
    so the enumeration picks it too.  ``OUT_CERTIFIED``: no input passes every row, as the enumeration
    would find.  Otherwise ``OUT_SINGLE`` (ends at one active row, which stage 2 rejected: a tolerance
    disagreement), ``OUT_CAP``, ``OUT_DEGENERATE`` (an active row violated, a step exact arithmetic
    excludes), ``OUT_NO_MARGIN``, ``OUT_UNVERIFIED``; the caller then runs the enumeration's stage 3.
    Scratch: ``rowpos[k, 0]``, the stage-2 index of each row (-1 where not violated at u_ref), and
    ``inv[k, 0] = 1 / (|G_k0| + |G_k1|)``.
    """
    W00, W01, W10, W11 = W[0, 0], W[0, 1], W[1, 0], W[1, 1]
    for k in range(K):
        rowpos[k, 0] = -1
    for m in range(nv):
        rowpos[vi[m], 0] = m
    p = vi[start]
    q = -1
    x0, x1 = cs[start, 0], cs[start, 1]
    lp, lq = 0.0, 0.0
    ndrop = 0
    for k in range(K):
        inv[k, 0] = 1.0 / (abs(G[k, 0]) + abs(G[k, 1]))  # inf for a zero row: the most violated
    for it in range(max_iter + 1):
        kbest = -1
        sbest = 0.0
        bad = False
        for k in range(K):  # the most violated row at x (scaled), under the enumeration's test, without a branch
            v = gl[k] - _lhs(G, k, x0, x1, frel)  # > 0 exactly where the test finds row k violated
            act = (k == p) | (k == q)
            viol = v > 0.0
            sc = v * inv[k, 0]
            take = (sc > sbest) & (not act)
            bad |= viol & (act | (not sc > 0.0))  # an active row violated (or a score lost to underflow)
            kbest = k if take else kbest
            sbest = sc if take else sbest
        if bad:
            return OUT_DEGENERATE, x0, x1, it, ndrop
        if kbest < 0:  # x meets every row
            if q < 0:
                return OUT_SINGLE, x0, x1, it, ndrop
            if not (_in_enumeration(G, gl, K, frel, cs, rowpos, p, q)
                    or _in_enumeration(G, gl, K, frel, cs, rowpos, q, p)):
                return OUT_UNVERIFIED, x0, x1, it, ndrop
            if not _pair_guard(G, g, Winv, K, frel, p, q, x0, x1, lp, lq):
                return OUT_UNVERIFIED, x0, x1, it, ndrop
            return OUT_PAIR, x0, x1, it, ndrop
        if it == max_iter:
            return OUT_CAP, x0, x1, it, ndrop
        k = kbest
        # candidates of A + {k}: the vertices (p, k), (q, k) and k's stage-2 point
        bcost = -np.inf
        nx0, nx1, nlp, nlq, np_, nq = 0.0, 0.0, 0.0, 0.0, -1, -1
        v0, v1, cost, good, _us, li, lk, _ls = _vertex(G, g, fixc, fixv, p, k, r0, r1, W00, W01, W10, W11, mtol, dtol)
        if good and not (q >= 0 and _violated(G, gl, K, q, v0, v1, frel)) and cost > bcost:
            bcost, nx0, nx1, nlp, nlq, np_, nq = cost, v0, v1, li, lk, p, k
        if q >= 0:
            v0, v1, cost, good, _us, li, lk, _ls = _vertex(G, g, fixc, fixv, q, k, r0, r1, W00, W01, W10, W11, mtol,
                                                          dtol)
            if good and not _violated(G, gl, K, p, v0, v1, frel) and cost > bcost:
                bcost, nx0, nx1, nlp, nlq, np_, nq = cost, v0, v1, li, lk, q, k
        if _single_ok(G, gl, K, frel, cs, rowpos, k, p, q):
            m = rowpos[k, 0]
            if cs[m, 2] > bcost:
                bcost, nx0, nx1, nlp, nlq, np_, nq = cs[m, 2], cs[m, 0], cs[m, 1], 0.0, 0.0, k, -1
        if np_ < 0:  # A + {k} has no common point: its Farkas vector, y_k = 1
            if q < 0:
                ok = _farkas_margin(G, g, gl, fixc, K, frel, p, _dependent_y(G, p, k), k, 1.0, k, 0.0)
            else:
                det = G[p, 0] * G[q, 1] - G[p, 1] * G[q, 0]
                yp = (G[k, 1] * G[q, 0] - G[k, 0] * G[q, 1]) / det
                yq = (G[k, 0] * G[p, 1] - G[p, 0] * G[k, 1]) / det
                yp = yp if yp > 0.0 else 0.0  # any y >= 0 is a valid test (its residual counts in the margin)
                yq = yq if yq > 0.0 else 0.0
                ok = _farkas_margin(G, g, gl, fixc, K, frel, p, yp, q, yq, k, 1.0)
            return (OUT_CERTIFIED if ok else OUT_NO_MARGIN), x0, x1, it + 1, ndrop
        ndrop += (p != np_ and p != nq) + (q >= 0 and q != np_ and q != nq)
        p, q, x0, x1, lp, lq = np_, nq, nx0, nx1, nlp, nlq
    return OUT_CAP, x0, x1, max_iter, ndrop


@njit(**_JIT)
def filter_rows(start, stop, model_kind, model_param, barrier_kind, barrier_param, gamma, X, U, C, V, R, Ax, M, rr,
                mg, boxG, boxg, box_fixed_coord, box_fixed_value,
                Winv, W, lo, hi, wdiag, relaxed, compiled_fallback, consts, h, Lf, Lg, b, flags, rad, u, code, residual,
                active, slack, modified, has_axes, has_mask):
    """Lie derivatives, QP and diagnostics of rows ``start..stop-1`` (writes every output array there).

    Per present pair ``j``: ``L_f h_j = <dh/dp, v> - <dh/dv, a_0>``, ``L_g h_j = -dh/dp^T B_p - dh/dv^T B_v``
    (denoised), ``b_j = -(L_f h_j + gamma h_j)``; the QP ``min (u - u_ref)^T W (u - u_ref)`` s.t.
    ``L_g h_j u >= b_j`` and the box, by :func:`solve_two_input_row`.

    Without ``has_axes`` the semi-axes are the radii (``Ax`` is not read); without ``has_mask`` every
    obstacle is present (``M`` is not read).  A masked pair is not read: it reports ``h = inf``,
    ``L_f h = L_g h = 0``, ``b = -inf``, flags 0, ``r = 0``, and the QP is built from the present
    pairs only, in their order (so the row is solved exactly as the row without the masked pairs).
    An infeasible row (no candidate of the enumeration) takes, as the single filter: with one present
    obstacle and ``wdiag`` the closed form's fallback (the box point maximising ``a.u``); else, with
    ``compiled_fallback``, the exact least-violating input of :func:`c3bf._numba.qp.least_violation_into`
    (``fallback="exact"``, here in the loop); else the caller's least-violation QP.
    With ``relaxed`` (``slack_penalty`` set, ``consts[_RHO]``) a row with a present obstacle is
    solved as the slack QP (:func:`solve_relaxed_into`).  ``code``: OPTIMAL, INFEASIBLE, ERROR, or
    NEEDS_CALLER_QP: the caller solves the row (least violation, or the slack QP where the compiled
    one failed), then :func:`finish_rows`.

    The obstacle data is checked here (what :func:`check_obstacles` checks: present centres and
    velocities finite, radii and axes finite and > 0): returns the number of present entries failing it
    (0 for valid data; a row with such an entry is refused, status ERROR, and the caller raises).

    The QP's rows ``G u >= gg`` live in a scratch the solvers only read: the present pairs' rows first
    (scaled by :func:`scale_row`), then the box rows with their fixed coordinates, which are written only
    when the number of present pairs changes from the previous row (every row without a mask).
    """
    N = C.shape[1]
    kb = boxg.shape[0]
    K = max(N + kb, 1)
    # every array borrowed (_borrow): no atomic reference counting in the row loop
    X, U, C, V, R, Ax, M, boxG, boxg = _borrow(X), _borrow(U), _borrow(C), _borrow(V), _borrow(R), _borrow(Ax), \
        _borrow(M), _borrow(boxG), _borrow(boxg)
    box_fixed_coord, box_fixed_value, Winv, W, lo, hi = _borrow(box_fixed_coord), _borrow(box_fixed_value), \
        _borrow(Winv), _borrow(W), _borrow(lo), _borrow(hi)
    consts, h, Lf, Lg, b, flags, rad, u, code = _borrow(consts), _borrow(h), _borrow(Lf), _borrow(Lg), _borrow(b), \
        _borrow(flags), _borrow(rad), _borrow(u), _borrow(code)
    residual, active, slack, modified = _borrow(residual), _borrow(active), _borrow(slack), _borrow(modified)
    fbuf = np.empty(2 * K + K + 4 * K + 4 * K * K + K + 2 + 2 + K)  # the float scratch, carved below
    ibuf = np.empty(2 * K + 2 * K * K, dtype=np.int64)
    bbuf = np.empty(K * K, dtype=np.bool_)
    fb, ib = _borrow(fbuf), _borrow(ibuf)
    G = fb[0:2 * K].reshape((K, 2))
    o = 2 * K
    gg = fb[o:o + K]
    o += K
    cs = fb[o:o + 4 * K].reshape((K, 4))
    o += 4 * K
    xs = fb[o:o + 4 * K * K].reshape((K * K, 4))
    o += 4 * K * K
    fixv = fb[o:o + K]
    o += K
    ur_vec = fb[o:o + 2]
    lv_u = fb[o + 2:o + 4]
    gl = fb[o + 4:o + 4 + K]
    vi = ib[0:K]
    fixc = ib[K:2 * K]
    pij = ib[2 * K:2 * K + 2 * K * K].reshape((K * K, 2))
    viol1 = _borrow(bbuf).reshape((K, K))
    lv_f, lv_i = compiled_qp.lv_workspace(2, max(N, 1))
    lvf, lvi = _borrow(lv_f), _borrow(lv_i)
    noin = consts[_NOIN]
    ftol = consts[_FTOL]
    lo0, lo1, hi0, hi1 = lo[0], lo[1], hi[0], hi[1]
    layout = -1  # present pairs of the row whose box rows are in G, gg, fixc, fixv
    n_bad = 0
    for i in range(start, stop):
        ia = i if has_axes else 0
        im = i if has_mask else 0
        ur0 = U[i, 0]
        ur1 = U[i, 1]
        px, py, wx, wy, a0x, a0y, b00, b01, b10, b11, c00, c01, c10, c11, has_bp = point(model_kind, model_param, X[i])
        k = 0  # present pairs so far (rows of the QP)
        unusable = False
        for j in range(N):
            if has_mask and not M[im, j]:
                h[i, j] = np.inf
                Lf[i, j] = 0.0
                Lg[i, j, 0] = 0.0
                Lg[i, j, 1] = 0.0
                b[i, j] = -np.inf
                flags[i, j] = 0
                rad[i, j] = 0.0
                continue
            rj = R[i, j]
            p0 = C[i, j, 0] - px
            p1 = C[i, j, 1] - py
            v0 = V[i, j, 0] - wx
            v1 = V[i, j, 1] - wy
            r = rj + rr + mg
            if has_axes:
                ax0 = Ax[ia, j, 0]
                ax1 = Ax[ia, j, 1]
                if not (0.0 < ax0 < np.inf and 0.0 < ax1 < np.inf):
                    n_bad += 1
                    unusable = True
                e0 = ax0 + rr + mg
                e1 = ax1 + rr + mg
            else:
                e0 = r
                e1 = r
            if not rj > 0.0:  # a radius <= 0 or NaN (an infinite one fails the magnitude test below)
                n_bad += 1
                unusable = True
            hh, hp0, hp1, hv0, hv1, fl = barrier(barrier_kind, barrier_param, p0, p1, v0, v1, r, e0, e1, consts)
            lf = (hp0 * v0 + hp1 * v1) - (hv0 * a0x + hv1 * a0y)
            g0 = -(hv0 * b00 + hv1 * b10)
            g1 = -(hv0 * b01 + hv1 * b11)
            if has_bp:
                g0 = g0 - (hp0 * c00 + hp1 * c10)
                g1 = g1 - (hp0 * c01 + hp1 * c11)
            scale = (abs(hp0) + abs(hp1)) + (abs(hv0) + abs(hv1)) + 1e-300
            gm = max(abs(g0), abs(g1))
            if gm <= noin * scale:
                fl |= 8
            if abs(g0) <= LG_NOISE_REL * gm:  # rounding noise carries no constraint (filter.info.prepare_terms)
                g0 = 0.0
            if abs(g1) <= LG_NOISE_REL * gm:
                g1 = 0.0
            bj = -(lf + gamma * hh)
            big = max(abs(p0), abs(p1), abs(v0), abs(v1), abs(r)) > MAGNITUDE_MAX
            if big or not math.isfinite(hh + lf + g0 + g1 + bj):  # one test of five (a finite sum: all finite)
                if big or not (math.isfinite(hh) and math.isfinite(lf) and math.isfinite(g0) and math.isfinite(g1)
                               and math.isfinite(bj)):
                    unusable = True
                    if not (math.isfinite(C[i, j, 0]) and math.isfinite(C[i, j, 1]) and math.isfinite(V[i, j, 0])
                            and math.isfinite(V[i, j, 1]) and math.isfinite(rj)):
                        n_bad += 1
            h[i, j] = hh
            Lf[i, j] = lf
            Lg[i, j, 0] = g0
            Lg[i, j, 1] = g1
            b[i, j] = bj
            flags[i, j] = fl
            rad[i, j] = r
            G[k, 0] = g0
            G[k, 1] = g1
            gg[k] = bj
            scale_row(G, gg, k, 2, G, gg)  # beyond ROW_SCALE_MAX scaled for the QP, as the numpy backend
            k += 1
        n_present = k
        if n_present != layout:  # the box rows after the present pairs' rows, with their fixed coordinates
            for q in range(n_present):
                fixc[q] = -1
                fixv[q] = 0.0
            for q in range(kb):
                G[n_present + q, 0] = boxG[q, 0]
                G[n_present + q, 1] = boxG[q, 1]
                gg[n_present + q] = boxg[q]
                fixc[n_present + q] = box_fixed_coord[q]
                fixv[n_present + q] = box_fixed_value[q]
            layout = n_present
        if unusable:  # overflowing or non-finite terms: refused (status ERROR, clip(u_ref)), as the single filter
            u[i, 0] = min(max(ur0, lo0), hi0)
            u[i, 1] = min(max(ur1, lo1), hi1)
            code[i] = ERROR
            finish_row(i, ur0, ur1, Lg, b, lo, hi, relaxed, ftol, u, code, residual, active, slack, modified)
            continue
        if n_present == 0:
            u0, u1, ok = ur0, ur1, True
        elif relaxed:  # the slack QP, compiled; the caller's DAQP only if it fails
            ur_vec[0] = ur0
            ur_vec[1] = ur1
            st = solve_relaxed_into(W, consts[_RHO], ur_vec, G[:n_present], gg[:n_present], lo, hi, consts[_LV_FREL],
                                    consts[_LV_DEP], lv_u)
            if st != OPTIMAL:
                code[i] = NEEDS_CALLER_QP
                u[i, 0] = ur0
                u[i, 1] = ur1
                continue
            u0, u1, ok = lv_u[0], lv_u[1], True
        else:
            u0, u1, ok = solve_two_input_row(ur0, ur1, G, gg, n_present + kb, fixc, fixv, Winv, W, consts, gl, vi, cs,
                                             viol1, xs, pij)
        u0 = min(max(u0, lo0), hi0)
        u1 = min(max(u1, lo1), hi1)
        c = OPTIMAL
        if not ok:
            if wdiag and n_present == 1:  # closed form's fallback: the box point maximising a.u (ties to u_ref)
                ga, gb = G[0, 0], G[0, 1]
                uc0 = min(max(ur0, lo0), hi0)
                uc1 = min(max(ur1, lo1), hi1)
                u0 = hi0 if ga > 0 else (lo0 if ga < 0 else uc0)
                u1 = hi1 if gb > 0 else (lo1 if gb < 0 else uc1)
                c = INFEASIBLE
            elif compiled_fallback:  # min sum max(0, b - A u)^2 over the box, ties toward u_ref (W metric)
                ur_vec[0] = ur0
                ur_vec[1] = ur1
                c = compiled_qp.least_violation_ws(
                    W, ur_vec, G[:n_present], gg[:n_present], lo, hi, consts[_LV_FREL], consts[_LV_DEP],
                    _lv_max_iter(n_present, 2), lv_u, lvf, lvi)
                u0 = lv_u[0]
                u1 = lv_u[1]
                if c != INFEASIBLE:  # the kernel could not finish: the caller's exact fallback decides
                    c = NEEDS_CALLER_QP
            else:
                c = NEEDS_CALLER_QP
        u[i, 0] = u0
        u[i, 1] = u1
        code[i] = c
        if c != NEEDS_CALLER_QP:
            finish_row(i, ur0, ur1, Lg, b, lo, hi, relaxed, ftol, u, code, residual, active, slack, modified)
    _keep(fbuf)  # the owners of the borrowed scratch live to here
    _keep(ibuf)
    _keep(bbuf)
    _keep(lv_f)
    _keep(lv_i)
    return n_bad


@njit(**_JIT)
def filter_batch(model_kind, model_param, barrier_kind, barrier_param, gamma, X, U, C, V, R, Ax, M, rr, mg, boxG,
                 boxg, box_fixed_coord, box_fixed_value, Winv, W, lo, hi, wdiag, relaxed, compiled_fallback, consts,
                 h, Lf, Lg, b, flags, rad, u, code, residual, active, slack, modified, has_axes, has_mask):
    """:func:`filter_rows` over the whole batch, in this thread; returns its count of invalid obstacle entries."""
    return filter_rows(0, X.shape[0], model_kind, model_param, barrier_kind, barrier_param, gamma, X, U, C, V, R, Ax,
                       M, rr, mg, boxG, boxg, box_fixed_coord, box_fixed_value, Winv, W, lo, hi, wdiag, relaxed,
                       compiled_fallback, consts, h, Lf, Lg, b, flags, rad, u, code, residual, active, slack, modified,
                       has_axes, has_mask)


#: rows per task of :func:`filter_batch_parallel`; the caller runs it with numba's dynamic schedule
#: (``set_parallel_chunksize(1)``: tasks handed to the threads one at a time as they finish), so a thread
#: slowed by another process or by costlier rows does not hold back the others
PARALLEL_CHUNK_ROWS = 64


@njit(**_JIT, parallel=True)
def filter_batch_parallel(model_kind, model_param, barrier_kind, barrier_param, gamma, X, U, C, V, R, Ax, M, rr, mg,
                          boxG, boxg, box_fixed_coord, box_fixed_value, Winv, W, lo, hi, wdiag, relaxed,
                          compiled_fallback, consts, h, Lf, Lg, b, flags, rad, u, code, residual, active, slack,
                          modified, has_axes, has_mask):
    """:func:`filter_rows` on chunks of :data:`PARALLEL_CHUNK_ROWS` rows run in parallel (``prange``; rows are
    independent); returns the count of invalid obstacle entries.  Call it through :func:`run_parallel`."""
    B = X.shape[0]
    nchunk = (B + PARALLEL_CHUNK_ROWS - 1) // PARALLEL_CHUNK_ROWS
    n_bad = 0
    for c in prange(nchunk):
        n_bad += filter_rows(c * PARALLEL_CHUNK_ROWS, min((c + 1) * PARALLEL_CHUNK_ROWS, B), model_kind, model_param,
                             barrier_kind, barrier_param, gamma, X, U, C, V, R, Ax, M, rr, mg, boxG, boxg,
                             box_fixed_coord, box_fixed_value, Winv, W, lo, hi, wdiag, relaxed, compiled_fallback,
                             consts, h, Lf, Lg, b, flags, rad, u, code, residual, active, slack, modified, has_axes,
                             has_mask)
    return n_bad


def run_parallel(*args):
    """:func:`filter_batch_parallel` under numba's dynamic schedule (one chunk per task), the caller's schedule
    restored after (the setting cannot be made in compiled code that is cached on disk)."""
    previous = set_parallel_chunksize(1)
    try:
        return filter_batch_parallel(*args)
    finally:
        set_parallel_chunksize(previous)


@njit(**_INL)
def finish_row(i, ur0, ur1, Lg, b, lo, hi, relaxed, ftol, u, code, residual, active, slack, modified):
    """The rule of :func:`c3bf.filter.info.finish_step` for one two-input row.

    Never-NaN guard (status ERROR); ``u`` within ``MODIFIED_TOL`` of ``clip(u_ref)`` becomes
    ``clip(u_ref)`` when that meets the constraints; residuals, slack, active set; an OPTIMAL row
    with a residual below ``-ftol (1 + |b_j| + sum_k |L_g h_jk u_k|)`` (or NaN) or outside the box
    becomes RELAXED with ``relaxed`` (slack QP), else INFEASIBLE; ``modified`` is ``u != u_ref``.

    A masked pair (``b = -inf``) reports residual 0, slack 0, not active.
    """
    if not (math.isfinite(u[i, 0]) and math.isfinite(u[i, 1])):
        u[i, 0] = min(max(ur0, lo[0]), hi[0])
        u[i, 1] = min(max(ur1, lo[1]), hi[1])
        code[i] = ERROR
    uc0 = min(max(ur0, lo[0]), hi[0])
    uc1 = min(max(ur1, lo[1]), hi[1])
    if ((u[i, 0] != uc0 or u[i, 1] != uc1) and abs(u[i, 0] - uc0) <= MODIFIED_TOL * (1.0 + abs(uc0))
            and abs(u[i, 1] - uc1) <= MODIFIED_TOL * (1.0 + abs(uc1))):
        near_ok = True
        for j in range(b.shape[1]):
            if b[i, j] == -np.inf:
                continue
            q0 = Lg[i, j, 0] * uc0
            q1 = Lg[i, j, 1] * uc1
            if not ((q0 + q1) - b[i, j] >= -ftol * (1.0 + abs(b[i, j]) + abs(q0) + abs(q1))):
                near_ok = False
        if near_ok:
            u[i, 0] = uc0
            u[i, 1] = uc1
    viol = not (lo[0] <= u[i, 0] <= hi[0] and lo[1] <= u[i, 1] <= hi[1])
    for j in range(b.shape[1]):
        if b[i, j] == -np.inf:
            residual[i, j] = 0.0
            slack[i, j] = 0.0
            active[i, j] = False
            continue
        q0 = Lg[i, j, 0] * u[i, 0]
        q1 = Lg[i, j, 1] * u[i, 1]
        res = (q0 + q1) - b[i, j]
        residual[i, j] = res
        slack[i, j] = max(-res, 0.0)
        active[i, j] = abs(res) <= 1e-6 * (1.0 + abs(b[i, j]))
        if not (res >= -ftol * (1.0 + abs(b[i, j]) + abs(q0) + abs(q1))):
            viol = True
    if viol and code[i] == OPTIMAL:
        code[i] = RELAXED if relaxed else INFEASIBLE
    modified[i] = u[i, 0] != ur0 or u[i, 1] != ur1


@njit(**_JIT)
def finish_rows(rows, U, Lg, b, lo, hi, relaxed, consts, u, code, residual, active, slack, modified):
    """:func:`finish_row` for the listed rows (those solved by the caller)."""
    for i in rows:
        finish_row(i, U[i, 0], U[i, 1], Lg, b, lo, hi, relaxed, consts[_FTOL], u, code, residual, active, slack,
                   modified)


@njit(**_INL)
def solve_relaxed_into(W, rho, u_ref, A, b, lo, hi, feas_rel, dep_tol, u):
    """The single filter's slack QP, compiled: writes ``u`` (m,), returns the status of the QP.

    ``min (u - u_ref)^T W (u - u_ref) + rho |s|^2`` s.t. ``A u + s >= b``, ``s >= 0``,
    ``lo <= u <= hi``: :func:`c3bf._numba.qp.solve_qp_into` on ``z = (u, s)`` with
    ``W_z = diag(W, rho I)``, rows ``[A, I]`` and bounds ``(lo, 0) <= z <= (hi, inf)`` (strictly
    convex, always feasible).
    """
    k, m = A.shape
    n = m + k
    Wz = np.zeros((n, n))
    Az = np.zeros((k, n))
    zref = np.zeros(n)
    loz = np.zeros(n)
    hiz = np.full(n, np.inf)
    for a in range(m):
        zref[a] = u_ref[a]
        loz[a] = lo[a]
        hiz[a] = hi[a]
        for c in range(m):
            Wz[a, c] = W[a, c]
    for j in range(k):
        Wz[m + j, m + j] = rho
        Az[j, m + j] = 1.0
        for a in range(m):
            Az[j, a] = A[j, a]
    z = np.empty(n)
    mult = np.empty(k)
    st = compiled_qp.solve_qp_into(Wz, zref, Az, b, loz, hiz, feas_rel, dep_tol, _lv_max_iter(k, n), z, mult)
    for a in range(m):
        u[a] = z[a]
    return st


@njit(**_INL)
def barrier_nd(barrier_kind, barrier_param, p, v, r, ax, consts, hp, hv):
    """:func:`barrier` in any dimension ``d``: returns ``(h, flags)``, writes ``dh/dp``, ``dh/dv`` into ``hp``, ``hv``.

    Same formulas and summation order as the barriers' ``value_and_grad`` (``rowdot``).
    """
    d = p.shape[0]
    if barrier_kind == ELLIPSE:
        h = 0.0
        for k in range(d):
            z = p[k] / ax[k]
            h += z * z
            hp[k] = 2.0 * z / ax[k]
            hv[k] = 0.0
        h = h - 1.0
        return h, 2 if h <= 0.0 else 0
    pp = 0.0
    vv = 0.0
    pv = 0.0
    for k in range(d):
        pp += p[k] * p[k]
        vv += v[k] * v[k]
        pv += p[k] * v[k]
    q = pp - r * r
    s, ds, flags = cone_terms(q, vv, r, consts)
    if barrier_kind == C3BF or barrier_kind == HORIZON:
        speed = speed_term_nd(p, v, r, s, ds, consts, hp, hv)  # psi_p, psi_v in hp, hv for now
        kp = 2.0 * speed * ds
        for k in range(d):
            hp[k] = kp * p[k] + s * hp[k]  # dy/dp, dy/dv (y = psi s), for now
            hv[k] = s * hv[k]
        h = pv + speed * s
        if barrier_kind == HORIZON:  # closest approach beyond the horizon: + w^2 / D (barriers/horizon.py)
            act, c, yp, yv, tau = horizon_terms(barrier_param, r, consts, pv, vv, speed, s, 1.0, 1.0)
            if act:  # yp = yv = 1 outside the obstacle, 0 inside (y+ = 0)
                h += (-pv - tau * vv) * c
                for k in range(d):
                    dyp, dyv = hp[k], hv[k]
                    hp[k] = v[k] + dyp + c * (-2.0 * v[k] - c * (yp * dyp - v[k]))
                    hv[k] = p[k] + dyv + c * (-2.0 * p[k] - (4.0 * tau) * v[k] - c * (yv * dyv - p[k]))
                return h, flags
        for k in range(d):
            hp[k] = v[k] + hp[k]
            hv[k] = p[k] + hv[k]
        return h, flags
    if barrier_kind == HOCBF:  # h = psi_1
        k2 = 2.0 * barrier_param
        for k in range(d):
            hp[k] = 2.0 * v[k] + k2 * p[k]
            hv[k] = 2.0 * p[k]
        return 2.0 * pv + barrier_param * (pp - r * r), flags & ~1
    kp = 2.0 * barrier_param * ds  # HO_SQRT
    for k in range(d):
        hp[k] = v[k] + kp * p[k]
        hv[k] = p[k]
    return pv + barrier_param * s, flags & ~1


@njit(**_INL)
def _project(n, a):
    """``a <- P a`` with ``P = I - n n^T`` (``n`` unit, or zero: no projection)."""
    na = 0.0
    for k in range(a.shape[0]):
        na += n[k] * a[k]
    for k in range(a.shape[0]):
        a[k] = a[k] - n[k] * na


@njit(**_INL)
def pair_terms(barrier_kind, barrier_param, consts, gamma, p, v, r, ax, n, proj, a0, BV, BP, has_bp, pp, vp, hp, hv,
               lg):
    """The constraint terms of one (robot, obstacle) pair in any dimension: ``(h, L_f h, b, flags, usable)``.

    ``p = c - p_v``, ``v = c_dot - v_v`` (d,), ``r`` the enclosing radius, ``ax`` the inflated semi-axes;
    with ``proj`` the barrier sees ``P p``, ``P v`` (``P = I - n n^T``, in ``pp``, ``vp``) and
    ``dh/dp <- P dh/dp``, ``dh/dv <- P dh/dv`` (written to ``hp``, ``hv``); then
    ``L_f h = <dh/dp, v> - <dh/dv, a_0>``, ``L_g h = -dh/dv^T B_v - dh/dp^T B_p`` (into ``lg`` (m,)), the
    ``no_input`` flag, and :func:`c3bf.filter.info.prepare_terms`' rules: entries of rounding-noise size
    (``|L_g h_i| <= LG_NOISE_REL max |L_g h|``) set to 0, ``usable`` False for non-finite terms or
    ``|p|, |v|, r > MAGNITUDE_MAX``.  The one pair evaluation of the compiled single call and the general
    batched kernel.
    """
    d = p.shape[0]
    m = lg.shape[0]
    for k in range(d):
        pp[k] = p[k]
        vp[k] = v[k]
    if proj:
        _project(n, pp)
        _project(n, vp)
    hh, fl = barrier_nd(barrier_kind, barrier_param, pp, vp, r, ax, consts, hp, hv)
    if proj:
        _project(n, hp)
        _project(n, hv)
    lf = 0.0
    la = 0.0
    sc_p = 0.0
    sc_v = 0.0
    for k in range(d):
        lf += hp[k] * v[k]
        la += hv[k] * a0[k]
        sc_p += abs(hp[k])
        sc_v += abs(hv[k])
    lf = lf - la
    gmax = 0.0
    gsum = 0.0
    for q in range(m):
        gv = 0.0
        for k in range(d):
            gv += hv[k] * BV[k, q]
        g = -gv
        if has_bp:
            gp = 0.0
            for k in range(d):
                gp += hp[k] * BP[k, q]
            g = g - gp
        lg[q] = g
        gsum += g
        if abs(g) > gmax:
            gmax = abs(g)
    big = False
    for k in range(d):
        if abs(p[k]) > MAGNITUDE_MAX or abs(v[k]) > MAGNITUDE_MAX:
            big = True
    bj, fl, usable = _prepare_pair(consts, gamma, hh, lf, fl, sc_p + sc_v, gmax, gsum, r, big, lg)
    return hh, lf, bj, fl, usable


@njit(**_INL)
def _prepare_pair(consts, gamma, hh, lf, fl, sc, gmax, gsum, r, big, lg):
    """The end of :func:`pair_terms` and :func:`pair_terms3`: ``(b, flags, usable)``, ``lg`` denoised in place.

    ``b = -(L_f h + gamma h)``; the ``no_input`` flag (8) when ``max |L_g h| <= NO_INPUT_TOL (sum |dh/dp| +
    sum |dh/dv|)`` (``sc``); :func:`c3bf.filter.info.prepare_terms`' rules: ``usable`` False for non-finite
    terms, ``r > MAGNITUDE_MAX`` or ``big`` (some ``|p_k|, |v_k| > MAGNITUDE_MAX``), entries
    ``|L_g h_q| <= LG_NOISE_REL max |L_g h|`` set to 0.
    """
    if gmax <= consts[_NOIN] * (sc + 1e-300):
        fl |= 8
    bj = -(lf + gamma * hh)
    usable = (hh + lf + bj + gmax) * 0.0 == 0.0 and gsum * 0.0 == 0.0 and not abs(r) > MAGNITUDE_MAX and not big
    thr = LG_NOISE_REL * gmax
    for q in range(lg.shape[0]):
        if abs(lg[q]) <= thr:  # rounding noise carries no constraint
            lg[q] = 0.0
    return bj, fl, usable


@njit(**_INL)
def pair_terms3(consts, gamma, p0, p1, p2, v0, v1, v2, r, n0, n1, n2, proj, a0, BV, BP, has_bp, pp, vp, hp, hv, lg):
    """:func:`pair_terms` of the C3BF barrier for ``d = 3``, on scalars: ``(h, L_f h, b, flags, usable)``.

    ``h = <p, v> + psi(v) s`` with ``s = sqrt(|p|^2 - r^2)`` (notes section 1; ``P p``, ``P v`` with
    ``P = I - n n^T`` under ``proj``), ``L_f h = <dh/dp, v> - <dh/dv, a_0>``,
    ``L_g h = -dh/dv^T B_v - dh/dp^T B_p`` into ``lg`` (m,), the flags and ``prepare_terms``' rules: every
    value by the floating point operations of :func:`pair_terms` in its order (its sums start at ``0.0``), so
    the same bits, without its per-pair arrays and loops over ``d``.  The speed term near rest (the blend of
    :func:`speed_term_nd`, rare) is that function on the scratch ``pp, vp, hp, hv`` (3,).
    """
    if proj:  # _project(n, p), _project(n, v)
        na = ((0.0 + n0 * p0) + n1 * p1) + n2 * p2
        q0, q1, q2 = p0 - n0 * na, p1 - n1 * na, p2 - n2 * na
        na = ((0.0 + n0 * v0) + n1 * v1) + n2 * v2
        w0, w1, w2 = v0 - n0 * na, v1 - n1 * na, v2 - n2 * na
    else:
        q0, q1, q2, w0, w1, w2 = p0, p1, p2, v0, v1, v2
    # barrier_nd (C3BF) at (q, w)
    pq = ((0.0 + q0 * q0) + q1 * q1) + q2 * q2
    vv = ((0.0 + w0 * w0) + w1 * w1) + w2 * w2
    pv = ((0.0 + q0 * w0) + q1 * w1) + q2 * w2
    s, ds, fl = cone_terms(pq - r * r, vv, r, consts)
    eps = consts[_SEPS]
    t = math.sqrt(vv)
    if eps == 0.0 or t >= (1.0 + consts[_BLEND]) * eps:  # speed_term_nd away from rest: psi = |v| - eps
        speed = t - eps
        sp0 = sp1 = sp2 = 0.0
        sv0, sv1, sv2 = w0 / t, w1 / t, w2 / t
    else:
        pp[0], pp[1], pp[2], vp[0], vp[1], vp[2] = q0, q1, q2, w0, w1, w2
        speed = speed_term_nd(pp, vp, r, s, ds, consts, hp, hv)
        sp0, sp1, sp2, sv0, sv1, sv2 = hp[0], hp[1], hp[2], hv[0], hv[1], hv[2]
    kp = 2.0 * speed * ds
    hh = pv + speed * s
    hp0 = w0 + (kp * q0 + s * sp0)
    hp1 = w1 + (kp * q1 + s * sp1)
    hp2 = w2 + (kp * q2 + s * sp2)
    hv0 = q0 + s * sv0
    hv1 = q1 + s * sv1
    hv2 = q2 + s * sv2
    if proj:  # _project(n, dh/dp), _project(n, dh/dv)
        na = ((0.0 + n0 * hp0) + n1 * hp1) + n2 * hp2
        hp0, hp1, hp2 = hp0 - n0 * na, hp1 - n1 * na, hp2 - n2 * na
        na = ((0.0 + n0 * hv0) + n1 * hv1) + n2 * hv2
        hv0, hv1, hv2 = hv0 - n0 * na, hv1 - n1 * na, hv2 - n2 * na
    lf = ((0.0 + hp0 * v0) + hp1 * v1) + hp2 * v2
    la = ((0.0 + hv0 * a0[0]) + hv1 * a0[1]) + hv2 * a0[2]
    sc_p = ((0.0 + abs(hp0)) + abs(hp1)) + abs(hp2)
    sc_v = ((0.0 + abs(hv0)) + abs(hv1)) + abs(hv2)
    lf = lf - la
    gmax = 0.0
    gsum = 0.0
    for q in range(lg.shape[0]):
        g = -(((0.0 + hv0 * BV[0, q]) + hv1 * BV[1, q]) + hv2 * BV[2, q])
        if has_bp:
            g = g - (((0.0 + hp0 * BP[0, q]) + hp1 * BP[1, q]) + hp2 * BP[2, q])
        lg[q] = g
        gsum += g
        if abs(g) > gmax:
            gmax = abs(g)
    big = (abs(p0) > MAGNITUDE_MAX or abs(v0) > MAGNITUDE_MAX or abs(p1) > MAGNITUDE_MAX
           or abs(v1) > MAGNITUDE_MAX or abs(p2) > MAGNITUDE_MAX or abs(v2) > MAGNITUDE_MAX)
    bj, fl, usable = _prepare_pair(consts, gamma, hh, lf, fl, sc_p + sc_v, gmax, gsum, r, big, lg)
    return hh, lf, bj, fl, usable


@njit(**_JIT)
def filter_rows_general(start, stop, barrier_kind, barrier_param, gamma, kin, X, KP, kbase, POS, VEL, A0, BV, BP,
                        has_bp, U, C, V, R, Ax, PN, M, rr, mg, W, lo, hi, wdiag, relaxed, compiled_fallback, consts, h,
                        Lf, Lg, b, flags, rad, u, code, residual, active, slack, modified, has_axes, has_mask,
                        has_proj, LA, Lb, n_lim_rows):
    """The filter of rows ``start..stop-1`` for any model: ``d``-dimensional workspace, ``m`` inputs.

    The point kinematics: with ``kin`` evaluated per row from the state ``X[i]`` by
    :func:`c3bf._numba.single._kinematics` on the packed constants ``KP`` (extras from ``kbase``;
    :func:`c3bf._numba.kinematics.kinematics_vector`), else given evaluated (``POS``, ``VEL``, ``A0`` (B, d),
    ``BV``, ``BP`` (B, d, m): the model's own ``point`` over the batch, so any model is covered); per present pair ``p = c - p_v``,
    ``v = c_dot - v_v``, for a projected obstacle (``has_proj``, ``PN[i, j]`` its unit axis) ``P p``,
    ``P v`` into the barrier and ``dh/dp <- P dh/dp``, ``dh/dv <- P dh/dv``; then
    ``L_f h = <dh/dp, v> - <dh/dv, a_0>``, ``L_g h = -dh/dv^T B_v - dh/dp^T B_p``.  The QP of the
    present rows by :func:`c3bf._numba.qp.solve_qp_into`; an infeasible row takes the closed form's
    fallback (one present obstacle and ``wdiag``), or the compiled exact least violation
    (``compiled_fallback``), or is handed back (NEEDS_CALLER_QP); with ``relaxed`` the slack QP
    (:func:`solve_relaxed_into`), handed back only if it fails.
    Masked pairs as in :func:`filter_rows`.  Rows larger than ``ROW_SCALE_MAX`` are scaled for the QP
    (:func:`scale_row`; the answer is verified against the unscaled rows).

    With ``n_lim_rows > 0`` the model's limit rows ``LA[i] u >= Lb[i]`` (its ``limit_rows`` over the batch)
    are hard rows, as the single filter's QP stage: split by
    :func:`c3bf._numba.limits.tighten_into` into a tightened box and QP rows; one obstacle with
    diagonal ``W`` and no general limit row: the closed form in the tightened box; an infeasible row's
    least violation in the tightened box (rows with a general limit row, or the slack QP, are handed
    back); a violated limit row makes an optimal row infeasible.
    """
    N = C.shape[1]
    d = C.shape[2]
    m = U.shape[1]
    Kc = max(N, 1)
    Kq = Kc + compiled_limits.MAX_ROWS
    scalar3 = d == 3 and barrier_kind == C3BF  # the pairs by pair_terms3 (the same bits as pair_terms)
    # every array borrowed (_borrow): no atomic reference counting in the row loop
    POS, VEL, A0, BV, BP, U, C, V, R, Ax = _borrow(POS), _borrow(VEL), _borrow(A0), _borrow(BV), _borrow(BP), \
        _borrow(U), _borrow(C), _borrow(V), _borrow(R), _borrow(Ax)
    X, KP = _borrow(X), _borrow(KP)
    PN, M, W, lo, hi, consts, h, Lf, Lg, b = _borrow(PN), _borrow(M), _borrow(W), _borrow(lo), _borrow(hi), \
        _borrow(consts), _borrow(h), _borrow(Lf), _borrow(Lg), _borrow(b)
    flags, rad, u, code, residual, active, slack, modified = _borrow(flags), _borrow(rad), _borrow(u), \
        _borrow(code), _borrow(residual), _borrow(active), _borrow(slack), _borrow(modified)
    LA, Lb = _borrow(LA), _borrow(Lb)
    fbuf = np.empty(Kq * m + 2 * Kq + 2 * m + compiled_limits.MAX_ROWS * (m + 1) + 2 * m + 4 * m + 7 * d + m * m
                    + 3 * d + 2 * d * m)
    fb = _borrow(fbuf)  # the float scratch, carved below
    G = fb[0:Kq * m].reshape((Kq, m))
    o = Kq * m
    gg = fb[o:o + Kq]
    o += Kq
    mult = fb[o:o + Kq]
    o += Kq
    lo2 = fb[o:o + m]
    hi2 = fb[o + m:o + 2 * m]
    o += 2 * m
    RA = fb[o:o + compiled_limits.MAX_ROWS * m].reshape((compiled_limits.MAX_ROWS, m))
    o += compiled_limits.MAX_ROWS * m
    Rb = fb[o:o + compiled_limits.MAX_ROWS]
    o += compiled_limits.MAX_ROWS
    ts = fb[o:o + 2 * m]
    o += 2 * m
    lgv = fb[o:o + m]
    wv = fb[o + m:o + 2 * m]
    urv = fb[o + 2 * m:o + 3 * m]
    uv = fb[o + 3 * m:o + 4 * m]
    o += 4 * m
    pvec = fb[o:o + d]
    vvec = fb[o + d:o + 2 * d]
    hp = fb[o + 2 * d:o + 3 * d]
    hv = fb[o + 3 * d:o + 4 * d]
    ppv = fb[o + 4 * d:o + 5 * d]
    vpv = fb[o + 5 * d:o + 6 * d]
    axv = fb[o + 6 * d:o + 7 * d]
    o += 7 * d
    Lw = fb[o:o + m * m].reshape((m, m))
    o += m * m
    kpos = fb[o:o + d]  # the row's kinematics (with kin)
    kvel = fb[o + d:o + 2 * d]
    ka0 = fb[o + 2 * d:o + 3 * d]
    o += 3 * d
    kBV = fb[o:o + d * m].reshape((d, m))
    kBP = fb[o + d * m:o + 2 * d * m].reshape((d, m))
    for k in range(m):
        wv[k] = W[k, k]
    # W = L L^T once for the batch (solve_qp_ws would redo it on every row); not positive definite: every
    # QP row takes solve_qp_ws, which reports it
    chol_ok = compiled_qp._cholesky(W, Lw)
    finite_ref = True
    qp_f, qp_i = compiled_qp.qp_workspace(m, Kq)  # one workspace for every row's QP and least violation
    lv_f, lv_i = compiled_qp.lv_workspace(m, Kc)
    qpf, qpi, lvf, lvi = _borrow(qp_f), _borrow(qp_i), _borrow(lv_f), _borrow(lv_i)
    for i in range(start, stop):
        ia = i if has_axes else 0
        im = i if has_mask else 0
        for k in range(m):
            urv[k] = U[i, k]
        if kin:
            hbp = _single._kinematics(KP, kbase, X[i], kpos, kvel, ka0, kBV, kBP)
            pos, vel, a0, bv, bp = kpos, kvel, ka0, kBV, kBP
        else:
            hbp = has_bp
            pos, vel, a0, bv, bp = POS[i], VEL[i], A0[i], BV[i], BP[i if has_bp else 0]
        k_present = 0
        unusable = False
        for j in range(N):
            if has_mask and not M[im, j]:
                h[i, j] = np.inf
                Lf[i, j] = 0.0
                for k in range(m):
                    Lg[i, j, k] = 0.0
                b[i, j] = -np.inf
                flags[i, j] = 0
                rad[i, j] = 0.0
                continue
            r = R[i, j] + rr + mg
            if scalar3:
                ip, jp = (i, j) if has_proj else (0, 0)
                hh, lf, bj, fl, ok = pair_terms3(consts, gamma, C[i, j, 0] - pos[0], C[i, j, 1] - pos[1],
                                                 C[i, j, 2] - pos[2], V[i, j, 0] - vel[0], V[i, j, 1] - vel[1],
                                                 V[i, j, 2] - vel[2], r, PN[ip, jp, 0], PN[ip, jp, 1], PN[ip, jp, 2],
                                                 has_proj, a0, bv, bp, hbp, ppv, vpv, hp, hv, lgv)
            else:
                for k in range(d):
                    pvec[k] = C[i, j, k] - pos[k]
                    vvec[k] = V[i, j, k] - vel[k]
                for k in range(d):
                    axv[k] = Ax[ia, j, k] + rr + mg if has_axes else r
                hh, lf, bj, fl, ok = pair_terms(barrier_kind, barrier_param, consts, gamma, pvec, vvec, r, axv,
                                                PN[i if has_proj else 0, j if has_proj else 0],
                                                has_proj, a0, bv, bp, hbp, ppv, vpv, hp, hv, lgv)
            for q in range(m):
                Lg[i, j, q] = lgv[q]
                G[k_present, q] = lgv[q]
            if not ok:
                unusable = True
            h[i, j] = hh
            Lf[i, j] = lf
            b[i, j] = bj
            flags[i, j] = fl
            rad[i, j] = r
            gg[k_present] = bj
            k_present += 1
        code[i] = OPTIMAL
        for j in range(k_present):  # rows beyond ROW_SCALE_MAX scaled for the QP (Lg, b keep the given rows)
            scale_row(G, gg, j, m, G, gg)
        n_lim = 0
        n_gen = 0
        if n_lim_rows > 0:
            n_lim, n_gen = compiled_limits.tighten_into(LA[i], Lb[i], n_lim_rows, lo, hi, lo2, hi2, RA, Rb)
        else:
            for k in range(m):
                lo2[k] = lo[k]
                hi2[k] = hi[k]
        if unusable:  # overflowing or non-finite terms: refused (status ERROR, clip(u_ref)), as the single filter
            for k in range(m):
                u[i, k] = min(max(urv[k], lo[k]), hi[k])
            code[i] = ERROR
        elif k_present == 0 and n_gen == 0:
            for k in range(m):
                u[i, k] = min(max(urv[k], lo2[k]), hi2[k])
        elif relaxed and (n_lim_rows > 0 or k_present == 0):  # the slack QP with limits: the caller's QP stage
            code[i] = NEEDS_CALLER_QP
            for k in range(m):
                u[i, k] = urv[k]
            continue
        elif relaxed:  # the slack QP, compiled; the caller's DAQP only if it fails
            st = solve_relaxed_into(W, consts[_RHO], urv, G[:k_present], gg[:k_present], lo, hi, consts[_LV_FREL],
                                    consts[_LV_DEP], uv)
            if st != OPTIMAL:
                code[i] = NEEDS_CALLER_QP
                for k in range(m):
                    u[i, k] = urv[k]
                continue
            for k in range(m):
                u[i, k] = min(max(uv[k], lo[k]), hi[k])
        elif n_lim_rows > 0 and wdiag and k_present == 1 and n_gen == 0:
            # the single filter's closed form in the tightened box (its infeasible answer included)
            code[i] = compiled_qp.closed_form_into(wv, urv, Lg[i, first_present(M, im, N, has_mask)], b[i, first_present(
                M, im, N, has_mask)], lo2, hi2, uv, ts)
            for k in range(m):
                u[i, k] = uv[k]
        else:
            K = k_present + n_lim
            for j in range(n_lim):
                for k in range(m):
                    G[k_present + j, k] = RA[j, k]
                gg[k_present + j] = Rb[j]
            finite_ref = True
            for k in range(m):
                if not math.isfinite(urv[k]):
                    finite_ref = False
            if chol_ok and finite_ref and _feasible_reference(urv, G[:K], gg[:K], lo, hi, consts[_LV_FREL]):
                st = OPTIMAL  # the QP's own early exit, before its workspace is touched
                for k in range(m):
                    uv[k] = urv[k]
            elif chol_ok:
                st = compiled_qp.solve_qp_lws(Lw, urv, G[:K], gg[:K], lo, hi, consts[_LV_FREL],
                                              consts[_LV_DEP], _lv_max_iter(K, m), uv, mult[:K], qpf, qpi,
                                              finite_ref)
            else:
                st = compiled_qp.solve_qp_ws(W, urv, G[:K], gg[:K], lo, hi, consts[_LV_FREL],
                                             consts[_LV_DEP], _lv_max_iter(K, m), uv, mult[:K], qpf, qpi)
            if st == INFEASIBLE:
                if wdiag and k_present == 1 and n_lim_rows == 0:  # closed form's fallback: the box point maximising a.u
                    for k in range(m):
                        uc = min(max(urv[k], lo[k]), hi[k])
                        uv[k] = hi[k] if G[0, k] > 0 else (lo[k] if G[0, k] < 0 else uc)
                    code[i] = INFEASIBLE
                elif compiled_fallback and k_present > 0 and n_gen == 0:
                    code[i] = compiled_qp.least_violation_ws(W, urv, G[:k_present], gg[:k_present], lo2, hi2,
                                                             consts[_LV_FREL], consts[_LV_DEP],
                                                             _lv_max_iter(k_present, m), uv, lvf, lvi)
                    if code[i] != INFEASIBLE:
                        code[i] = NEEDS_CALLER_QP
                else:
                    code[i] = NEEDS_CALLER_QP
            elif st == ERROR:
                code[i] = ERROR
            for k in range(m):
                u[i, k] = min(max(uv[k], lo[k]), hi[k])
        if code[i] != NEEDS_CALLER_QP:
            finish_row_general(i, U, Lg, b, lo, hi, relaxed, consts[_FTOL], u, code, residual, active, slack,
                               modified)
            if n_lim_rows > 0:
                check_limits(i, LA, Lb, n_lim_rows, consts[_FTOL], u, code)
    _keep(fbuf)  # the owners of the borrowed scratch live to here
    _keep(qp_f)
    _keep(qp_i)
    _keep(lv_f)
    _keep(lv_i)


@njit(**_INL)
def first_present(M, im, N, has_mask):
    """Index of the first present obstacle of a row (0 without a mask)."""
    if not has_mask:
        return 0
    for j in range(N):
        if M[im, j]:
            return j
    return 0


@njit(**_INL)
def check_limits(i, LA, Lb, n_lim_rows, ftol, u, code):
    """The single filter's limit check: a limit row violated by more than ``ftol (1 + |b_l|)`` makes an
    OPTIMAL row INFEASIBLE (the limit rows as the model gives them)."""
    m = u.shape[1]
    for l in range(n_lim_rows):
        rl = 0.0
        for k in range(m):
            rl += LA[i, l, k] * u[i, k]
        rl = rl - Lb[i, l]
        if code[i] == OPTIMAL and rl <= ACTIVE_TOL * (1.0 + abs(Lb[i, l])) and -rl > ftol * (1.0 + abs(Lb[i, l])):
            code[i] = INFEASIBLE


@njit(**_JIT, parallel=True)
def filter_rows_general_parallel(barrier_kind, barrier_param, gamma, kin, X, KP, kbase, POS, VEL, A0, BV, BP,
                                 has_bp, U, C, V, R, Ax, PN, M, rr, mg, W, lo, hi, wdiag, relaxed, compiled_fallback,
                                 consts, h, Lf, Lg, b, flags, rad, u, code, residual, active, slack, modified,
                                 has_axes, has_mask, has_proj, LA, Lb, n_lim_rows):
    """:func:`filter_rows_general` on chunks of rows in parallel (``prange``)."""
    B = U.shape[0]
    nchunk = min(B, 64)
    for c in prange(nchunk):
        filter_rows_general(c * B // nchunk, (c + 1) * B // nchunk, barrier_kind, barrier_param, gamma, kin, X, KP,
                            kbase, POS, VEL, A0, BV, BP, has_bp, U, C, V, R, Ax, PN, M, rr, mg, W, lo, hi, wdiag,
                            relaxed, compiled_fallback, consts, h, Lf, Lg, b, flags, rad, u, code, residual, active,
                            slack, modified, has_axes, has_mask, has_proj, LA, Lb, n_lim_rows)


@njit(**_INL)
def finish_row_general(i, U, Lg, b, lo, hi, relaxed, ftol, u, code, residual, active, slack, modified):
    """:func:`finish_row` for ``m`` inputs (the rule of :func:`c3bf.filter.info.finish_step`)."""
    m = U.shape[1]
    finite = True
    for k in range(m):
        if not math.isfinite(u[i, k]):
            finite = False
    if not finite:
        for k in range(m):
            u[i, k] = min(max(U[i, k], lo[k]), hi[k])
        code[i] = ERROR
    differs = False
    near = True
    for k in range(m):
        uc = min(max(U[i, k], lo[k]), hi[k])
        if u[i, k] != uc:
            differs = True
        if not abs(u[i, k] - uc) <= MODIFIED_TOL * (1.0 + abs(uc)):
            near = False
    if differs and near:
        near_ok = True
        for j in range(b.shape[1]):
            if b[i, j] == -np.inf:
                continue
            res = 0.0
            mag = 0.0
            for k in range(m):
                q = Lg[i, j, k] * min(max(U[i, k], lo[k]), hi[k])
                res += q
                mag += abs(q)
            if not (res - b[i, j] >= -ftol * (1.0 + abs(b[i, j]) + mag)):
                near_ok = False
        if near_ok:
            for k in range(m):
                u[i, k] = min(max(U[i, k], lo[k]), hi[k])
    viol = False
    for k in range(m):
        if not (lo[k] <= u[i, k] <= hi[k]):
            viol = True
    for j in range(b.shape[1]):
        if b[i, j] == -np.inf:
            residual[i, j] = 0.0
            slack[i, j] = 0.0
            active[i, j] = False
            continue
        res = 0.0
        mag = 0.0
        for k in range(m):
            q = Lg[i, j, k] * u[i, k]
            res += q
            mag += abs(q)
        res = res - b[i, j]
        residual[i, j] = res
        slack[i, j] = max(-res, 0.0)
        active[i, j] = abs(res) <= 1e-6 * (1.0 + abs(b[i, j]))
        if not (res >= -ftol * (1.0 + abs(b[i, j]) + mag)):
            viol = True
    if viol and code[i] == OPTIMAL:
        code[i] = RELAXED if relaxed else INFEASIBLE
    mod = False
    for k in range(m):
        if u[i, k] != U[i, k]:
            mod = True
    modified[i] = mod


@njit(**_JIT)
def finish_rows_general(rows, U, Lg, b, lo, hi, relaxed, consts, u, code, residual, active, slack, modified):
    """:func:`finish_row_general` for the listed rows (those solved by the caller)."""
    for i in rows:
        finish_row_general(i, U, Lg, b, lo, hi, relaxed, consts[_FTOL], u, code, residual, active, slack, modified)


@njit(**_JIT)
def solve_qp_batch(W, U, A, b, lo, hi, feas_rel, dep_tol, out):
    """:func:`c3bf._numba.qp.solve_qp_into` on each row, serially: ``out`` (R, m) and the codes (R,) int8.

    ``min (u - u_ref)^T W (u - u_ref)`` s.t. ``A_i u >= b_i``, ``lo <= u <= hi`` for row ``i``
    (``U`` (R, m), ``A`` (R, K, m), ``b`` (R, K); a row with ``b = -inf`` is inert).
    """
    R, m = U.shape
    K = A.shape[1]
    code = np.empty(R, dtype=np.int8)
    mult = np.empty(K)
    for i in range(R):
        k_present = 0
        for j in range(K):
            if b[i, j] != -np.inf:
                k_present += 1
        code[i] = compiled_qp.solve_qp_into(W, U[i], A[i], b[i], lo, hi, feas_rel, dep_tol,
                                            _lv_max_iter(k_present, m), out[i], mult)
    return code


@njit(**_JIT)
def least_violation_batch(W, U, A, b, lo, hi, feas_rel, dep_tol, out):
    """:func:`c3bf._numba.qp.least_violation_into` on each row, serially: ``out`` (R, m) and the codes (R,) int8.

    Row ``i``: ``U[i]``, ``A[i]`` (K, m), ``b[i]`` (K,) with every row present, exactly the arguments
    :func:`c3bf.qp.solve_least_violation_auto` passes the kernel for that row alone (so each row's answer
    is the per-row call's); one workspace for all rows.
    """
    R, m = U.shape
    K = A.shape[1]
    code = np.empty(R, dtype=np.int8)
    fws, iws = compiled_qp.lv_workspace(m, K)
    for i in range(R):
        code[i] = compiled_qp.least_violation_ws(W, U[i], A[i], b[i], lo, hi, feas_rel, dep_tol,
                                                 _lv_max_iter(K, m), out[i], fws, iws)
    return code


@njit(**_JIT)
def check_obstacles(C, V, R, Ax, M, has_axes, has_mask):
    """All present obstacle data finite, radii (and axes) > 0 (masked entries are not read); any dimension."""
    for i in range(C.shape[0]):
        for j in range(C.shape[1]):
            if has_mask and not M[i, j]:
                continue
            if not (math.isfinite(R[i, j]) and R[i, j] > 0):
                return False
            for k in range(C.shape[2]):
                if not (math.isfinite(C[i, j, k]) and math.isfinite(V[i, j, k])):
                    return False
                if has_axes and not (math.isfinite(Ax[i, j, k]) and Ax[i, j, k] > 0):
                    return False
    return True


# the models' compiled reference-point kinematics (filter_rows_general): c3bf._numba.single imports this
# module, so it is imported last; numba resolves the name when the kernel first compiles
from c3bf._numba import single as _single  # noqa: E402
