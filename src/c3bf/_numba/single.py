"""Compiled single call of :class:`c3bf.SafetyFilter` (numba; optional extra ``fast``).

One entry point, :func:`filter_one`, evaluates one filter step (paper eq. 10)

.. math::

    u^* = \\arg\\min_u (u - u_{ref})^T W (u - u_{ref})
    \\ \\text{s.t.}\\ L_g h_j u \\ge b_j = -(L_f h_j + \\gamma h_j),\\ u_{min} \\le u \\le u_{max},

for one state with few, pre-packed arguments: the per-filter constants in
one float vector (:func:`pack_constants`, built once per filter), the state,
the reference input, one ``(N, k)`` array of obstacle data and two output
buffers.  It follows the same laws as the NumPy core, row kernels shared with
the batched filter (:mod:`c3bf.batch._kernels`): the model's reference-point
kinematics (``p_v, v_v, a_0, B_v, B_p``), per obstacle ``p = c - p_v``,
``v = c_dot - v_v`` (projected by ``P = I - n n^T`` for cylinders the
barrier projects), the barrier's ``h, dh/dp, dh/dv`` and flags,

.. math::

    L_f h = \\langle \\partial_p h, v\\rangle - \\langle \\partial_v h, a_0\\rangle, \\qquad
    L_g h = -\\partial_p h^T B_p - \\partial_v h^T B_v,

and the QP by the compiled dual active-set solver
(:func:`c3bf._numba.qp.solve_qp_into`).  A step the kernel does not finish
(a failed QP, an infeasible one that the compiled exact least violation of
``fallback="exact"`` does not settle, the slack QP, non-finite data) is
handed back (``NEEDS_CALLER``, or ``DEFER`` for the data) with the
per-obstacle terms written, and the caller's Python QP stage decides, as for
the reference path.  Tested against :meth:`c3bf.SafetyFilter.call_reference`
(tests/test_single_compiled.py).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from c3bf._numba import qp as compiled_qp
from c3bf.batch import _kernels as rows

#: model kinds (0-2 as :class:`c3bf.batch.filter.ModelKind`)
UNICYCLE, BICYCLE, POINT2D, POINT3D, QUADROTOR = rows.UNICYCLE, rows.BICYCLE, rows.POINT2D, 3, 4
#: return codes (0-3 as :class:`c3bf.filter.Status`)
OPTIMAL, INFEASIBLE, ERROR = rows.OPTIMAL, rows.INFEASIBLE, rows.ERROR
NEEDS_CALLER = 4  #: terms written, the caller's QP stage solves the step
DEFER = 5  #: state, reference or obstacle data not finite: the caller's reference path decides (it raises)
#: an infeasible verdict of the active-set QP is kept (with the compiled least-violating input) only if that
#: input violates some constraint by more than this (relative to 1 + |b_j|); else the caller's DAQP decides
LV_HANDBACK_TOL = 1e-5
#: added to a finished step's status code: which solver answered
ACTIVE_SET, CLOSED_FORM = 8, 16
#: added to a finished step's code when ``u != u_ref``
MODIFIED = 32

# layout of the constants vector
_MK, _MP, _BK, _BP, _GAM, _RR, _MG, _AXES, _PROJ, _RELAXED, _WDIAG, _LVC, _M, _D, _CONSTS = range(15)
_NCONSTS = 15  # the length of c3bf.batch.filter._numba_consts (checked in pack_constants)
_BASE = _CONSTS + _NCONSTS  # then lo (m), hi (m), W (m*m), model extras

#: columns of the terms buffer (then Lg_h (m), dh/dp (d), dh/dv (d), p (d), v (d))
T_H, T_LF, T_B, T_FLAGS, T_R, T_RES = range(6)
T_LG = 6

_JIT = dict(cache=True, fastmath=False, error_model="numpy", nogil=True)


def pack_constants(model_kind: int, model_param: float, barrier_kind: int, barrier_param: float, gamma: float,
                   robot_radius: float, margin: float, needs_axes: bool, projects: bool, relaxed: bool,
                   w_diag: bool, compiled_fallback: bool, m: int, d: int,
                   consts: np.ndarray, lo: np.ndarray, hi: np.ndarray, W: np.ndarray,
                   extras: np.ndarray) -> np.ndarray:
    """The per-filter constants of :func:`filter_one` in one float vector (layout in the module source)."""
    head = [model_kind, model_param, barrier_kind, barrier_param, gamma, robot_radius, margin, float(needs_axes),
            float(projects), float(relaxed), float(w_diag), float(compiled_fallback), m, d]
    if consts.shape != (_NCONSTS,):  # the kernel reads the constants at fixed offsets
        raise ValueError(f"pack_constants: expected {_NCONSTS} kernel constants, got {consts.shape[0]}")
    parts = [np.array(head, dtype=float), consts, lo, hi, W.reshape(-1), extras]
    return np.ascontiguousarray(np.concatenate(parts), dtype=float)


def quadrotor_extras(model) -> np.ndarray:
    """Constants of the quadrotor kinematics: ``l, g``, ``K`` (3, 4) row-major, ``I`` (3), ``I^-1`` (3).

    ``K = e_3 1^T / m + l d(\\dot\\omega \\times e_3)/du`` (the body-frame input map of ``dv_v/dt``)."""
    p = model.params
    return np.concatenate([[float(p.l), float(p.g)], np.asarray(model._accel_input_body, dtype=float).reshape(-1),
                           np.asarray(model.I, dtype=float), np.asarray(model.I_inv, dtype=float)])


@njit(**_JIT)
def _kinematics(P, base, x, pos, vel, a0, BV, BP):
    """The model's reference-point kinematics into ``pos, vel, a0`` (d), ``BV, BP`` (d, m); returns has ``B_p``.

    ``dp_v/dt = v_v + B_p u``, ``dv_v/dt = a_0 + B_v u`` (notes section 2), as the models' ``point``.
    """
    kind = int(P[_MK])
    if kind == QUADROTOR:  # p_v = x + l R e3: as Quadrotor.point
        l, g = P[base], P[base + 1]
        k0 = base + 2
        i0 = base + 14
        cf, sf = math.cos(x[6]), math.sin(x[6])
        ct, st = math.cos(x[7]), math.sin(x[7])
        cp, sp = math.cos(x[8]), math.sin(x[8])
        r00, r01, r02 = cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf
        r10, r11, r12 = sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf
        r20, r21, r22 = -st, ct * sf, ct * cf
        w0, w1, w2 = x[9], x[10], x[11]
        b0, b1, b2 = P[i0] * w0, P[i0 + 1] * w1, P[i0 + 2] * w2
        d0 = -P[i0 + 3] * (w1 * b2 - w2 * b1)
        d1 = -P[i0 + 4] * (w2 * b0 - w0 * b2)
        q0 = w1 * 0.0 - w2 * -w0 + d1
        q1 = w2 * w1 - w0 * 0.0 - d0
        q2 = w0 * -w0 - w1 * w1
        a0[0] = l * (r00 * q0 + r01 * q1 + r02 * q2)
        a0[1] = l * (r10 * q0 + r11 * q1 + r12 * q2)
        a0[2] = l * (r20 * q0 + r21 * q1 + r22 * q2) - g
        for q in range(4):
            c0, c1, c2 = P[k0 + q], P[k0 + 4 + q], P[k0 + 8 + q]
            BV[0, q] = r00 * c0 + r01 * c1 + r02 * c2
            BV[1, q] = r10 * c0 + r11 * c1 + r12 * c2
            BV[2, q] = r20 * c0 + r21 * c1 + r22 * c2
        pos[0], pos[1], pos[2] = x[0] + l * r02, x[1] + l * r12, x[2] + l * r22
        vel[0] = x[3] + l * (r00 * w1 - r01 * w0)
        vel[1] = x[4] + l * (r10 * w1 - r11 * w0)
        vel[2] = x[5] + l * (r20 * w1 - r21 * w0)
        return False
    if kind == POINT3D:
        for k in range(3):
            pos[k] = x[k]
            vel[k] = x[3 + k]
            a0[k] = 0.0
            for q in range(3):
                BV[k, q] = 1.0 if k == q else 0.0
        return False
    px, py, wx, wy, ax, ay, b00, b01, b10, b11, c00, c01, c10, c11, has_bp = rows.point(kind, P[_MP], x)
    pos[0], pos[1], vel[0], vel[1], a0[0], a0[1] = px, py, wx, wy, ax, ay
    BV[0, 0], BV[0, 1], BV[1, 0], BV[1, 1] = b00, b01, b10, b11
    BP[0, 0], BP[0, 1], BP[1, 0], BP[1, 1] = c00, c01, c10, c11
    return has_bp


@njit(**_JIT)
def closed_form_into(w, u_ref, a, b, lo, hi, u, ts):
    """:func:`c3bf.qp.closed_form.closed_form` compiled (same operations, same order): writes ``u``.

    ``min (u - u_ref)^T diag(w) (u - u_ref)`` s.t. ``a^T u >= b``, ``lo <= u <= hi`` (``+-inf`` for a
    missing bound): ``u(t) = clip(u_ref + t W^{-1} a)`` with the multiplier ``t >= 0`` found on the
    segment of the piecewise-linear ``phi(t) = a^T u(t)`` that crosses ``b``.  Returns OPTIMAL, or
    INFEASIBLE with the box point maximising ``a^T u``.  Scratch ``ts`` (2 m,).
    """
    m = u_ref.shape[0]
    phi0 = 0.0
    for i in range(m):
        ri = u_ref[i]
        ui = lo[i] if ri < lo[i] else (hi[i] if ri > hi[i] else ri)
        u[i] = ui
        phi0 += a[i] * ui
    if phi0 >= b:
        return OPTIMAL
    phi = 0.0
    den = 0.0
    for i in range(m):
        phi += a[i] * u_ref[i]
        den += a[i] * (a[i] / w[i])
    if den > 0.0:
        t = (b - phi) / den
        if t >= 0.0:
            inside = True
            for i in range(m):
                e = u_ref[i] + (a[i] / w[i]) * t
                if e < lo[i] or e > hi[i]:
                    inside = False
            if inside:
                for i in range(m):
                    u[i] = u_ref[i] + (a[i] / w[i]) * t
                return OPTIMAL
    phimax = 0.0
    for i in range(m):  # u holds clip(u_ref)
        e = hi[i] if a[i] > 0.0 else (lo[i] if a[i] < 0.0 else u[i])
        phimax += a[i] * e
    if phimax < b:
        for i in range(m):
            u[i] = hi[i] if a[i] > 0.0 else (lo[i] if a[i] < 0.0 else u[i])
        return INFEASIBLE
    nt = 0
    for i in range(m):
        di = a[i] / w[i]
        if di != 0.0:
            t1 = (hi[i] - u_ref[i]) / di
            t2 = (lo[i] - u_ref[i]) / di
            if t1 >= 0.0 and t1 - t1 == 0.0:
                ts[nt] = t1
                nt += 1
            if t2 >= 0.0 and t2 - t2 == 0.0:
                ts[nt] = t2
                nt += 1
    ts[:nt].sort()
    prev_t = 0.0
    prev_phi = phi0
    for k in range(nt):
        t = ts[k]
        phi = 0.0
        for i in range(m):
            e = u_ref[i] + t * (a[i] / w[i])
            phi += a[i] * (lo[i] if e < lo[i] else (hi[i] if e > hi[i] else e))
        if phi >= b:
            lam = prev_t + (t - prev_t) * (b - prev_phi) / (phi - prev_phi) if phi > prev_phi else t
            for i in range(m):
                e = u_ref[i] + lam * (a[i] / w[i])
                u[i] = lo[i] if e < lo[i] else (hi[i] if e > hi[i] else e)
            return OPTIMAL
        prev_t = t
        prev_phi = phi
    for i in range(m):
        u[i] = hi[i] if a[i] > 0.0 else (lo[i] if a[i] < 0.0 else u[i])
    return OPTIMAL


@njit(**_JIT)
def filter_one(P, x, u_ref, obs, u, T):
    """One filter step: writes ``u`` (m,) and the terms of the ``N = obs.shape[0]`` obstacles into ``T``.

    ``obs`` row ``j``: centre (d), velocity (d), radius before inflation (the enclosing radius of an
    unprojected cylinder), then the semi-axes (d) if the barrier reads them, then the unit axis (d;
    zeros: no projection) if the barrier projects cylinders.  ``T`` row ``j``: ``h, L_f h, b, flags,
    r, residual, L_g h (m), dh/dp (d), dh/dv (d), p (d), v (d)``.  Returns a code: OPTIMAL,
    INFEASIBLE (the closed form's infeasible answer, or an ``optimal`` answer violating a constraint by
    more than ``FEAS_TOL (1 + |b_j|)``), ERROR (non-finite ``u``; replaced by ``clip(u_ref)``), each
    plus ACTIVE_SET or CLOSED_FORM when a QP was solved (one obstacle and diagonal ``W``: the closed
    form), plus MODIFIED when ``u != u_ref``; or NEEDS_CALLER, DEFER (module docstring).
    """
    m = int(P[_M])
    d = int(P[_D])
    N = obs.shape[0]
    rr = P[_RR]
    mg = P[_MG]
    gamma = P[_GAM]
    bkind = int(P[_BK])
    bparam = P[_BP]
    has_axes = P[_AXES] != 0.0
    has_proj = P[_PROJ] != 0.0
    consts = P[_CONSTS:_CONSTS + _NCONSTS]
    lo = P[_BASE:_BASE + m]
    hi = P[_BASE + m:_BASE + 2 * m]
    W = P[_BASE + 2 * m:_BASE + 2 * m + m * m].reshape((m, m))
    extras = _BASE + 2 * m + m * m
    pos = np.empty(d)
    vel = np.empty(d)
    a0 = np.empty(d)
    BV = np.empty((d, m))
    BP = np.empty((d, m))
    has_bp = _kinematics(P, extras, x, pos, vel, a0, BV, BP)
    G = np.empty((max(N, 1), m))
    g = np.empty(max(N, 1))
    pq = np.empty(d)
    vq = np.empty(d)
    hp = np.empty(d)
    hv = np.empty(d)
    ax = np.empty(d)
    nvec = np.empty(d)
    noin = consts[rows._NOIN]
    c_ax = 2 * d + 1
    c_axis = c_ax + (d if has_axes else 0)
    o_hp = T_LG + m
    o_hv = o_hp + d
    o_p = o_hv + d
    o_v = o_p + d
    finite = True
    for k in range(x.shape[0]):
        if not math.isfinite(x[k]):
            finite = False
    for q in range(m):
        if not math.isfinite(u_ref[q]):
            finite = False
    for j in range(N):
        for k in range(obs.shape[1]):
            if not math.isfinite(obs[j, k]):
                finite = False
        r = obs[j, 2 * d] + rr + mg
        proj = False
        for k in range(d):
            pq[k] = obs[j, k] - pos[k]
            vq[k] = obs[j, d + k] - vel[k]
            T[j, o_p + k] = pq[k]
            T[j, o_v + k] = vq[k]
            ax[k] = obs[j, c_ax + k] + rr + mg if has_axes else r
            nvec[k] = obs[j, c_axis + k] if has_proj else 0.0
            if nvec[k] != 0.0:
                proj = True
        if proj:
            rows._project(nvec, pq)
            rows._project(nvec, vq)
        hh, fl = rows.barrier_nd(bkind, bparam, pq, vq, r, ax, consts, hp, hv)
        if proj:
            rows._project(nvec, hp)
            rows._project(nvec, hv)
        lf = 0.0
        la = 0.0
        sc = 0.0
        for k in range(d):
            lf += hp[k] * T[j, o_v + k]
            la += hv[k] * a0[k]
            sc += abs(hp[k]) + abs(hv[k])
            T[j, o_hp + k] = hp[k]
            T[j, o_hv + k] = hv[k]
        lf = lf - la
        gmax = 0.0
        for q in range(m):
            gv = 0.0
            for k in range(d):
                gv += hv[k] * BV[k, q]
            gq = -gv
            if has_bp:
                gp = 0.0
                for k in range(d):
                    gp += hp[k] * BP[k, q]
                gq = gq - gp
            G[j, q] = gq
            T[j, T_LG + q] = gq
            if abs(gq) > gmax:
                gmax = abs(gq)
        if gmax <= noin * (sc + 1e-300):
            fl |= 8
        bj = -(lf + gamma * hh)
        g[j] = bj
        T[j, T_H] = hh
        T[j, T_LF] = lf
        T[j, T_B] = bj
        T[j, T_FLAGS] = fl
        T[j, T_R] = r
    if not finite:
        return DEFER
    if N == 0:
        code = OPTIMAL
        for q in range(m):
            u[q] = min(max(u_ref[q], lo[q]), hi[q])
            if u[q] != u_ref[q]:
                code = OPTIMAL + MODIFIED
        return code
    if P[_RELAXED] != 0.0:
        return NEEDS_CALLER
    if N == 1 and P[_WDIAG] != 0.0:  # the closed form, as the QP stage (its infeasible answer included)
        w = np.empty(m)
        for q in range(m):
            w[q] = W[q, q]
        code = closed_form_into(w, u_ref, G[0], g[0], lo, hi, u, np.empty(2 * m))
    else:
        mult = np.empty(N)
        st = compiled_qp.solve_qp_into(W, u_ref, G[:N], g[:N], lo, hi, consts[rows._LV_FREL],
                                       consts[rows._LV_DEP], rows._lv_max_iter(N, m), u, mult)
        if st == INFEASIBLE and P[_LVC] != 0.0:  # fallback="exact": the compiled least-violating input
            st = compiled_qp.least_violation_into(W, u_ref, G[:N], g[:N], lo, hi, consts[rows._LV_FREL],
                                                  consts[rows._LV_DEP], rows._lv_max_iter(N, m), u)
            if st != INFEASIBLE:
                return NEEDS_CALLER
            clearly_infeasible = False
            for j in range(N):
                res = -g[j]
                for q in range(m):
                    res += G[j, q] * u[q]
                if -res > LV_HANDBACK_TOL * (1.0 + abs(g[j])):
                    clearly_infeasible = True
            if not clearly_infeasible:  # (nearly) feasible after all: DAQP decides, as in the QP stage
                return NEEDS_CALLER
            code = INFEASIBLE
        elif st != OPTIMAL:
            return NEEDS_CALLER
        else:
            code = OPTIMAL
    solver = CLOSED_FORM if N == 1 and P[_WDIAG] != 0.0 else ACTIVE_SET
    for q in range(m):
        if not math.isfinite(u[q]):
            code = ERROR
    if code == ERROR:
        for q in range(m):
            u[q] = min(max(u_ref[q], lo[q]), hi[q])
    ftol = consts[rows._FTOL]
    for j in range(N):
        res = 0.0
        for q in range(m):
            res += G[j, q] * u[q]
        res = res - g[j]
        T[j, T_RES] = res
        if code == OPTIMAL and -res > ftol * (1.0 + abs(g[j])):
            code = INFEASIBLE
    for q in range(m):
        if u[q] != u_ref[q]:
            return code + solver + MODIFIED
    return code + solver
