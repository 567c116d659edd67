"""Compiled (numba) state-limit rows of the models: the twin of :meth:`c3bf.models.base.Model.limit_rows`.

Each built-in model's limit barriers ``h_l`` give one CBF row ``L_g h_l u >= -(L_f h_l + k h_l)``
(``k`` the limit gain, 1/s; docs/validity.md, "Speed and state limits"):

* states that integrate one input (unicycle ``v``, ``omega``; bicycle ``v``; bicycle-steer ``v``,
  ``delta``), kept in ``[lo, hi]`` (:func:`c3bf.models.base.interval_rows`):
  ``-u_i >= -k (hi - s)`` and ``u_i >= -k (s - lo)``;
* point masses, ``h = (v_max^2 - |v|^2) / (2 v_max)``: ``-(v^T / v_max) u >= -k h``;
* the quadrotor (:meth:`c3bf.models.quadrotor.Quadrotor.limit_rows`, seven rows; ``J = I^-1 M``,
  ``d_0 = -I^-1 (omega x I omega)``):

  - speed, ``h = v_max - |v_v|_eps_v - l |(omega_x, omega_y)|_eps_w``:
    ``A = -n_v^T B_v - l n_w^T J_xy``, ``b = n_v^T a_0 + l n_w^T d_0,xy - k h``;
  - tilt HOCBF (``h = s_max -+ s`` for roll ``phi`` and pitch ``theta``, ``h_ddot + 2 k_t h_dot + k_t^2 h >= 0``,
    ``k_t`` the tilt gain): ``A = -+ e_s^T J``, ``b = +-(c_s + 2 k_t s_dot) - k_t^2 (s_max -+ s)`` with
    ``s_dot = e_s^T omega`` and ``c_s = e_s^T d_0 + omega^T (d_phi e_s phi_dot + d_theta e_s theta_dot)``;
  - yaw rate (``h = w_z,max -+ omega_z``): ``A = -+ J_z``, ``b = +- d_0,z - k (w_z,max -+ omega_z)``.

:func:`pack_limits` packs a model's limit values into one float vector once per filter, and only
for a limit set this module knows *by name* (the exact model class, the row names
:meth:`~c3bf.models.base.Model.limit_rows` returns and the limit keys): any other set (a new limit
added to a model, a subclass) returns None and the caller keeps the Python path, so no row is ever
dropped.  :func:`limit_rows_into` writes the rows at one state (the compiled single call,
:mod:`c3bf._numba.single`), :func:`batch_rows` over a batch (the batched filter's numba backend);
:func:`tighten_into` splits them as
:meth:`c3bf.filter.single._StepSolver.limit_data` does.  Tested row by row against
``Model.limit_rows`` (tests/test_compiled_limits.py).

A row that is not finite (a state so far out that its terms overflow, e.g. quadrotor body rates of
``1e160`` rad/s, whose squares are ``inf``) is written as the impossible row ``0 u >= 1``
(:func:`refuse_nonfinite`, in the kernels): no kernel can call such a step optimal (no input meets it, and the
kernels' limit check sees it violated), and the kernels hand the step to the QP stage
(:meth:`c3bf.filter.single._StepSolver.solve`), which refuses a step whose limit rows are not finite
as :func:`c3bf.filter.info.prepare_terms` refuses obstacle rows: status ``"error"``, ``clip(u_ref)``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from c3bf.qp.result import INF

#: limit kinds (the first entry of the packed vector)
NONE, INTERVAL, SPEED, QUADROTOR = 0, 1, 2, 3
#: largest number of limit rows the kernels' buffers hold (the quadrotor's seven: speed, tilt and yaw rate)
MAX_ROWS = 8  # = the single filter's LR buffer rows (filter/single.py)

_JIT = dict(cache=True, fastmath=False, error_model="numpy", nogil=True)
_INL = dict(_JIT, inline="always")

#: the limit sets known here: model class name -> (row names, limit keys, interval items (state, input, lo key, hi key))
_KNOWN = {
    "Unicycle": (("v_max", "v_rev", "omega_max", "omega_min"), {"v_max", "v_rev", "omega_max", "gain"},
                 ((3, 0, "-v_rev", "v_max"), (4, 1, "-omega_max", "omega_max"))),
    "Bicycle": (("v_max", "v_min"), {"v_max", "v_min", "gain"}, ((3, 0, "v_min", "v_max"),)),
    "BicycleExact": (("v_max", "v_min"), {"v_max", "v_min", "gain"}, ((3, 0, "v_min", "v_max"),)),
    "BicycleSteer": (("v_max", "v_min", "delta_max", "delta_min"), {"v_max", "v_min", "delta_max", "gain"},
                     ((3, 0, "v_min", "v_max"), (4, 1, "-delta_max", "delta_max"))),
    "PointMass2D": (("v_max",), {"v_max", "gain"}, None),
    "PointMass3D": (("v_max",), {"v_max", "gain"}, None),
    "Quadrotor": (("v_max", "roll_max", "roll_min", "pitch_max", "pitch_min", "yaw_rate_max", "yaw_rate_min"),
                  {"v_max", "tilt_max", "yaw_rate_max", "gain", "tilt_gain"}, None),
}


def _value(values: dict, key: str) -> float:
    return -float(values[key[1:]]) if key.startswith("-") else float(values[key])


def pack_limits(model: Any, values: dict[str, float] | None) -> tuple[np.ndarray, tuple[str, ...]] | None:
    """``(vector, names)`` of the compiled limit rows of ``model`` for the limit ``values``, or None.

    ``values`` None (limits off) gives ``([NONE], ())``.  None when the model's limit set is not one
    this module knows by name (see module docstring): the caller then keeps the Python path.
    """
    if values is None:
        return np.array([float(NONE)]), ()
    from c3bf.models import bicycle, bicycle_steer, point_mass, quadrotor, unicycle

    classes = {"Unicycle": unicycle.Unicycle, "Bicycle": bicycle.Bicycle, "BicycleExact": bicycle.BicycleExact,
               "BicycleSteer": getattr(bicycle_steer, "BicycleSteer", None),
               "PointMass2D": point_mass.PointMass2D, "PointMass3D": point_mass.PointMass3D,
               "Quadrotor": quadrotor.Quadrotor}
    name = type(model).__name__
    if name not in _KNOWN or classes.get(name) is not type(model):  # exact classes: a subclass may add limits
        return None
    names, keys, items = _KNOWN[name]
    if set(values) != keys:
        return None
    try:
        got = model.limit_rows(np.zeros(model.n), values).names
    except Exception:  # noqa: BLE001 - any surprise: the Python path decides
        return None
    if tuple(got) != names:
        return None
    gain = float(values["gain"])
    if items is not None:
        vec = [float(INTERVAL), float(len(items)), gain]
        for s, i, lo, hi in items:
            vec += [float(s), float(i), _value(values, lo), _value(values, hi)]
    elif name == "Quadrotor":
        # kind, v_max, k, l, eps_v, eps_w, J = I^-1 M (3 x m, row-major), tilt_max, k_t, yaw_rate_max
        vec = [float(QUADROTOR), float(values["v_max"]), gain, float(model.params.l), quadrotor.LIMIT_EPS_V,
               quadrotor.LIMIT_EPS_W]
        vec += np.asarray(model.angular_accel_input, dtype=float).reshape(-1).tolist()
        vec += [float(values["tilt_max"]), float(values["tilt_gain"]), float(values["yaw_rate_max"])]
    else:
        vec = [float(SPEED), float(values["v_max"]), gain, float(model.dim)]
    return np.array(vec, dtype=float), names


@njit(**_INL)
def _interval_into(V, x, LA, Lb):
    """Rows of the states that integrate one input: ``-u_i >= -k (hi - s)``, ``u_i >= -k (s - lo)``."""
    m = LA.shape[1]
    n_items = int(V[1])
    gain = V[2]
    for j in range(n_items):
        s = x[int(V[3 + 4 * j])]
        i = int(V[4 + 4 * j])
        lo, hi = V[5 + 4 * j], V[6 + 4 * j]
        for q in range(m):
            LA[2 * j, q] = 0.0
            LA[2 * j + 1, q] = 0.0
        LA[2 * j, i] = -1.0
        LA[2 * j + 1, i] = 1.0
        Lb[2 * j] = -gain * (hi - s)
        Lb[2 * j + 1] = -gain * (s - lo)
    return 2 * n_items


@njit(**_INL)
def _speed_into(V, x, LA, Lb):
    """The point mass's row ``-(v^T / v_max) u >= -k h``, ``h = (v_max^2 - |v|^2) / (2 v_max)``."""
    vmax, gain, d = V[1], V[2], int(V[3])
    vv = 0.0
    for k in range(d):
        vk = x[d + k]
        vv += vk * vk
    h = (vmax * vmax - vv) / (2.0 * vmax)
    for k in range(d):
        LA[0, k] = -x[d + k] / vmax
    Lb[0] = -gain * h
    return 1


@njit(**_INL)
def _quadrotor_into(V, x, vel, a0, BV, I0, Iinv0, LA, Lb):
    """The quadrotor's seven rows: speed, tilt HOCBF (roll, pitch) and yaw rate (module docstring)."""
    m = LA.shape[1]
    vmax, gain, l, eps_v, eps_w = V[1], V[2], V[3], V[4], V[5]
    oj = 6  # J = I^-1 M: row r, column q at V[oj + r m + q]
    ot = oj + 3 * m  # tilt_max, k_t, yaw_rate_max
    smax, kt, wzmax = V[ot], V[ot + 1], V[ot + 2]
    # speed (row 0)
    nv_norm = math.sqrt((vel[0] * vel[0] + vel[1] * vel[1] + vel[2] * vel[2]) + eps_v * eps_v)
    w0, w1, w2 = x[9], x[10], x[11]
    nw_norm = math.sqrt((w0 * w0 + w1 * w1) + eps_w * eps_w)
    nv0, nv1, nv2 = vel[0] / nv_norm, vel[1] / nv_norm, vel[2] / nv_norm
    nw0, nw1 = w0 / nw_norm, w1 / nw_norm
    h = vmax - nv_norm - l * nw_norm
    b0, b1, b2 = I0[0] * w0, I0[1] * w1, I0[2] * w2  # d_0 = -I^-1 (omega x I omega)
    d0 = -Iinv0[0] * (w1 * b2 - w2 * b1)
    d1 = -Iinv0[1] * (w2 * b0 - w0 * b2)
    d2 = -Iinv0[2] * (w0 * b1 - w1 * b0)
    for q in range(m):
        LA[0, q] = -(nv0 * BV[0, q] + nv1 * BV[1, q] + nv2 * BV[2, q]) - l * (nw0 * V[oj + q] + nw1 * V[oj + m + q])
    Lb[0] = (nv0 * a0[0] + nv1 * a0[1] + nv2 * a0[2]) + l * (nw0 * d0 + nw1 * d1) - gain * h
    # tilt HOCBF (rows 1-4): the Euler-angle rates s_dot = e_s . omega and their drift c_s
    phi, th = x[6], x[7]
    sf, cf, tt, ct = math.sin(phi), math.cos(phi), math.tan(th), math.cos(th)
    e10, e11 = sf * tt, cf * tt  # e_phi = (1, s_phi t_theta, c_phi t_theta)
    phi_dot = w0 + e10 * w1 + e11 * w2
    th_dot = cf * w1 - sf * w2  # e_theta = (0, c_phi, -s_phi)
    r2 = th_dot / (ct * ct)
    # d_phi e_phi phi_dot + d_theta e_phi theta_dot
    #   = (0, c_phi t_theta, -s_phi t_theta) phi_dot + (0, s_phi, c_phi) theta_dot / c_theta^2
    de_phi1 = cf * tt * phi_dot + sf * r2
    de_phi2 = -sf * tt * phi_dot + cf * r2
    c_phi = (d0 + e10 * d1 + e11 * d2) + (w1 * de_phi1 + w2 * de_phi2)
    # d_phi e_theta phi_dot = (0, -s_phi, -c_phi) phi_dot
    c_th = (cf * d1 - sf * d2) + (w1 * (-sf * phi_dot) + w2 * (-cf * phi_dot))
    for q in range(m):
        ej_phi = V[oj + q] + e10 * V[oj + m + q] + e11 * V[oj + 2 * m + q]
        ej_th = cf * V[oj + m + q] - sf * V[oj + 2 * m + q]
        LA[1, q] = -ej_phi
        LA[2, q] = ej_phi
        LA[3, q] = -ej_th
        LA[4, q] = ej_th
        LA[5, q] = -V[oj + 2 * m + q]  # yaw rate (rows 5, 6)
        LA[6, q] = V[oj + 2 * m + q]
    Lb[1] = c_phi + 2.0 * kt * phi_dot - kt * kt * (smax - phi)
    Lb[2] = -c_phi - 2.0 * kt * phi_dot - kt * kt * (smax + phi)
    Lb[3] = c_th + 2.0 * kt * th_dot - kt * kt * (smax - th)
    Lb[4] = -c_th - 2.0 * kt * th_dot - kt * kt * (smax + th)
    Lb[5] = d2 - gain * (wzmax - w2)
    Lb[6] = -d2 - gain * (wzmax + w2)
    return 7


@njit(**_INL)
def _refuse_rows(LA, Lb, L):
    """Rows ``0..L-1`` with an entry that is not finite replaced by the impossible row ``0 u >= 1``."""
    m = LA.shape[1]
    acc = 0.0
    for j in range(L):  # 0 * inf and 0 * nan are nan: one test for the common (finite) case
        acc += Lb[j] * 0.0
        for q in range(m):
            acc += LA[j, q] * 0.0
    if acc == 0.0:
        return
    for j in range(L):
        ok = math.isfinite(Lb[j])
        for q in range(m):
            if not math.isfinite(LA[j, q]):
                ok = False
        if not ok:
            for q in range(m):
                LA[j, q] = 0.0
            Lb[j] = 1.0


def refuse_nonfinite(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Limit rows ``A u >= b`` (``A`` (..., L, m), ``b`` (..., L)) with each row that is not finite replaced
    by ``0 u >= 1``: what :func:`limit_rows_into` does, for rows from ``Model.limit_rows`` (copies).

    The kernels' form of the refusal of non-finite limit rows (module docstring): such a step is never
    optimal and is handed to the QP stage, which reports it as ``"error"``.
    """
    A = np.array(A, dtype=float)
    b = np.array(b, dtype=float)
    bad = ~(np.isfinite(b) & np.all(np.isfinite(A), axis=-1))
    A[bad] = 0.0
    b[bad] = 1.0
    return A, b


@njit(**_JIT)
def limit_rows_into(V, x, vel, a0, BV, I0, Iinv0, LA, Lb):
    """The limit rows ``LA u >= Lb`` at state ``x`` (rows 0..L-1 of ``LA`` (MAX_ROWS, m), ``Lb``); returns ``L``.

    ``V`` the packed vector of :func:`pack_limits`; ``vel``, ``a0``, ``BV`` the reference-point
    velocity, drift acceleration and input map (quadrotor only, from the kernel's kinematics);
    ``I0``, ``Iinv0`` the quadrotor's inertia diagonal and its inverse (3, quadrotor only).  A row that
    is not finite is written as ``0 u >= 1`` (:func:`refuse_nonfinite`).
    """
    kind = int(V[0])
    L = 0
    if kind == INTERVAL:
        L = _interval_into(V, x, LA, Lb)
    elif kind == SPEED:
        L = _speed_into(V, x, LA, Lb)
    elif kind == QUADROTOR:
        L = _quadrotor_into(V, x, vel, a0, BV, I0, Iinv0, LA, Lb)
    _refuse_rows(LA, Lb, L)
    return L


@njit(**_JIT)
def limit_rows_batch(V, X, VEL, A0, BV, I0, Iinv0, LA, Lb):
    """:func:`limit_rows_into` over a batch: the rows of state ``X[i]`` into ``LA[i]`` (L, m) and ``Lb[i]`` (L).

    ``VEL``, ``A0`` (B, d) and ``BV`` (B, d, m) are the reference-point kinematics of each state (the
    batched filter's ``model.point(X)``).  The kind is read once and the row code inlined in the loop.
    A row that is not finite is written as ``0 u >= 1`` (:func:`refuse_nonfinite`).
    """
    kind = int(V[0])
    if kind == INTERVAL:
        for i in range(X.shape[0]):
            _refuse_rows(LA[i], Lb[i], _interval_into(V, X[i], LA[i], Lb[i]))
    elif kind == SPEED:
        for i in range(X.shape[0]):
            _refuse_rows(LA[i], Lb[i], _speed_into(V, X[i], LA[i], Lb[i]))
    elif kind == QUADROTOR:
        for i in range(X.shape[0]):
            _refuse_rows(LA[i], Lb[i], _quadrotor_into(V, X[i], VEL[i], A0[i], BV[i], I0, Iinv0, LA[i], Lb[i]))


def batch_rows(model: Any, packed: tuple[np.ndarray, tuple[str, ...]], X: np.ndarray, VEL: np.ndarray,
               A0: np.ndarray, BV: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(A, b)`` of ``model.limit_rows(X)`` for a batch ``X`` (B, n), computed by :func:`limit_rows_batch`.

    ``packed`` is the (not None) result of :func:`pack_limits` for the filter's limit values; ``VEL``,
    ``A0``, ``BV`` the float64 contiguous kinematics ``model.point(X)`` (velocity, drift, input map).
    Returns ``A`` (B, L, m) and ``b`` (B, L), ``L`` the number of rows of the set (``len(packed[1])``).
    """
    X = np.ascontiguousarray(X, dtype=float)
    B, L = X.shape[0], len(packed[1])
    LA = np.zeros((B, L, model.m))
    Lb = np.zeros((B, L))
    I0 = np.ascontiguousarray(getattr(model, "I", np.zeros(3)), dtype=float)
    Iinv0 = np.ascontiguousarray(getattr(model, "I_inv", np.zeros(3)), dtype=float)
    if B and L:
        limit_rows_batch(packed[0], X, VEL, A0, BV, I0, Iinv0, LA, Lb)
    return LA, Lb


@njit(**_JIT)
def _single_input(LA, j):
    """The input ``i`` of a row ``+-u_i`` (one nonzero coefficient, ``+-1``), or -1 for a general row."""
    nz = 0
    iq = -1
    for q in range(LA.shape[1]):
        if LA[j, q] != 0.0:
            nz += 1
            iq = q
    return iq if nz == 1 and abs(LA[j, iq]) == 1.0 else -1


@njit(**_JIT)
def tighten_into(LA, Lb, L, umin, umax, lo, hi, RA, Rb):
    """Split the ``L`` limit rows as :meth:`c3bf.filter.single._StepSolver.limit_data`: returns ``(n_rows, n_gen)``.

    A row with one coefficient ``+-1`` (``u_i >= c`` / ``u_i <= c``) tightens the box ``lo, hi``
    (from ``umin, umax``), its value first clipped to the input bounds so the box never empties; the
    QP rows ``RA u >= Rb`` are those rows (with their clipped values), then the other ("general")
    rows.  Infinite box entries become ``+-INF``.
    """
    m = LA.shape[1]
    for q in range(m):
        lo[q] = umin[q]
        hi[q] = umax[q]
    n = 0
    for j in range(L):
        iq = _single_input(LA, j)
        if iq >= 0:
            if LA[j, iq] > 0.0:
                val = min(Lb[j], umax[iq])
                lo[iq] = max(lo[iq], val)
                Rb[n] = val
            else:
                val = max(-Lb[j], umin[iq])
                hi[iq] = min(hi[iq], val)
                Rb[n] = -val
            for q in range(m):
                RA[n, q] = LA[j, q]
            n += 1
    n_single = n
    for j in range(L):
        if _single_input(LA, j) < 0:
            for q in range(m):
                RA[n, q] = LA[j, q]
            Rb[n] = Lb[j]
            n += 1
    for q in range(m):
        if not math.isfinite(lo[q]):
            lo[q] = -INF
        if not math.isfinite(hi[q]):
            hi[q] = INF
    return n, n - n_single
