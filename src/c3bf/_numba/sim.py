"""Compiled closed loop of :class:`c3bf.sim.batch.BatchSimulator` (backend ``"numba"``).

Imported only when numba is importable.  Row by row, in the same floating
point operations as the NumPy backend:

* :func:`reference_rows`: the goal laws of :mod:`c3bf.control` with their
  gains (``kind``, a :class:`~c3bf.batch.filter.ModelKind` value: UNICYCLE
  :class:`~c3bf.control.UnicyclePD`, BICYCLE :class:`~c3bf.control.BicycleStanley`, POINT2D :class:`~c3bf.control.PointMassPD`),
  clipped to the model's bounds;
* :func:`hold_rows`: zero-order hold of ``u`` over one control period,
  ``substeps`` classical RK4 steps of the plant (unicycle, *exact* kinematic
  bicycle, planar double integrator), after each step the reference point,
  the path length and the true clearance ``min_j |p_v - c_j(t)| - r_j - w/2``
  over the present obstacles, and, as the NumPy loop, the clearance *between*
  the two steps: the smallest ``|q|`` of the cubic Hermite interpolant of the
  relative motion ``q = c_j - p_v`` at the
  :data:`~c3bf.sim.clearance.BETWEEN_SAMPLES` points of
  :func:`c3bf.sim.clearance.segment_min_distance` (the same basis values), with
  ``dp_v/dt`` along the plant's flow in closed form (the NumPy loop's central
  difference, :func:`c3bf.sim.clearance.point_rate`, agrees to ~1e-10 relative:
  the minimum clearances of the two backends agree to ~1e-12 m).

The filter between the two is :class:`c3bf.batch.BatchSafetyFilter`'s own
compiled backend.  Task data (goal, start point, task direction, speed, gains)
are read from the :mod:`c3bf.control` controllers themselves, so both backends
use the same numbers.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from c3bf.batch._kernels import BICYCLE, POINT2D, UNICYCLE, point
from c3bf.control import BicycleStanley, PointMassPD, UnicyclePD, make_reference
from c3bf.sim import clearance as _clearance

if TYPE_CHECKING:  # pragma: no cover
    from c3bf.sim.batch import BatchSimulator

_JIT = dict(cache=True, fastmath=False, error_model="numpy", nogil=True)

#: kernel kind (a ModelKind value) of each reference-law class (the plant and reference point follow the model)
_LAWS = {UnicyclePD: UNICYCLE, BicycleStanley: BICYCLE, PointMassPD: POINT2D}


@njit(**_JIT)
def _wrap(a):
    return math.atan2(math.sin(a), math.cos(a))


@njit(**_JIT)
def _point_state(kind, mpar, x):
    """``p_v`` and ``v_v`` of the reference point by :func:`c3bf.batch._kernels.point`, the one compiled kinematics.

    ``kind`` is a :class:`~c3bf.batch.filter.ModelKind` value; its model parameter is the
    unicycle's offset ``l`` (``mpar[0]``) or the bicycle's ``l_r`` (``mpar[1]``).
    """
    if kind == UNICYCLE:
        k = point(UNICYCLE, mpar[0], x)
    elif kind == BICYCLE:
        k = point(BICYCLE, mpar[1], x)
    else:
        k = point(POINT2D, 1.0, x)
    return k[0], k[1], k[2], k[3]


@njit(**_JIT)
def reference_rows(kind, mpar, gains, rows, X, goal, start, direction, speed, lo, hi, out):
    """``u_ref`` of rows ``rows`` at states ``X`` (len(rows), n) into ``out`` (len(rows), 2).

    ``mpar``: unicycle ``[l]``, bicycle ``[l_f, l_r]``; ``gains`` in the order of
    the controller's ``defaults``; ``goal``, ``start``, ``direction`` (B, 2) are
    indexed by the original row numbers.
    """
    for q in range(rows.size):
        i = rows[q]
        x = X[q]
        if kind == UNICYCLE:  # UnicyclePD: k_v, k_theta, k_omega, k_goal, stop_radius, fold_radius
            k_v, k_th, k_w, k_g, stop_r, fold_r = gains[0], gains[1], gains[2], gains[3], gains[4], gains[5]
            th, v, w = x[2], x[3], x[4]
            px, py, _, _ = _point_state(kind, mpar, x)
            dx = goal[i, 0] - px
            dy = goal[i, 1] - py
            dist = math.hypot(dx, dy)
            th_d = math.atan2(dy, dx) if dist > stop_r else th
            c = math.cos(th_d - th)
            if dist < fold_r and c < 0.0:
                th_d += math.pi
                v_d = min(speed, k_g * dist) * c
            else:
                v_d = min(speed, k_g * dist) * max(c, 0.0)
            u0 = k_v * (v_d - v)
            u1 = k_th * _wrap(th_d - th) - k_w * w
        elif kind == BICYCLE:  # BicycleStanley: k_v, k_stanley, softening, delta_max, k_goal
            k_v, k_s, soft, d_max, k_g = gains[0], gains[1], gains[2], gains[3], gains[4]
            l_f, l_r = mpar[0], mpar[1]
            th, v = x[2], x[3]
            d0, d1 = direction[i, 0], direction[i, 1]
            th_d = math.atan2(d1, d0)
            r0 = (x[0] + l_f * math.cos(th)) - start[i, 0]
            r1 = (x[1] + l_f * math.sin(th)) - start[i, 1]
            e = d1 * r0 - d0 * r1
            delta = _wrap(th_d - th) + math.atan2(k_s * e, soft + abs(v))
            delta = min(max(delta, -d_max), d_max)
            along = (goal[i, 0] - x[0]) * d0 + (goal[i, 1] - x[1]) * d1
            v_d = min(speed, k_g * max(along, 0.0))
            u0 = k_v * (v_d - v)
            u1 = math.atan(l_r * math.tan(delta) / (l_f + l_r))
        else:  # PointMassPD: kp_pos, k_vel
            kp, k_vel = gains[0], gains[1]
            c0 = kp * (goal[i, 0] - x[0])
            c1 = kp * (goal[i, 1] - x[1])
            nrm = math.sqrt(c0 * c0 + c1 * c1)
            if nrm > speed:
                c0 = c0 * (speed / nrm)
                c1 = c1 * (speed / nrm)
            u0 = k_vel * (c0 - x[2])
            u1 = k_vel * (c1 - x[3])
        out[q, 0] = min(max(u0, lo[0]), hi[0])
        out[q, 1] = min(max(u1, lo[1]), hi[1])


@njit(**_JIT)
def _plant(kind, mpar, x, u0, u1, out):
    """``x_dot`` of the plant: unicycle, exact kinematic bicycle (``mpar[1] = l_r``), double integrator."""
    if kind == UNICYCLE:
        th, v = x[2], x[3]
        out[0] = v * math.cos(th)
        out[1] = v * math.sin(th)
        out[2] = x[4]
        out[3] = u0
        out[4] = u1
    elif kind == BICYCLE:
        th, v = x[2], x[3]
        out[0] = v * math.cos(th + u1)
        out[1] = v * math.sin(th + u1)
        out[2] = v / mpar[1] * math.sin(u1)
        out[3] = u0
    else:
        out[0] = x[2]
        out[1] = x[3]
        out[2] = u0
        out[3] = u1


@njit(**_JIT)
def _point_rate(kind, mpar, x, u1):
    """``dp_v/dt`` along the plant's flow (:func:`c3bf.sim.clearance.point_rate`), in closed form: the
    unicycle's ``v_v``; the exact bicycle's CoM velocity ``v (cos(theta + beta), sin(theta + beta))``
    (``beta = u1``, not the heading velocity the barrier uses); the point mass's velocity."""
    if kind == UNICYCLE:
        _, _, wx, wy = _point_state(kind, mpar, x)
        return wx, wy
    if kind == BICYCLE:
        return x[3] * math.cos(x[2] + u1), x[3] * math.sin(x[2] + u1)
    return x[2], x[3]


#: ``max |H_10| = max |H_11| = 4/27`` on ``[0, 1]`` (at ``tau = 1/3``, ``2/3``)
_H_TAN_MAX = 4.0 / 27.0
#: relative allowance for rounding in the skip test of :func:`hold_rows` (far above the ~1e-15 its sums can lose)
_ABOVE_TOL = 1e-9


@njit(**_JIT)
def hold_rows(kind, mpar, rows, X, U, t0, period, substeps, pos, path, C0, V, clear_r, M, cl_min, speed, H):
    """Zero-order hold of ``U`` over ``period`` for the rows ``rows`` (states ``X`` updated in place).

    ``pos`` (B, 2) holds ``p_v`` of every row and ``path`` (B,) its path length
    (both updated); ``cl_min`` (len(rows),) receives the smallest clearance of this
    period, after each RK4 step and between two (module docstring; ``H`` (4, S) the
    cubic Hermite basis at the ``S`` sample points), and ``speed`` (len(rows),)
    ``|v_v|`` at its end.

    The samples of a segment are skipped when none can lower the period's minimum: with
    ``q(tau) = q_1 - H_00 (q_1 - q_0) + H_10 h q'_0 + H_11 h q'_1``, ``0 <= H_00 <= 1`` and
    ``|H_10|, |H_11| <= 4/27``, every point has ``|q| >= |q_1| - |q_1 - q_0| - 4/27 h (|q'_0| + |q'_1|)``,
    and (1-norms, ``q_1 - q_0 = h c_dot - (p_1 - p_0)``, ``q' = c_dot - p_v'``) that is at least
    ``|q_1| - h |c_dot|_1 (1 + 8/27) - |p_1 - p_0|_1 - 4/27 h (|p_v'_0|_1 + |p_v'_1|_1)``; a segment
    whose bound (less a rounding allowance) minus ``r_j + w/2`` is above the minimum so far cannot
    change it, so the answer is the same as with every sample.
    """
    n = X.shape[1]
    N = C0.shape[1]
    S = H.shape[1]
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    y = np.empty(n)
    hv = np.empty(N)  # h |c_dot|_1 (1 + 8/27) of each obstacle
    low = np.empty(N)  # the lower bound of each present obstacle's clearance over the segment
    h = period / substeps
    h2 = 0.5 * h
    h6 = h / 6.0
    for q in range(rows.size):
        i = rows[q]
        x = X[q]
        u0, u1 = U[q, 0], U[q, 1]
        best = np.inf
        rx = ry = 0.0  # dp_v/dt at the start of the RK4 step
        if N:
            rx, ry = _point_rate(kind, mpar, x, u1)
            for o in range(N):
                hv[o] = h * (abs(V[i, o, 0]) + abs(V[i, o, 1])) * (1.0 + 2.0 * _H_TAN_MAX)
        for j in range(substeps):
            _plant(kind, mpar, x, u0, u1, k1)
            for s in range(n):
                y[s] = x[s] + h2 * k1[s]
            _plant(kind, mpar, y, u0, u1, k2)
            for s in range(n):
                y[s] = x[s] + h2 * k2[s]
            _plant(kind, mpar, y, u0, u1, k3)
            for s in range(n):
                y[s] = x[s] + h * k3[s]
            _plant(kind, mpar, y, u0, u1, k4)
            for s in range(n):
                x[s] = x[s] + h6 * (((k1[s] + 2.0 * k2[s]) + 2.0 * k3[s]) + k4[s])
            px, py, _, _ = _point_state(kind, mpar, x)
            path[i] += math.hypot(px - pos[i, 0], py - pos[i, 1])
            ta = t0 + j * h
            t = t0 + (j + 1) * h
            sx = sy = 0.0
            if N:
                sx, sy = _point_rate(kind, mpar, x, u1)
            # the part of the segment bound shared by the obstacles, and its rounding allowance
            g = ((abs(px - pos[i, 0]) + abs(py - pos[i, 1]))
                 + _H_TAN_MAX * h * ((abs(rx) + abs(ry)) + (abs(sx) + abs(sy))))
            tol = 1.0 + abs(px) + abs(py) + g
            for o in range(N):  # after the RK4 step
                if M[i, o]:
                    dx = (C0[i, o, 0] + V[i, o, 0] * t) - px
                    dy = (C0[i, o, 1] + V[i, o, 1] * t) - py
                    d = math.sqrt(dx * dx + dy * dy)
                    cl = d - clear_r[i, o]
                    if cl < best:
                        best = cl
                    low[o] = (cl - hv[o] - g) - _ABOVE_TOL * (tol + d + hv[o] + clear_r[i, o])
            for o in range(N):  # between the two RK4 steps: the interpolated relative motion (c3bf.sim.clearance)
                if not M[i, o] or low[o] > best + _ABOVE_TOL * abs(best):
                    continue  # absent, or no point of this segment can lower the minimum (docstring)
                q0x = (C0[i, o, 0] + V[i, o, 0] * ta) - pos[i, 0]
                q0y = (C0[i, o, 1] + V[i, o, 1] * ta) - pos[i, 1]
                q1x = (C0[i, o, 0] + V[i, o, 0] * t) - px
                q1y = (C0[i, o, 1] + V[i, o, 1] * t) - py
                d0x, d0y = h * (V[i, o, 0] - rx), h * (V[i, o, 1] - ry)
                d1x, d1y = h * (V[i, o, 0] - sx), h * (V[i, o, 1] - sy)
                dmin2 = np.inf  # the smallest |q|^2 (sqrt is monotone: the root of the min is the min root)
                for k in range(S):
                    ex = ((H[0, k] * q0x + H[1, k] * d0x) + H[2, k] * q1x) + H[3, k] * d1x
                    ey = ((H[0, k] * q0y + H[1, k] * d0y) + H[2, k] * q1y) + H[3, k] * d1y
                    dk2 = ex * ex + ey * ey
                    if dk2 < dmin2:
                        dmin2 = dk2
                cl = math.sqrt(dmin2) - clear_r[i, o]
                if cl < best:
                    best = cl
            rx, ry = sx, sy
            pos[i, 0] = px
            pos[i, 1] = py
        cl_min[q] = best
        _, _, wx, wy = _point_state(kind, mpar, x)
        speed[q] = math.hypot(wx, wy)


def covers(model) -> bool:
    """Whether the compiled loop has the plant, reference point and reference law of ``model``."""
    return _model_kind(model) is not None


def _model_kind(model):
    from c3bf.models.bicycle import Bicycle, BicycleExact
    from c3bf.models.point_mass import PointMass2D
    from c3bf.models.unicycle import Unicycle

    t = type(model)  # exact classes only: a subclass may change its plant or kinematics
    if t is Unicycle:
        return UNICYCLE, np.array([float(model.params.l)])
    if t is Bicycle or t is BicycleExact:
        return BICYCLE, np.array([float(model.params.l_f), float(model.params.l_r)])
    if t is PointMass2D:
        return POINT2D, np.zeros(0)
    return None


class NumbaLoop:
    """The compiled reference law and hold of one :meth:`BatchSimulator.run` call.

    The tasks of the rows are taken from the vectorised controller
    :mod:`c3bf.control` builds for them (``make_reference(model, x0, {"type":
    "goal", "goal": goals})``): same goal, start point, direction, speed, gains.
    """

    def __init__(self, sim: "BatchSimulator", x0: np.ndarray, goals: np.ndarray) -> None:
        model = sim.model
        kind, self.mpar = _model_kind(model)
        B = x0.shape[0]
        self.kind = kind
        self.goal = self.start = self.direction = np.zeros((B, 2))
        self.gains, self.speed = np.zeros(0), 0.0
        if B:
            ctrl = make_reference(model, x0, {"type": "goal", "goal": goals})
            law = type(ctrl)
            if _LAWS.get(law) != kind:
                raise TypeError(f"no compiled reference law for {law.__name__} on {model.name}")  # pragma: no cover
            self.gains = np.array([getattr(ctrl, k) for k in law.defaults], dtype=float)
            self.speed = float(ctrl.speed)
            self.goal, self.start, self.direction = (
                np.ascontiguousarray(a, dtype=float).reshape(B, 2) for a in (ctrl.goal, ctrl.start, ctrl.direction))
        self.lo = np.ascontiguousarray(model.u_min, dtype=float)
        self.hi = np.ascontiguousarray(model.u_max, dtype=float)
        self.period, self.substeps = sim.control_dt, sim.substeps

    def reference(self, t: float, X: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """``u_ref`` (len(rows), 2) of the rows ``rows`` at their states ``X``."""
        out = np.empty((rows.size, 2))
        reference_rows(self.kind, self.mpar, self.gains, rows.astype(np.int64), np.ascontiguousarray(X),
                       self.goal, self.start, self.direction, self.speed, self.lo, self.hi, out)
        return out

    def hold(self, X, U, rows, t, pos, path, C0, V, clear_r, M):
        """States after one control period, ``p_v`` of the rows, their smallest clearance in it, final ``|v_v|``."""
        X = np.ascontiguousarray(X, dtype=float)
        cl_min = np.empty(rows.size)
        speed = np.empty(rows.size)
        hold_rows(self.kind, self.mpar, rows.astype(np.int64), X, np.ascontiguousarray(U, dtype=float), t,
                  self.period, self.substeps, pos, path, C0, V, clear_r, M, cl_min, speed,
                  _clearance.HERMITE_BASIS)
        return X, pos[rows], cl_min, speed
