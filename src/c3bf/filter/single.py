"""The CBF-QP safety filter, paper eq. (10).

.. math::

    u^* = \\arg\\min_u\\ (u - u_{ref})^T W (u - u_{ref})
    \\quad\\text{s.t.}\\quad L_f h_j + L_g h_j\\, u + \\gamma h_j \\ge 0 \\ \\ (j = 1..N),
    \\quad u_{min} \\le u \\le u_{max}.

Bounds are *inside* the QP, so the returned input is certified as it is
(no clipping afterwards).  One constraint with a diagonal ``W`` is solved in
closed form (exactly, bounds included); otherwise DAQP.  Optional slack:
``L_f h_j + L_g h_j u + gamma h_j + s_j >= 0``, ``s_j >= 0``, cost
``+ rho |s|^2``.

Inside a control loop the filter never raises for a bad *situation*:

* infeasible QP (no input within bounds meets every constraint): returns the
  least-violating input within the bounds
  (:func:`c3bf.qp.solve_least_violation`), ``info.status == "infeasible"``;
* solver failure: ``u_ref`` clipped to the bounds, ``info.status == "error"``;
* vehicle inside an inflated obstacle, ``|v_rel| ~ 0``, a barrier whose
  ``L_g h = 0``: computed with the documented conservative regularisation and
  reported in ``info.flags``.

Bad *input* (wrong shapes, NaN/inf in the state, reference or an obstacle,
``u_min > u_max``, negative radii) raises :class:`~c3bf.errors.C3BFInputError`
(a ``ValueError``) naming what was expected and what arrived.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
import daqp

from c3bf.barriers.base import (
    FLAG_NO_INPUT,
    NO_INPUT_TOL,
    Barrier,
    LieBatch,
    check_radius,
    flag_names,
    make_barrier,
    paired,
    stack_obstacles,
)
from c3bf.filter.config import FilterConfig
from c3bf.filter.info import FEAS_TOL, FilterInfo
from c3bf.geometry import Obstacle
from c3bf.models.base import Model
from c3bf.qp import (
    DAQP_PRIMAL_TOL,
    INF,
    QPResult,
    solve_closed_form,
    solve_daqp,
    solve_least_violation,
    solve_least_violation_exact,
    solve_least_violation_rows,
)
from c3bf.qp.floats import closed_form_2, closed_form_floats

__all__ = ["SafetyFilter"]


class SafetyFilter:
    """CBF-QP safety filter (see module docstring).

    Parameters
    ----------
    model : Model
    barrier : Barrier or str
        A barrier object or a name for :func:`~c3bf.barriers.make_barrier`.
    gamma : float
        Gain of the linear class-K function ``kappa(h) = gamma h`` (paper: 1).
    weights : array_like, optional
        Diagonal (m,) or full (m, m) symmetric positive-definite ``W``; default identity.
    u_min, u_max : array_like, optional
        Input bounds (default: the model's). Pass ``np.inf`` entries to remove a bound.
    robot_radius : float, optional
        Vehicle enclosing radius ``w/2`` (default: the model's), m.
    margin : float
        Extra safety margin added to every enclosing radius, m.
    slack_penalty : float, optional
        ``rho`` of the relaxed QP; ``None`` (default) means hard constraints.
    fallback : {"penalty", "exact"}
        How an infeasible QP's least-violating input is computed:
        ``"penalty"`` (default) one large-penalty slack QP through DAQP with a
        retry ladder (:func:`c3bf.qp.solve_least_violation`, ~15-50 us, but
        badly conditioned for large ``|L_g h|``, e.g. the quadrotor with many
        obstacles); ``"exact"`` the two-stage exact method
        (:func:`c3bf.qp.solve_least_violation_exact`, ~200-300 us, robust).
    """

    def __init__(
        self,
        model: Model,
        barrier: Barrier | str = "c3bf",
        gamma: float = 1.0,
        weights: Any = None,
        u_min: Any = None,
        u_max: Any = None,
        robot_radius: float | None = None,
        margin: float = 0.0,
        slack_penalty: float | None = None,
        fallback: str | None = None,
    ) -> None:
        cfg = FilterConfig.from_args(
            model, barrier, gamma, weights, u_min, u_max, robot_radius, margin, slack_penalty, fallback
        )
        self.config = cfg
        self.model = cfg.model
        self.barrier = cfg.barrier
        self.gamma = cfg.gamma
        self.m = cfg.model.m
        self.W, self._w_diag = cfg.W, cfg.w_diag
        self.u_min, self.u_max = cfg.u_min, cfg.u_max
        self._lo, self._hi = cfg.lo, cfg.hi
        self.robot_radius = cfg.robot_radius
        self.margin = cfg.margin
        self.slack_penalty = cfg.slack_penalty
        self.fallback = cfg.fallback
        self._least_violation = cfg.least_violation
        self._fast: Any = None  # fast-path state, built on first call
        self.relative_degree = cfg.relative_degree

    # ------------------------------------------------------------------
    def constraints(self, x: np.ndarray, obstacles: Sequence[Obstacle]) -> tuple[np.ndarray, np.ndarray, LieBatch]:
        """The CBF constraints ``A u >= b`` at ``x``: ``A = L_g h``, ``b = -(L_f h + gamma h)``."""
        arr = stack_obstacles(obstacles, self.model.dim, self.robot_radius, self.margin, self.barrier)
        lie = self.barrier.lie_batch(self.model, x, arr)
        return lie.Lg_h, -(lie.Lf_h + self.gamma * lie.h), lie

    def __call__(self, x: Any, u_ref: Any, obstacles: Sequence[Obstacle] = ()) -> tuple[np.ndarray, FilterInfo]:
        """Filter ``u_ref`` at state ``x`` against ``obstacles``.

        Evaluated by the fast path (:class:`_FastState`: Python floats, no
        per-call array allocation but the returned ``u``, :class:`FilterInfo`
        arrays built on first access) whenever the model and barrier provide
        float twins; otherwise, and for projected obstacles, by the vectorised
        reference path :meth:`call_reference`.  Both compute the same maths.

        Returns
        -------
        u : ndarray, shape (m,)
            The safe input (never NaN).
        info : FilterInfo
        """
        t0 = time.perf_counter()
        fs = self._fast
        if fs is None or fs.model is not self.model or fs.barrier is not self.barrier or fs.u_min is not self.u_min \
                or fs.u_max is not self.u_max or fs.W is not self.W:
            fs = self._fast = _FastState(self)
        if fs.kernel is not None:
            out = (fs.call2 if fs.planar2 else fs.call)(self, x, u_ref, obstacles, t0)
            if out is not None:
                return out
        return self.call_reference(x, u_ref, obstacles)

    def call_reference(
        self, x: Any, u_ref: Any, obstacles: Sequence[Obstacle] = ()
    ) -> tuple[np.ndarray, FilterInfo]:
        """The vectorised NumPy implementation of :meth:`__call__` (the reference the fast path is tested against)."""
        t0 = time.perf_counter()
        model = self.model
        x = model.check_state(x)
        u_ref = model.check_input(u_ref, "reference input u_ref")
        A, b, lie = self.constraints(x, obstacles)
        k = b.shape[0]
        solver = "none"
        if k == 0:
            res = QPResult(np.clip(u_ref, self.u_min, self.u_max), "optimal")
        elif self.slack_penalty is not None:
            solver = "daqp"
            res = solve_daqp(self.W, u_ref, A, b, self._lo, self._hi, self.slack_penalty)
        elif k == 1 and self._w_diag is not None:
            solver = "closed_form"
            res = solve_closed_form(self._w_diag, u_ref, A[0], float(b[0]), self._lo, self._hi)
        else:
            solver = "daqp"
            res = solve_daqp(self.W, u_ref, A, b, self._lo, self._hi)
        u = res.u
        status = res.status
        if status == "infeasible" and solver == "daqp":
            res = self._least_violation(self.W, u_ref, A, b, self._lo, self._hi)
            u, status = res.u, res.status
        if not np.all(np.isfinite(u)):  # never hand NaN to an actuator
            u, status = np.clip(u_ref, self.u_min, self.u_max), "error"
        residual = A @ u - b
        slack = np.maximum(-residual, 0.0)
        if status == "optimal" and np.any(slack > FEAS_TOL * (1.0 + np.abs(b))):
            status = "relaxed" if self.slack_penalty is not None else "infeasible"
        scale = 1.0 + np.abs(b)
        info = FilterInfo(
            status=status,
            h=lie.h,
            Lf_h=lie.Lf_h,
            Lg_h=lie.Lg_h,
            residual=residual,
            active=np.abs(residual) <= 1e-6 * scale,
            slack=slack,
            flags=tuple(flag_names(int(f)) for f in lie.flags),
            modified=bool(np.any(u != u_ref)),
            solver=solver,
            solve_time_s=time.perf_counter() - t0,
            lie=lie,
        )
        return u, info

    def __repr__(self) -> str:
        return (
            f"SafetyFilter(model={self.model.name!r}, barrier={self.barrier!r}, gamma={self.gamma}, "
            f"robot_radius={self.robot_radius}, margin={self.margin})"
        )


_F64 = np.dtype(np.float64)



def _floats(value: Any, size: int) -> list | None:
    """``value`` as a list of ``size`` finite floats, or None to defer to the strict checker."""
    if type(value) is np.ndarray:
        if value.dtype is not _F64 or value.shape != (size,):
            return None
        out = value.tolist()
    elif type(value) is list or type(value) is tuple:
        if len(value) != size:
            return None
        try:
            out = [float(e) for e in value]
        except (TypeError, ValueError):
            return None
    else:
        return None
    # finite iff 0 * sum == 0 (a NaN/inf or an overflowing sum fails; the strict check then decides)
    return out if sum(out) * 0.0 == 0.0 else None


class _FastState:
    """Per-filter constants of the fast path of :meth:`SafetyFilter.__call__`.

    The fast path computes the maths of :meth:`SafetyFilter.call_reference`
    with Python floats: the model's ``_point_lists`` (float twin of
    :meth:`~c3bf.models.base.Model.point`), the barrier's
    :meth:`~c3bf.barriers.base.Barrier.scalar_value_and_grad`, the closed form
    (:mod:`c3bf.qp.floats`) or DAQP called on preallocated bound vectors, and
    a :class:`FilterInfo` whose arrays are built when first read.  Anything
    unusual (a projected obstacle, a non-Obstacle, a wrong dimension, input
    needing the strict checks) is handed back to the reference path, which
    raises the same errors as before.  The planar two-input case (unicycle,
    bicycle, point2d) is written out by hand.
    """

    def __init__(self, filt: "SafetyFilter") -> None:
        model, barrier = filt.model, filt.barrier
        self.model, self.barrier, self.u_min, self.u_max, self.W = model, barrier, filt.u_min, filt.u_max, filt.W
        self.kernel = barrier.fast_kernel()
        self.kin = model._point_lists if paired(type(model), "point", "_point_lists") else (
            lambda x, _m=model: Model._point_lists(_m, x)
        )
        self.n, self.m, self.d = model.n, model.m, model.dim
        self.planar2 = self.m == 2 and self.d == 2
        self.needs_axes = bool(getattr(barrier, "scalar_needs_axes", False))
        self.project_kinds = tuple(barrier.project_kinds)
        self.w = None if filt._w_diag is None else filt._w_diag.tolist()
        self.lo = None if filt._lo is None else filt._lo.tolist()
        self.hi = None if filt._hi is None else filt._hi.tolist()
        self.umin, self.umax = filt.u_min.tolist(), filt.u_max.tolist()
        self.W_rows = filt.W.tolist()
        self.H = np.ascontiguousarray(2.0 * filt.W)
        self.bufs: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def _daqp_buffers(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        buf = self.bufs.get(k)
        if buf is None:
            m = self.m
            bu = np.full(m + k, INF)
            bl = np.full(m + k, -INF)
            if self.lo is not None:
                bl[:m] = self.lo
                bu[:m] = self.hi
            buf = self.bufs[k] = (bu, bl, np.zeros(m + k, dtype=np.int32))
        return buf

    def _radius(self, ob: Obstacle, rr: float, mg: float) -> float | None:
        """Enclosing radius as :func:`stack_obstacles` computes it; None: needs the reference path."""
        kind = ob.kind
        if kind == "cylinder":
            if kind in self.project_kinds:
                return None
            r = ob.enclosing_radius(rr, mg, projected=False)
            return r if math.isfinite(r) else None
        return ob.radius + rr + mg

    def call2(self, filt: "SafetyFilter", x: Any, u_ref: Any, obstacles: Any, t0: float):
        """:meth:`call` written out for planar models with two inputs (unicycle, bicycle, point2d)."""
        if type(x) is np.ndarray and x.dtype is _F64 and x.shape == (self.n,):
            xl = x.tolist()
            if not sum(xl) * 0.0 == 0.0:
                xl = filt.model.check_state(x).tolist()
        else:
            xl = _floats(x, self.n)
            if xl is None:
                xl = filt.model.check_state(x).tolist()
        if type(u_ref) is np.ndarray and u_ref.dtype is _F64 and u_ref.shape == (2,):
            ur = u_ref.tolist()
            r0, r1 = ur
        elif type(u_ref) is list and len(u_ref) == 2 and type(u_ref[0]) is float and type(u_ref[1]) is float:
            r0, r1 = ur = u_ref
            ur = [r0, r1]
        else:
            ur = _floats(u_ref, 2)
            if ur is None:
                ur = filt.model.check_input(u_ref, "reference input u_ref").tolist()
            r0, r1 = ur
        if not (r0 + r1) * 0.0 == 0.0:
            ur = filt.model.check_input(u_ref, "reference input u_ref").tolist()
            r0, r1 = ur
        if isinstance(obstacles, Obstacle):
            obstacles = (obstacles,)
        rr, mg, gamma = filt.robot_radius, filt.margin, filt.gamma
        kern, needs_axes = self.kernel, self.needs_axes
        (px, py), (wx, wy), (ax, ay), ((b00, b10), (b01, b11)), bp = self.kin(xl)
        if bp is not None:
            (c00, c10), (c01, c11) = bp
        rows: list = []
        append = rows.append
        for ob in obstacles:
            if not isinstance(ob, Obstacle):
                return None
            c = ob.center
            if c.shape[0] != 2:
                return None
            if ob.kind == "circle" or ob.kind == "ellipse":
                r = ob.radius + rr + mg
            else:
                return None
            cx, cy = c.tolist()
            vx, vy = ob.velocity.tolist()
            if not (cx + cy + vx + vy) * 0.0 == 0.0:  # non-finite (or huge): the reference path decides
                return None
            p = (cx - px, cy - py)
            v = (vx - wx, vy - wy)
            h, (hp0, hp1), (hv0, hv1), fl = kern(
                p, v, r, [a + rr + mg for a in ob.axes.tolist()] if needs_axes else None
            )
            lf = (hp0 * v[0] + hp1 * v[1]) - (hv0 * ax + hv1 * ay)
            g0 = -(hv0 * b00 + hv1 * b10)
            g1 = -(hv0 * b01 + hv1 * b11)
            if bp is not None:
                g0 = g0 - (hp0 * c00 + hp1 * c10)
                g1 = g1 - (hp0 * c01 + hp1 * c11)
            tol = NO_INPUT_TOL * ((abs(hp0) + abs(hp1)) + (abs(hv0) + abs(hv1)) + 1e-300)
            if abs(g0) <= tol and abs(g1) <= tol:
                fl |= FLAG_NO_INPUT
            append((h, lf, (g0, g1), fl, (hp0, hp1), (hv0, hv1), p, v, r, -(lf + gamma * h)))
        k = len(rows)
        lo = self.lo
        if k == 0:
            solver = "none"
            u = [min(max(a, b), c) for a, b, c in zip(ur, self.umin, self.umax)]
            status = "optimal"
        elif k == 1 and self.w is not None and filt.slack_penalty is None:
            solver = "closed_form"
            row = rows[0]
            u, status = closed_form_2(self.w, ur, row[2], row[9], lo, self.hi)
        else:
            solver = "daqp"
            u, status = self._solve_daqp(filt, ur, rows, k, 2)
        u0, u1 = u
        if not (u0 + u1) * 0.0 == 0.0 and not (math.isfinite(u0) and math.isfinite(u1)):
            u = [min(max(a, b), c) for a, b, c in zip(ur, self.umin, self.umax)]
            u0, u1 = u
            status = "error"
        res_ = [row[2][0] * u0 + row[2][1] * u1 - row[9] for row in rows]
        return np.array(u), _fast_info(filt, rows, res_, status, solver, u0 != r0 or u1 != r1, 2, 2, t0)

    def _solve_daqp(self, filt: "SafetyFilter", ur: list, rows: list, k: int, m: int) -> tuple[list, str]:
        """DAQP (or the slack QP) on the stacked rows, then the least-violation fallback if infeasible."""
        lo, hi = self.lo, self.hi
        B = [row[9] for row in rows]
        A = np.array([row[2] for row in rows], dtype=float).reshape(k, m)
        if filt.slack_penalty is not None:
            res = solve_daqp(filt.W, np.array(ur), A, np.array(B), filt._lo, filt._hi, filt.slack_penalty)
            u, status = res.u.tolist(), res.status
        else:
            bu, bl, sense = self._daqp_buffers(k)
            bl[m:] = B
            if self.w is not None:  # diagonal W: (W u_ref)_i = w_i u_i exactly
                f = np.array([-2.0 * (wi * ui) for wi, ui in zip(self.w, ur)])
            else:
                f = np.array([-2.0 * sum([wij * uj for wij, uj in zip(wrow, ur)]) for wrow in self.W_rows])
            xs, _fval, exitflag, _info = daqp.solve(self.H, f, A, bu, bl, sense, primal_tol=DAQP_PRIMAL_TOL)
            xs = xs.tolist()
            if (exitflag == 1 or exitflag == 2) and sum(xs) * 0.0 == 0.0:
                u = xs[:m] if lo is None else [min(max(a, b), c) for a, b, c in zip(xs, lo, hi)]
                status = "optimal"
            else:
                status = "infeasible" if exitflag == -1 else "error"
                u = list(ur) if lo is None else [min(max(a, b), c) for a, b, c in zip(ur, lo, hi)]
        if status == "infeasible" and filt.fallback != "penalty":
            res = filt._least_violation(filt.W, np.array(ur), A, np.asarray(B, dtype=float), filt._lo, filt._hi)
            u, status = res.u.tolist(), res.status
        elif status == "infeasible":  # same slack QP as solve_least_violation, DAQP on direct buffers
            uu, ss = solve_least_violation_rows(filt.W, np.array([ur]), A[None], np.array([B]), filt._lo, filt._hi)
            u, status = uu[0].tolist(), str(ss[0])
        return u, status

    def call(self, filt: "SafetyFilter", x: Any, u_ref: Any, obstacles: Any, t0: float):
        n, m, d = self.n, self.m, self.d
        if type(x) is np.ndarray and x.dtype is _F64 and x.shape == (n,):
            xl = x.tolist()
            if not sum(xl) * 0.0 == 0.0:
                xl = filt.model.check_state(x).tolist()
        else:
            xl = _floats(x, n)
            if xl is None:
                xl = filt.model.check_state(x).tolist()
        ur = _floats(u_ref, m)
        if ur is None:
            ur = filt.model.check_input(u_ref, "reference input u_ref").tolist()
        if isinstance(obstacles, Obstacle):
            obstacles = (obstacles,)
        rr, mg, gamma = filt.robot_radius, filt.margin, filt.gamma
        kern, needs_axes = self.kernel, self.needs_axes
        pos, vel, a0, bv, bp = self.kin(xl)
        rows: list = []
        append = rows.append
        if d == 2:
            px, py = pos
            wx, wy = vel
            ax, ay = a0
            if m == 2:
                (b00, b10), (b01, b11) = bv
                if bp is not None:
                    (c00, c10), (c01, c11) = bp
        else:
            px, py, pz = pos
            wx, wy, wz = vel
            ax, ay, az = a0
            unroll = bp is None and (m == 3 or m == 4)
            if unroll:
                (e00, e01, e02), (e10, e11, e12), (e20, e21, e22) = bv[:3]
                if m == 4:
                    e30, e31, e32 = bv[3]
        for ob in obstacles:
            if not isinstance(ob, Obstacle):
                return None
            c = ob.center
            if c.shape[0] != d:
                return None
            if ob.kind in ("circle", "sphere", "ellipse", "ellipsoid"):
                r = ob.radius + rr + mg
            else:
                r = self._radius(ob, rr, mg)
                if r is None:
                    return None
            cl = c.tolist()
            cv = ob.velocity.tolist()
            if not (sum(cl) + sum(cv)) * 0.0 == 0.0:  # non-finite (or huge): the reference path decides
                return None
            axes = [a + rr + mg for a in ob.axes.tolist()] if needs_axes else None
            if d == 2:
                p = (cl[0] - px, cl[1] - py)
                v = (cv[0] - wx, cv[1] - wy)
                h, hp, hv, fl = kern(p, v, r, axes)
                hp0, hp1 = hp
                hv0, hv1 = hv
                lf = (hp0 * v[0] + hp1 * v[1]) - (hv0 * ax + hv1 * ay)
                scale = (abs(hp0) + abs(hp1)) + (abs(hv0) + abs(hv1)) + 1e-300
                if m == 2:
                    g0 = -(hv0 * b00 + hv1 * b10)
                    g1 = -(hv0 * b01 + hv1 * b11)
                    if bp is not None:
                        g0 = g0 - (hp0 * c00 + hp1 * c10)
                        g1 = g1 - (hp0 * c01 + hp1 * c11)
                    lg = (g0, g1)
                    if abs(g0) <= NO_INPUT_TOL * scale and abs(g1) <= NO_INPUT_TOL * scale:
                        fl |= FLAG_NO_INPUT
                else:
                    lg = [-(hv0 * col[0] + hv1 * col[1]) for col in bv]
                    if bp is not None:
                        lg = [g - (hp0 * col[0] + hp1 * col[1]) for g, col in zip(lg, bp)]
                    if max(map(abs, lg)) <= NO_INPUT_TOL * scale:
                        fl |= FLAG_NO_INPUT
            else:
                p = (cl[0] - px, cl[1] - py, cl[2] - pz)
                v = (cv[0] - wx, cv[1] - wy, cv[2] - wz)
                h, hp, hv, fl = kern(p, v, r, axes)
                hp0, hp1, hp2 = hp
                hv0, hv1, hv2 = hv
                lf = (hp0 * v[0] + hp1 * v[1] + hp2 * v[2]) - (hv0 * ax + hv1 * ay + hv2 * az)
                if unroll:
                    g0 = -(hv0 * e00 + hv1 * e01 + hv2 * e02)
                    g1 = -(hv0 * e10 + hv1 * e11 + hv2 * e12)
                    g2 = -(hv0 * e20 + hv1 * e21 + hv2 * e22)
                    if m == 4:
                        g3 = -(hv0 * e30 + hv1 * e31 + hv2 * e32)
                        lg = (g0, g1, g2, g3)
                        gmax = max(abs(g0), abs(g1), abs(g2), abs(g3))
                    else:
                        lg = (g0, g1, g2)
                        gmax = max(abs(g0), abs(g1), abs(g2))
                else:
                    lg = [-(hv0 * e0 + hv1 * e1 + hv2 * e2) for e0, e1, e2 in bv]
                    if bp is not None:
                        lg = [g - (hp0 * e0 + hp1 * e1 + hp2 * e2) for g, (e0, e1, e2) in zip(lg, bp)]
                    gmax = max(map(abs, lg))
                if gmax <= NO_INPUT_TOL * ((abs(hp0) + abs(hp1) + abs(hp2)) + (abs(hv0) + abs(hv1) + abs(hv2)) + 1e-300):
                    fl |= FLAG_NO_INPUT
            append((h, lf, lg, fl, hp, hv, p, v, r, -(lf + gamma * h)))
        k = len(rows)
        lo, hi = self.lo, self.hi
        solver = "none"
        if k == 0:
            u = [min(max(a, b), c) for a, b, c in zip(ur, self.umin, self.umax)]
            status = "optimal"
        elif k == 1 and self.w is not None and filt.slack_penalty is None:
            solver = "closed_form"
            row = rows[0]
            if m == 2:
                u, status = closed_form_2(self.w, ur, row[2], row[9], lo, hi)
            else:
                u, status = closed_form_floats(self.w, ur, list(row[2]), row[9], lo, hi)
        else:
            solver = "daqp"
            u, status = self._solve_daqp(filt, ur, rows, k, m)
        if not sum(u) * 0.0 == 0.0 and not all(map(math.isfinite, u)):  # never hand NaN to an actuator
            u = [min(max(a, b), c) for a, b, c in zip(ur, self.umin, self.umax)]
            status = "error"
        if m == 2:
            u0, u1 = u
            res_ = [row[2][0] * u0 + row[2][1] * u1 - row[9] for row in rows]
        elif m == 4:
            u0, u1, u2, u3 = u
            res_ = [(g[0] * u0 + g[1] * u1 + g[2] * u2 + g[3] * u3) - row[9] for row in rows for g in (row[2],)]
        else:
            res_ = [sum([a * b for a, b in zip(row[2], u)]) - row[9] for row in rows]
        return np.array(u), _fast_info(filt, rows, res_, status, solver, u != ur, m, d, t0)



def _fast_info(
    filt: "SafetyFilter", rows: list, res_: list, status: str, solver: str, modified: bool, m: int, d: int, t0: float
) -> FilterInfo:
    """Final status check and the lazily filled :class:`FilterInfo` of the fast paths."""
    if status == "optimal":
        for rj, row in zip(res_, rows):
            if -rj > FEAS_TOL * (1.0 + abs(row[9])):
                status = "relaxed" if filt.slack_penalty is not None else "infeasible"
                break
    info = object.__new__(FilterInfo)
    object.__setattr__(info, "__dict__", {
        "status": status,
        "modified": modified,
        "solver": solver,
        "_lazy": (rows, res_, m, d),
        "solve_time_s": time.perf_counter() - t0,
    })
    return info
