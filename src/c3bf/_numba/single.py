"""Compiled single call of :class:`c3bf.SafetyFilter` (numba; optional extra ``fast``).

One entry point, :func:`filter_one`, evaluates one filter step (paper eq. 10)

.. math::

    u^* = \\arg\\min_u (u - u_{ref})^T W (u - u_{ref})
    \\ \\text{s.t.}\\ L_g h_j u \\ge b_j = -(L_f h_j + \\gamma h_j),\\ u_{min} \\le u \\le u_{max},

for one state with few, pre-packed arguments: the per-filter constants in
one float vector (:func:`pack_constants`, built once per filter), the state,
the reference input, one ``(N, k)`` array of obstacle data, two output
buffers and a workspace (:func:`workspace`, built once per filter) that every
scratch array of the step is a part of (every array of the step is a borrowed view: no reference counting).  It follows the same laws as the NumPy core, row kernels shared with
the batched filter (:mod:`c3bf.batch._kernels`): the model's reference-point
kinematics (``p_v, v_v, a_0, B_v, B_p``), per obstacle ``p = c - p_v``,
``v = c_dot - v_v`` (projected by ``P = I - n n^T`` for cylinders the
barrier projects), the barrier's ``h, dh/dp, dh/dv`` and flags,

.. math::

    L_f h = \\langle \\partial_p h, v\\rangle - \\langle \\partial_v h, a_0\\rangle, \\qquad
    L_g h = -\\partial_p h^T B_p - \\partial_v h^T B_v,

the model's state-limit rows (:mod:`c3bf._numba.limits`: a tightened box and hard rows, as
:meth:`c3bf.filter.single._StepSolver.limit_data`), and the QP by the closed form or the compiled
dual active-set solver (:func:`c3bf._numba.qp.solve_qp_into`) on rows scaled as
:func:`c3bf.qp.scaling.rescale_rows`, then the final-status rule of
:func:`c3bf.filter.info.finish_step` (:func:`c3bf.batch._kernels.finish_row_general`, shared with the
batched kernels) and the limit check, all inside the kernel.  A step the kernel does not finish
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

from c3bf._numba import limits
from c3bf._numba import qp as compiled_qp
from c3bf._numba import views
from c3bf.batch import _kernels as rows
from c3bf.filter.info import ACTIVE_TOL

closed_form_into = compiled_qp.closed_form_into  # its home is c3bf._numba.qp (the batched kernels use it too)

#: model kinds (0-2 as :class:`c3bf.batch.filter.ModelKind`)
UNICYCLE, BICYCLE, POINT2D, POINT3D, QUADROTOR = rows.UNICYCLE, rows.BICYCLE, rows.POINT2D, 3, 4
BICYCLE_STEER = 5  #: extras ``l_f, l_r``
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
_MK, _MP, _BK, _BP, _GAM, _RR, _MG, _AXES, _PROJ, _RELAXED, _WDIAG, _LVC, _M, _D, _OFF_U, _OFF_L, _CONSTS = range(17)
_NCONSTS = 15  # the length of c3bf.batch.filter._numba_consts (checked in pack_constants)
_BASE = _CONSTS + _NCONSTS  # then lo (m), hi (m), W (m*m), model extras; umin (m), umax (m) at _OFF_U; limits at _OFF_L

#: columns of the terms buffer (then Lg_h (m), dh/dp (d), dh/dv (d), p (d), v (d))
T_H, T_LF, T_B, T_FLAGS, T_R, T_RES = range(6)
T_LG = 6
#: columns of the limit buffer: the residual ``A_l u - b_l`` and ``b_l`` of each limit row (model order)
L_RES, L_B = 0, 1

_JIT = dict(cache=True, fastmath=False, error_model="numpy", nogil=True)
#: the small helpers are inlined into filter_one (a call of a separately compiled function passes each array
#: argument with its reference counting: that, not the arithmetic, was most of a one-obstacle step)
_INL = dict(_JIT, inline="always")
_closed_form = njit(**_INL)(compiled_qp.closed_form_into.py_func)
_limit_rows = njit(**_INL)(limits.limit_rows_into.py_func)
_tighten = njit(**_INL)(limits.tighten_into.py_func)


def pack_constants(model_kind: int, model_param: float, barrier_kind: int, barrier_param: float, gamma: float,
                   robot_radius: float, margin: float, needs_axes: bool, projects: bool, relaxed: bool,
                   w_diag: bool, compiled_fallback: bool, m: int, d: int,
                   consts: np.ndarray, lo: np.ndarray, hi: np.ndarray, W: np.ndarray,
                   extras: np.ndarray, umin: np.ndarray | None = None, umax: np.ndarray | None = None,
                   limits: np.ndarray | None = None) -> np.ndarray:
    """The per-filter constants of :func:`filter_one` in one float vector (layout in the module source).

    ``lo, hi`` the QP's box (``+-INF`` for a missing bound), ``umin, umax`` the input bounds as given
    (``+-inf``; default ``lo, hi``) that the final status check uses, ``limits`` the packed limit rows
    (:func:`c3bf._numba.limits.pack_limits`; default none).
    """
    umin = lo if umin is None else umin
    umax = hi if umax is None else umax
    limits = np.zeros(1) if limits is None else limits
    if consts.shape != (_NCONSTS,):  # the kernel reads the constants at fixed offsets
        raise ValueError(f"pack_constants: expected {_NCONSTS} kernel constants, got {consts.shape[0]}")
    off_u = _BASE + 2 * m + m * m + extras.shape[0]
    off_l = off_u + 2 * m
    head = [model_kind, model_param, barrier_kind, barrier_param, gamma, robot_radius, margin, float(needs_axes),
            float(projects), float(relaxed), float(w_diag), float(compiled_fallback), m, d, off_u, off_l]
    parts = [np.array(head, dtype=float), consts, lo, hi, W.reshape(-1), extras, umin, umax, limits]
    return np.ascontiguousarray(np.concatenate(parts), dtype=float)


def quadrotor_extras(model) -> np.ndarray:
    """Constants of the quadrotor kinematics: ``l, g``, ``K`` (3, 4) row-major, ``I`` (3), ``I^-1`` (3).

    ``K = e_3 1^T / m + l d(\\dot\\omega \\times e_3)/du`` (the body-frame input map of ``dv_v/dt``)."""
    p = model.params
    return np.concatenate([[float(p.l), float(p.g)], np.asarray(model._accel_input_body, dtype=float).reshape(-1),
                           np.asarray(model.I, dtype=float), np.asarray(model.I_inv, dtype=float)])


@njit(**_INL)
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
    if kind == BICYCLE_STEER:  # the CoM and its true velocity v (cos psi, sin psi): as BicycleSteer.point
        lf, lr = P[base], P[base + 1]
        L = lf + lr
        sd, cd = math.sin(x[4]), math.cos(x[4])
        beta = math.atan2(lr * sd, L * cd)  # slip angle beta(delta) and beta'(delta)
        dbeta = lr * L / (L * L * cd * cd + lr * lr * sd * sd)
        c, s = math.cos(x[2] + beta), math.sin(x[2] + beta)
        v = x[3]
        k, w = v * v * math.sin(beta) / lr, v * dbeta
        pos[0], pos[1], vel[0], vel[1], a0[0], a0[1] = x[0], x[1], v * c, v * s, -k * s, k * c
        BV[0, 0], BV[0, 1], BV[1, 0], BV[1, 1] = c, -w * s, s, w * c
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


#: rows of the limit buffer ``LR`` at the head of the workspace: ``A_l u - b_l`` and ``b_l`` per limit row
LR_ROWS = limits.MAX_ROWS
#: floats per obstacle of the obstacle block that :func:`filter_one_arrays` builds in the workspace (the
#: widest row: centre, velocity, radius, semi-axes, axis)
_OBS_COLS = 4  # times d, plus 1

_borrow = views.borrow  # a view without reference counting (c3bf._numba.views): every array of the step is one
_keep = views.keep
_view = views.view  # a borrowed C-order view at an element offset, without numba's reshape routine


@njit(**_JIT)
def workspace_sizes(m, d, n_max):
    """Lengths ``(floats, ints)`` of the workspace of :func:`filter_one` for ``m`` inputs, dimension ``d`` and up
    to ``n_max`` obstacles; allocated once per filter (:func:`workspace`) and reused by every call."""
    K = n_max + LR_ROWS
    lf, li = compiled_qp._lv_work_sizes(m, K)
    fixed = 4 * LR_ROWS + 11 * d + 2 * d * m + (2 * LR_ROWS + 6) * m
    return fixed + n_max * (m + 3 + _OBS_COLS * d + 1) + K * (m + 2) + lf, li + n_max + 2


def workspace(m: int, d: int, n_max: int) -> tuple[np.ndarray, np.ndarray]:
    """The reusable workspace ``(WS, IWS)`` of :func:`filter_one`; ``WS[:2 LR_ROWS]`` is the limit buffer."""
    nf, ni = workspace_sizes(m, d, n_max)
    return np.zeros(nf), np.zeros(ni, dtype=np.int64)


@njit(**_INL)
def _planar_pair(bkind, bparam, consts, gamma, p0, p1, v0, v1, r, e0, e1, a00, a01, b00, b01, b10, b11, c00, c01,
                 c10, c11, has_bp):
    """:func:`c3bf.batch._kernels.pair_terms` for ``d = m = 2`` without projection, on scalars.

    The barrier of :func:`c3bf.batch._kernels.barrier` (``h``, ``dh/dp``, ``dh/dv``, flags), then
    ``L_f h = <dh/dp, v> - <dh/dv, a_0>``, ``L_g h = -dh/dv^T B_v - dh/dp^T B_p``, the ``no_input`` flag and
    the rules of :func:`c3bf.filter.info.prepare_terms`, in the operations and order of ``pair_terms``
    (the same bits: tests/test_single_kernel_speedpath.py).  Returns
    ``(h, L_f h, b, flags, usable, dh/dp_0, dh/dp_1, dh/dv_0, dh/dv_1, L_g h_0, L_g h_1)``.
    """
    hh, hp0, hp1, hv0, hv1, fl = rows.barrier(bkind, bparam, p0, p1, v0, v1, r, e0, e1, consts)
    lf = (0.0 + hp0 * v0) + hp1 * v1  # pair_terms' sums start at 0.0 (the sign of a zero sum kept)
    la = (0.0 + hv0 * a00) + hv1 * a01
    sc_p = (0.0 + abs(hp0)) + abs(hp1)
    sc_v = (0.0 + abs(hv0)) + abs(hv1)
    lf = lf - la
    g0 = -((0.0 + hv0 * b00) + hv1 * b10)
    g1 = -((0.0 + hv0 * b01) + hv1 * b11)
    if has_bp:
        g0 = g0 - ((0.0 + hp0 * c00) + hp1 * c10)
        g1 = g1 - ((0.0 + hp0 * c01) + hp1 * c11)
    gsum = (0.0 + g0) + g1
    gmax = 0.0
    if abs(g0) > gmax:
        gmax = abs(g0)
    if abs(g1) > gmax:
        gmax = abs(g1)
    if gmax <= consts[rows._NOIN] * (sc_p + sc_v + 1e-300):
        fl |= 8
    bj = -(lf + gamma * hh)
    usable = (hh + lf + bj + gmax) * 0.0 == 0.0 and gsum * 0.0 == 0.0 and not abs(r) > rows.MAGNITUDE_MAX
    if (abs(p0) > rows.MAGNITUDE_MAX or abs(v0) > rows.MAGNITUDE_MAX or abs(p1) > rows.MAGNITUDE_MAX
            or abs(v1) > rows.MAGNITUDE_MAX):
        usable = False
    thr = rows.LG_NOISE_REL * gmax
    if abs(g0) <= thr:  # rounding noise carries no constraint
        g0 = 0.0
    if abs(g1) <= thr:
        g1 = 0.0
    return hh, lf, bj, fl, usable, hp0, hp1, hv0, hv1, g0, g1


@njit(**_INL)
def _put_head(T, j, hh, lf, bj, fl, r):
    """Row ``j`` of the terms buffer: its scalar head ``h, L_f h, b, flags, r`` (columns ``T_H`` ... ``T_R``)."""
    T[j, T_H] = hh
    T[j, T_LF] = lf
    T[j, T_B] = bj
    T[j, T_FLAGS] = fl
    T[j, T_R] = r


@njit(**_INL)
def _step(P, x, u_ref, obs, u, T, WS, IWS):
    """The body of :func:`filter_one` on borrowed arrays (:func:`c3bf._numba.views.borrow`: no reference
    counting of the ~30 views carved from the workspace); the caller checked the workspace's size."""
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
    consts = _view(P, _CONSTS, (_NCONSTS,))
    lo = _view(P, _BASE, (m,))
    hi = _view(P, _BASE + m, (m,))
    W = _view(P, _BASE + 2 * m, (m, m))
    extras = _BASE + 2 * m + m * m
    off_u = int(P[_OFF_U])
    umin = _view(P, off_u, (m,))
    umax = _view(P, off_u + m, (m,))
    off_l = int(P[_OFF_L])
    LV = _view(P, off_l, (P.shape[0] - off_l,))
    for k in range(x.shape[0]):
        if not math.isfinite(x[k]):
            return DEFER
    for q in range(m):
        if not math.isfinite(u_ref[q]):
            return DEFER
    # the scratch arrays, carved from the workspace in the order of workspace_sizes
    o = 2 * LR_ROWS + N * (_OBS_COLS * d + 1)  # after the limit buffer and filter_one_arrays' obstacle block
    pos = _view(WS, o, (d,))
    vel = _view(WS, o + d, (d,))
    a0 = _view(WS, o + 2 * d, (d,))
    pq = _view(WS, o + 3 * d, (d,))
    vq = _view(WS, o + 4 * d, (d,))
    hp = _view(WS, o + 5 * d, (d,))
    hv = _view(WS, o + 6 * d, (d,))
    ax = _view(WS, o + 7 * d, (d,))
    nvec = _view(WS, o + 8 * d, (d,))
    pp = _view(WS, o + 9 * d, (d,))
    vp = _view(WS, o + 10 * d, (d,))
    o += 11 * d
    BV = _view(WS, o, (d, m))
    BP = _view(WS, o + d * m, (d, m))
    o += 2 * d * m
    lgv = _view(WS, o, (m,))
    lo2 = _view(WS, o + m, (m,))
    hi2 = _view(WS, o + 2 * m, (m,))
    w = _view(WS, o + 3 * m, (m,))
    ts = _view(WS, o + 4 * m, (2 * m,))
    o += 6 * m
    LA = _view(WS, o, (LR_ROWS, m))
    RA = _view(WS, o + LR_ROWS * m, (LR_ROWS, m))
    o += 2 * LR_ROWS * m
    Lb = _view(WS, o, (LR_ROWS,))
    Rb = _view(WS, o + LR_ROWS, (LR_ROWS,))
    o += 2 * LR_ROWS
    G = _view(WS, o, (N, m))
    o += N * m
    g = _view(WS, o, (N,))
    residual = _view(WS, o + N, (1, N))
    slack = _view(WS, o + 2 * N, (1, N))
    o += 3 * N
    has_bp = _kinematics(P, extras, x, pos, vel, a0, BV, BP)
    c_ax = 2 * d + 1
    c_axis = c_ax + (d if has_axes else 0)
    ncols = obs.shape[1]
    o_hp = T_LG + m
    o_hv = o_hp + d
    o_p = o_hv + d
    o_v = o_p + d
    usable = True
    bad = 0.0  # sum of value * 0 over the obstacle block: NaN if a value is not finite
    if d == 2 and m == 2 and not has_proj:  # planar: the scalar barrier of the batched planar kernel
        px, py, wx, wy, a00, a01 = pos[0], pos[1], vel[0], vel[1], a0[0], a0[1]
        b00, b01, b10, b11 = BV[0, 0], BV[0, 1], BV[1, 0], BV[1, 1]
        c00, c01, c10, c11 = 0.0, 0.0, 0.0, 0.0
        if has_bp:
            c00, c01, c10, c11 = BP[0, 0], BP[0, 1], BP[1, 0], BP[1, 1]
        for j in range(N):
            for k in range(ncols):
                bad += obs[j, k] * 0.0
            r = obs[j, 4] + rr + mg
            e0, e1 = r, r
            if has_axes:
                e0 = obs[j, c_ax] + rr + mg
                e1 = obs[j, c_ax + 1] + rr + mg
            p0 = obs[j, 0] - px
            p1 = obs[j, 1] - py
            v0 = obs[j, 2] - wx
            v1 = obs[j, 3] - wy
            hh, lf, bj, fl, ok, hp0, hp1, hv0, hv1, g0, g1 = _planar_pair(
                bkind, bparam, consts, gamma, p0, p1, v0, v1, r, e0, e1, a00, a01, b00, b01, b10, b11, c00, c01, c10,
                c11, has_bp)
            if not ok:  # c3bf.filter.info.prepare_terms: non-finite or overflowing terms are refused
                usable = False
            _put_head(T, j, hh, lf, bj, fl, r)
            T[j, T_LG] = g0
            T[j, T_LG + 1] = g1
            T[j, o_hp] = hp0
            T[j, o_hp + 1] = hp1
            T[j, o_hv] = hv0
            T[j, o_hv + 1] = hv1
            T[j, o_p] = p0
            T[j, o_p + 1] = p1
            T[j, o_v] = v0
            T[j, o_v + 1] = v1
            G[j, 0] = g0
            G[j, 1] = g1
            g[j] = bj
    else:
        tc = T.shape[1]
        for j in range(N):
            for k in range(ncols):
                bad += obs[j, k] * 0.0
            r = obs[j, 2 * d] + rr + mg
            row = j * tc  # the pair's terms are written in place: p, v, dh/dp, dh/dv, L_g h are views of T's row
            pj = _view(T, row + o_p, (d,))
            vj = _view(T, row + o_v, (d,))
            proj = False
            for k in range(d):
                pj[k] = obs[j, k] - pos[k]
                vj[k] = obs[j, d + k] - vel[k]
                ax[k] = obs[j, c_ax + k] + rr + mg if has_axes else r
                nvec[k] = obs[j, c_axis + k] if has_proj else 0.0
                if nvec[k] != 0.0:
                    proj = True
            lg = _view(T, row + T_LG, (m,))
            hh, lf, bj, fl, ok = rows.pair_terms(bkind, bparam, consts, gamma, pj, vj, r, ax, nvec, proj, a0, BV,
                                                 BP, has_bp, pp, vp, _view(T, row + o_hp, (d,)),
                                                 _view(T, row + o_hv, (d,)), lg)
            if not ok:  # c3bf.filter.info.prepare_terms: non-finite or overflowing terms are refused
                usable = False
            for q in range(m):
                G[j, q] = lg[q]
            g[j] = bj
            _put_head(T, j, hh, lf, bj, fl, r)
    if not bad == 0.0:  # an obstacle value not finite: the caller's reference path decides (it raises)
        return DEFER
    if not usable:  # refused (status "error"): the QP stage reports it with the terms as given
        return NEEDS_CALLER
    # the limit rows, split as _StepSolver.limit_data: a tightened box lo2, hi2 and the QP rows RA u >= Rb
    L = 0
    n_lim = 0
    n_gen = 0
    if int(LV[0]) != limits.NONE:
        for l in range(LR_ROWS):
            Lb[l] = 0.0
            for q in range(m):
                LA[l, q] = 0.0
        L = _limit_rows(LV, x, vel, a0, BV, P[extras + 14:extras + 17], P[extras + 17:extras + 20], LA, Lb)
    if L > 0:
        n_lim, n_gen = _tighten(LA, Lb, L, umin, umax, lo2, hi2, RA, Rb)
    else:
        for q in range(m):
            lo2[q] = lo[q]
            hi2[q] = hi[q]
    solver = 0
    if N == 0 and n_gen == 0:
        code = OPTIMAL
        for q in range(m):
            if L > 0:
                u[q] = min(max(u_ref[q], lo2[q]), hi2[q])
            else:
                u[q] = min(max(u_ref[q], umin[q]), umax[q])
    elif P[_RELAXED] != 0.0:
        return NEEDS_CALLER
    elif N == 1 and P[_WDIAG] != 0.0 and n_gen == 0:  # the closed form, as the QP stage (its infeasible answer too)
        for q in range(m):
            w[q] = W[q, q]
        code = _closed_form(w, u_ref, _view(G, 0, (m,)), g[0], lo2, hi2, u, ts)
        solver = CLOSED_FORM
    else:
        K = N + n_lim
        Gs = _view(WS, o, (K, m))
        o += K * m
        gs = _view(WS, o, (K,))
        mult = _view(WS, o + K, (K,))
        o += 2 * K
        fws = _view(WS, o, (WS.shape[0] - o,))
        for j in range(N):
            rows.scale_row(G, g, j, m, Gs, gs)
        for j in range(n_lim):
            for q in range(m):
                Gs[N + j, q] = RA[j, q]
            gs[N + j] = Rb[j]
        st = compiled_qp.solve_qp_ws(W, u_ref, Gs, gs, lo, hi, consts[rows._LV_FREL], consts[rows._LV_DEP],
                                     rows._lv_max_iter(K, m), u, mult, fws, IWS)
        solver = ACTIVE_SET
        if st == INFEASIBLE and P[_LVC] != 0.0 and N > 0 and n_gen == 0:
            # fallback="exact": the compiled least-violating input of the obstacle rows in the tightened box
            st = compiled_qp.least_violation_ws(W, u_ref, _view(Gs, 0, (N, m)), _view(gs, 0, (N,)), lo2, hi2, consts[rows._LV_FREL],
                                                consts[rows._LV_DEP], rows._lv_max_iter(N, m), u, fws, IWS)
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
    # c3bf.filter.info.finish_step: the batched kernels' rule (batch._kernels.finish_row_general) on one row
    code1 = _view(IWS, 0, (1,))
    modified = _view(IWS, 1, (1,))
    active = _view(IWS, 2, (1, N))
    code1[0] = code
    rows.finish_row_general(0, _view(u_ref, 0, (1, m)), _view(G, 0, (1, N, m)), _view(g, 0, (1, N)), umin, umax,
                            False, consts[rows._FTOL], _view(u, 0, (1, m)), code1, residual, active, slack, modified)
    code = code1[0]
    for j in range(N):
        T[j, T_RES] = residual[0, j]
    ftol = consts[rows._FTOL]
    for l in range(L):  # the limit rows as the model gives them: a violated one makes the step infeasible
        rl = 0.0
        for q in range(m):
            rl += LA[l, q] * u[q]
        rl = rl - Lb[l]
        WS[2 * l + L_RES] = rl
        WS[2 * l + L_B] = Lb[l]
        if code == OPTIMAL and rl <= ACTIVE_TOL * (1.0 + abs(Lb[l])) and -rl > ftol * (1.0 + abs(Lb[l])):
            code = INFEASIBLE
    for q in range(m):
        if u[q] != u_ref[q]:
            return code + solver + MODIFIED
    return code + solver


@njit(**_JIT)
def filter_one(P, x, u_ref, obs, u, T, WS, IWS):
    """One filter step: writes ``u`` (m,), the terms of the ``N = obs.shape[0]`` obstacles into ``T`` and
    the limit rows' residuals into the head of the workspace ``WS``.

    ``obs`` row ``j``: centre (d), velocity (d), radius before inflation (the enclosing radius of an
    unprojected cylinder), then the semi-axes (d) if the barrier reads them, then the unit axis (d;
    zeros: no projection) if the barrier projects cylinders.  ``T`` row ``j``: ``h, L_f h, b, flags,
    r, residual, L_g h (m), dh/dp (d), dh/dv (d), p (d), v (d)``; ``WS[:2 LR_ROWS]`` viewed as
    ``(LR_ROWS, 2)``, row ``l``: ``A_l u - b_l, b_l`` of the model's limit rows (:mod:`c3bf._numba.limits`).
    ``WS``, ``IWS``: the workspace of :func:`workspace` (every scratch array of the step is a slice of it,
    so the call allocates nothing); one too small for ``N`` returns DEFER.

    The QP stage follows :class:`c3bf.filter.single._StepSolver` step for step:
    :func:`c3bf.filter.info.prepare_terms` (rounding-noise ``L_g h`` entries set to 0; a non-finite or
    overflowing term hands the step back), the limit rows split into a tightened box and QP rows
    (``_StepSolver.limit_data``), the closed form (one obstacle, diagonal ``W``, no general limit row)
    or the compiled QP on the rows scaled as :func:`c3bf.qp.scaling.rescale_rows`, then
    :func:`c3bf.filter.info.finish_step`'s rule (never NaN; a move within ``MODIFIED_TOL`` of
    ``clip(u_ref)`` undone when that verifies; ``"optimal"`` only if every residual is within
    ``FEAS_TOL (1 + |b_j| + sum |L_g h_ji u_i|)`` and ``u`` inside the bounds) and the limit check
    (a violated limit row makes an optimal step infeasible).  Returns a code: OPTIMAL, INFEASIBLE,
    ERROR, each plus ACTIVE_SET or CLOSED_FORM when a QP was solved, plus MODIFIED when ``u != u_ref``;
    or NEEDS_CALLER, DEFER (module docstring; a step with non-finite data defers, and then ``T`` is not
    written in full).

    ``x``, ``u_ref``, ``u``, ``T``, ``WS``, ``IWS`` are C-contiguous (the views of the step are made on them).
    For the planar models (``d = m = 2``) the pair terms are evaluated on scalars
    (:func:`c3bf.batch._kernels.barrier`, as the batched planar kernel), with the operations of
    :func:`c3bf.batch._kernels.pair_terms` (the same bits); every array of the step is borrowed.
    """
    nf, ni = workspace_sizes(int(P[_M]), int(P[_D]), obs.shape[0])
    if WS.shape[0] < nf or IWS.shape[0] < ni:
        return DEFER
    # the arguments are held by the caller for the whole call: borrowed views need no _keep
    return _step(_borrow(P), _borrow(x), _borrow(u_ref), _borrow(obs), _borrow(u), _borrow(T), _borrow(WS),
                 _borrow(IWS))


@njit(**_JIT)
def filter_one_arrays(P, x, u_ref, C, V, R, AX, PN, u, T, WS, IWS):
    """:func:`filter_one` with the obstacle block built here from arrays (no per-call NumPy packing).

    ``C`` (N, d) centres, ``V`` (N, d) velocities or (0, d) for static obstacles, ``R`` (N,) radii,
    ``AX`` (N, d) semi-axes or (0, d) for ``R`` in every axis (read if the barrier reads semi-axes),
    ``PN`` (N, d) projection axes or (0, d) for none (read if the barrier projects cylinders; each
    row is normalised here, a zero row is not projected).  The checks of
    :meth:`c3bf.SafetyFilter.filter_arrays` are made here too: a radius or semi-axis that is not
    ``> 0``, or a value that is not finite, returns DEFER (the caller's validating path then raises).
    The block is written into the workspace (after its limit buffer), so the call allocates nothing.
    """
    N = C.shape[0]
    d = C.shape[1]
    nf, ni = workspace_sizes(int(P[_M]), d, N)
    if WS.shape[0] < nf or IWS.shape[0] < ni or d != int(P[_D]):
        return DEFER
    C, V, R, AX, PN, WS = _borrow(C), _borrow(V), _borrow(R), _borrow(AX), _borrow(PN), _borrow(WS)
    has_axes = P[_AXES] != 0.0
    has_proj = P[_PROJ] != 0.0
    k = 2 * d + 1
    c_axis = k + (d if has_axes else 0)
    cols = c_axis + (d if has_proj else 0)
    o = 2 * LR_ROWS
    obs = _view(WS, o, (N, cols))
    for j in range(N):
        for q in range(d):
            obs[j, q] = C[j, q]
            obs[j, d + q] = V[j, q] if V.shape[0] == N else 0.0
        if not R[j] > 0.0:  # NaN fails too
            return DEFER
        obs[j, 2 * d] = R[j]
        if has_axes:
            for q in range(d):
                a = AX[j, q] if AX.shape[0] == N else R[j]
                if not a > 0.0:
                    return DEFER
                obs[j, k + q] = a
        if has_proj:
            nn = 0.0
            for q in range(d):
                e = PN[j, q] if PN.shape[0] == N else 0.0
                obs[j, c_axis + q] = e
                nn += e * e
            norm = math.sqrt(nn)
            if not math.isfinite(norm):
                return DEFER
            if norm > 0.0:
                for q in range(d):
                    obs[j, c_axis + q] = obs[j, c_axis + q] / norm
    return _step(_borrow(P), _borrow(x), _borrow(u_ref), obs, _borrow(u), _borrow(T), WS, _borrow(IWS))
