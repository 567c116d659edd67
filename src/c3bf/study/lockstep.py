"""Vectorised lockstep simulation of many random encounters (planar, 2-input models).

Runs a batch of :class:`~c3bf.study.generators.Sample` s side by side, one
control step for all of them at a time, with numpy arrays of shape
``(B, ...)``.  Per step and per sample:

1. reference input ``u_ref`` from the same control laws (and default gains) as
   :mod:`c3bf.control` (unicycle PD, bicycle PD + Stanley, point-mass PD);
2. barrier values and gradients from the library's own barrier classes
   (``Barrier.value_and_grad`` on the stacked relative states), and the Lie
   derivatives of :mod:`c3bf.barriers.base`:
   ``L_f h = <dh/dp, v> - <dh/dv, a_0>``, ``L_g h = -dh/dv^T B_v - dh/dp^T B_p``;
3. the CBF-QP of :class:`c3bf.filter.SafetyFilter` (``W = I``, bounds inside)

   .. math:: \\min_u |u - u_{ref}|^2 \\ \\text{s.t.}\\ A u \\ge b,\\ u_{min} \\le u \\le u_{max},

   ``A = L_g h``, ``b = -(L_f h + \\gamma h)``, solved *exactly* by active-set
   enumeration in the plane: the minimiser of a strictly convex quadratic over
   a polygon is ``u_ref``, the projection of ``u_ref`` on one of the ``H``
   lines (constraints and box sides), or the intersection of two of them; the
   cheapest feasible candidate is the optimum.  When no candidate is feasible
   (tolerance ``1e-9 (1 + |b|)``) the step is *infeasible* and the input is the
   library's least-violating fallback :func:`c3bf.qp.solve_least_violation`;
4. zero-order hold over the control period ``dt_c = 0.05`` s, integrated with
   ``substeps`` classical RK4 steps of the *plant* (the exact kinematic
   bicycle for the car); the true clearance
   ``|c_j - p_v| - r_j - w/2`` is checked after every sub-step.

A run ends at a *crash* (true clearance below ``stop_clearance``, default
``-1 mm``; any negative clearance counts as a collision in the metrics, the
threshold only decides when a grazing run is stopped), when the reference point is within ``goal_tol`` of the goal, or at the horizon.
Obstacle lists are padded to the batch's largest count with masked entries
that never constrain and never collide; every per-sample quantity is
element-wise, so a sample's result does not depend on its batch-mates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from c3bf.barriers.base import Barrier, make_barrier
from c3bf.control import BicycleStanley, PointMassPD, UnicyclePD
from c3bf.errors import C3BFInputError
from c3bf.models.base import Model, make_model
from c3bf.batch.qp2 import solve_qp2
from c3bf.qp import solve_least_violation
from c3bf.study.generators import MODEL_SPECS, Sample

__all__ = ["LockstepRunner", "RunMetrics", "BATCH_MODELS"]

_FAR = 1.0e6
_BIG = 1.0e30


def _wrap(a: np.ndarray) -> np.ndarray:
    return np.arctan2(np.sin(a), np.cos(a))


# ---------------------------------------------------------------------- models
class _BatchModel:
    """Vectorised plant, reference controller and reference-point kinematics of one model."""

    def __init__(self, model: Model) -> None:
        self.model = model
        self.lo = np.asarray(model.u_min, dtype=float)
        self.hi = np.asarray(model.u_max, dtype=float)

    def setup(self, X0: np.ndarray, goal: np.ndarray) -> None:
        self.goal = goal
        self.start = self.position(X0)
        d = goal - self.start
        n = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
        self.direction = d / n[:, None]

    def position(self, X: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def kinematics(self, X: np.ndarray):
        """``p_v, v_v, a_0, B_v, B_p`` (``B_p`` None when zero), batched: the model's own vectorised kinematics."""
        return tuple(self.model.point(X))

    def reference(self, X: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def plant(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        raise NotImplementedError


class _Unicycle(_BatchModel):
    g = UnicyclePD.defaults

    def position(self, X):
        l = self.model.params.l
        return np.stack([X[:, 0] + l * np.cos(X[:, 2]), X[:, 1] + l * np.sin(X[:, 2])], axis=1)


    def reference(self, X):
        g = self.g
        th, v, w = X[:, 2], X[:, 3], X[:, 4]
        dp = self.goal - self.position(X)
        dist = np.hypot(dp[:, 0], dp[:, 1])
        th_d = np.where(dist > 1e-6, np.arctan2(dp[:, 1], dp[:, 0]), th)
        v_d = np.minimum(self.model.params.v_max, g["k_goal"] * dist) * np.maximum(np.cos(th_d - th), 0.0)
        U = np.stack([g["k_v"] * (v_d - v), g["k_theta"] * _wrap(th_d - th) - g["k_omega"] * w], axis=1)
        return np.clip(U, self.lo, self.hi)

    def plant(self, X, U):
        th, v, w = X[:, 2], X[:, 3], X[:, 4]
        return np.stack([v * np.cos(th), v * np.sin(th), w, U[:, 0], U[:, 1]], axis=1)


class _Bicycle(_BatchModel):
    g = BicycleStanley.defaults

    def position(self, X):
        return X[:, 0:2].copy()


    def reference(self, X):
        g, prm = self.g, self.model.params
        th, v = X[:, 2], X[:, 3]
        d = self.direction
        th_d = np.arctan2(d[:, 1], d[:, 0])
        front = np.stack([X[:, 0] + prm.l_f * np.cos(th), X[:, 1] + prm.l_f * np.sin(th)], axis=1)
        rel = front - self.start
        e = d[:, 1] * rel[:, 0] - d[:, 0] * rel[:, 1]
        delta = _wrap(th_d - th) + np.arctan2(g["k_stanley"] * e, g["softening"] + np.abs(v))
        delta = np.clip(delta, -g["delta_max"], g["delta_max"])
        along = (self.goal[:, 0] - X[:, 0]) * d[:, 0] + (self.goal[:, 1] - X[:, 1]) * d[:, 1]
        v_d = np.minimum(prm.v_max, g["k_goal"] * np.maximum(along, 0.0))
        beta = np.arctan(prm.l_r * np.tan(delta) / (prm.l_f + prm.l_r))
        return np.clip(np.stack([g["k_v"] * (v_d - v), beta], axis=1), self.lo, self.hi)

    def plant(self, X, U):
        th, v = X[:, 2], X[:, 3]
        a, beta = U[:, 0], U[:, 1]
        return np.stack(
            [v * np.cos(th + beta), v * np.sin(th + beta), v / self.model.params.l_r * np.sin(beta), a], axis=1
        )


class _Point2D(_BatchModel):
    g = PointMassPD.defaults

    def position(self, X):
        return X[:, 0:2].copy()


    def reference(self, X):
        vc = self.g["kp_pos"] * (self.goal - X[:, 0:2])
        n = np.hypot(vc[:, 0], vc[:, 1])
        V = self.model.params.v_max
        vc = vc * np.where(n > V, V / np.maximum(n, 1e-300), 1.0)[:, None]
        return np.clip(self.g["k_vel"] * (vc - X[:, 2:4]), self.lo, self.hi)

    def plant(self, X, U):
        return np.concatenate([X[:, 2:4], U], axis=1)


#: models the lockstep runner supports (a registry, not an if/elif chain)
BATCH_MODELS: dict[str, type[_BatchModel]] = {"unicycle": _Unicycle, "bicycle": _Bicycle, "point2d": _Point2D}


# ------------------------------------------------------------------------ QP
def solve_batch_qp(
    u_ref: np.ndarray, A: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Exact ``min |u - u_ref|^2`` s.t. ``A u >= b``, ``lo <= u <= hi`` for a batch of 2-input QPs.

    The box edges become constraint rows of :func:`c3bf.batch.qp2.solve_qp2`
    (the batched filter's exact active-set enumeration), with the bound values
    pinned exactly on active edges.

    Parameters
    ----------
    u_ref : (B, 2)
    A : (B, K, 2)
    b : (B, K)
        Rows with ``A = 0`` and ``b = -1e30`` are inactive padding (never violated,
        never part of an active pair).
    lo, hi : (2,)

    Returns
    -------
    u : (B, 2)
        The optimum where feasible, ``u_ref`` clipped elsewhere.
    feasible : (B,) bool
    """
    Bn, K = b.shape
    G = np.concatenate([A, np.broadcast_to(_BOX_G, (Bn, 4, 2))], axis=1)
    g = np.concatenate([b, np.broadcast_to(np.array([lo[0], -hi[0], lo[1], -hi[1]]), (Bn, 4))], axis=1)
    fixed = np.array([(-1.0, 0.0)] * K + [(0, lo[0]), (0, hi[0]), (1, lo[1]), (1, hi[1])], dtype=float)
    eye = np.eye(2)
    u, ok = solve_qp2(eye, eye, u_ref, G, g, fixed)
    u[~ok] = np.clip(u_ref[~ok], lo, hi)
    return u, ok


_BOX_G = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])


# ------------------------------------------------------------------- metrics
@dataclass
class RunMetrics:
    """Per-sample outcome arrays of one batch (all shape (B,))."""

    collided: np.ndarray
    min_clearance_m: np.ndarray
    reached_goal: np.ndarray
    time_to_goal_s: np.ndarray
    path_length_m: np.ndarray
    infeasible_steps: np.ndarray
    steps: np.ndarray
    filter_modified_steps: np.ndarray
    max_speed_mps: np.ndarray


class LockstepRunner:
    """Simulate a batch of samples in lockstep with one barrier (or unfiltered).

    Parameters
    ----------
    model : str or Model
        ``"unicycle"``, ``"bicycle"`` or ``"point2d"``.
    barrier : str, Barrier or None
        A barrier name (``c3bf``, ``hocbf``, ``ho-sqrt``, ``ellipse``), or
        ``None`` / ``"none"`` for the unfiltered reference controller.
    gamma : float
        Class-K gain, ``kappa(h) = gamma h``.
    margin : float
        Safety margin added to every enclosing radius, m.
    control_dt : float
        Control period, s.
    substeps : int
        RK4 steps per control period.
    stop_clearance : float
        A run stops once the true clearance is below this value, m (<= 0).
    """

    def __init__(
        self,
        model: str | Model,
        barrier: str | Barrier | None = "c3bf",
        gamma: float = 1.0,
        margin: float = 0.0,
        control_dt: float = 0.05,
        substeps: int = 2,
        stop_clearance: float = -1e-3,
    ) -> None:
        self.model = make_model(model) if isinstance(model, str) else model
        if self.model.name not in BATCH_MODELS:
            raise C3BFInputError(
                f"LockstepRunner: expected a model among {sorted(BATCH_MODELS)}, got {self.model.name!r}"
            )
        if barrier is None or barrier == "none":
            self.barrier: Barrier | None = None
        else:
            self.barrier = make_barrier(barrier) if isinstance(barrier, str) else barrier
        self.gamma = float(gamma)
        self.margin = float(margin)
        if not (self.gamma > 0 and math.isfinite(self.gamma)):
            raise C3BFInputError(f"LockstepRunner gamma: expected a finite number > 0, got {gamma!r}")
        if not (self.margin >= 0 and math.isfinite(self.margin)):
            raise C3BFInputError(f"LockstepRunner margin: expected a finite number >= 0, got {margin!r}")
        self.dt = float(control_dt)
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise C3BFInputError(f"LockstepRunner control_dt: expected a number > 0 (s), got {control_dt!r}")
        if int(substeps) != substeps or substeps < 1:
            raise C3BFInputError(f"LockstepRunner substeps: expected an integer >= 1, got {substeps!r}")
        self.substeps = int(substeps)
        self.stop_clearance = float(stop_clearance)
        if not self.stop_clearance <= 0.0:
            raise C3BFInputError(f"LockstepRunner stop_clearance: expected a number <= 0 (m), got {stop_clearance!r}")
        self.goal_tol = MODEL_SPECS[self.model.name].goal_tol
        self.R = self.model.default_radius

    def run(self, samples: Sequence[Sample], with_obstacles: bool = True) -> RunMetrics:
        """Simulate ``samples``; ``with_obstacles=False`` gives the obstacle-free reference runs."""
        B = len(samples)
        bm = BATCH_MODELS[self.model.name](self.model)
        X = np.stack([s.x0 for s in samples]).astype(float)
        goal = np.stack([s.goal for s in samples]).astype(float)
        bm.setup(X, goal)
        K = max((s.n_obstacles for s in samples), default=0) if with_obstacles else 0
        C0 = np.full((B, K, 2), _FAR)
        V = np.zeros((B, K, 2))
        Rt = np.full((B, K), 0.1)
        mask = np.zeros((B, K), dtype=bool)
        if K:
            for i, s in enumerate(samples):
                k = s.n_obstacles
                C0[i, :k], V[i, :k], Rt[i, :k], mask[i, :k] = s.centers, s.velocities, s.radii, True
                C0[i, k:] = _FAR * (1.0 + np.arange(K - k))[:, None]
        rr = Rt + self.R + self.margin
        horizon = np.array([s.horizon_s for s in samples])
        n_steps = int(math.ceil(horizon.max() / self.dt)) if B else 0

        active = np.ones(B, dtype=bool)
        collided = np.zeros(B, dtype=bool)
        reached = np.zeros(B, dtype=bool)
        t_goal = np.full(B, np.nan)
        min_clear = np.full(B, np.inf)
        path = np.zeros(B)
        infeas = np.zeros(B, dtype=np.int64)
        modified = np.zeros(B, dtype=np.int64)
        steps = np.zeros(B, dtype=np.int64)
        vmax = np.hypot(*bm.kinematics(X)[1].T) if B else np.zeros(0)
        h = self.dt / self.substeps

        def clearance(Xs: np.ndarray, t: float) -> np.ndarray:
            if K == 0:
                return np.full(Xs.shape[0], np.inf)
            p = bm.position(Xs)
            d = C0[act] + V[act] * t - p[:, None, :]
            cl = np.hypot(d[..., 0], d[..., 1]) - Rt[act] - self.R
            return np.where(mask[act], cl, np.inf).min(axis=1)

        act = np.arange(B)
        min_clear = np.minimum(min_clear, clearance(X, 0.0)) if K else min_clear
        collided |= min_clear < 0
        active &= ~(min_clear < self.stop_clearance)
        pos = bm.position(X)
        dist = np.hypot(*(goal - pos).T)
        newly = active & (dist <= self.goal_tol)
        reached |= newly
        t_goal[newly] = 0.0
        active &= ~newly

        for kstep in range(n_steps):
            t = kstep * self.dt
            active &= t < horizon - 1e-12
            act = np.flatnonzero(active)
            if act.size == 0:
                break
            Xa = X[act]
            bm_goal, bm_start, bm_dir = bm.goal, bm.start, bm.direction
            bm.goal, bm.start, bm.direction = goal[act], bm_start[act], bm_dir[act]
            U_ref = bm.reference(Xa)
            if self.barrier is not None and K:
                U, feas = self._filter(bm, Xa, U_ref, C0[act] + V[act] * t, V[act], rr[act], mask[act])
                infeas[act] += ~feas
                modified[act] += np.any(U != U_ref, axis=1)
            else:
                U = U_ref
            bm.goal, bm.start, bm.direction = bm_goal, bm_start, bm_dir
            p_prev = bm.position(Xa)
            cl_min = np.full(act.size, np.inf)
            for j in range(self.substeps):
                k1 = bm.plant(Xa, U)
                k2 = bm.plant(Xa + 0.5 * h * k1, U)
                k3 = bm.plant(Xa + 0.5 * h * k2, U)
                k4 = bm.plant(Xa + h * k3, U)
                Xa = Xa + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
                p_new = bm.position(Xa)
                path[act] += np.hypot(*(p_new - p_prev).T)
                p_prev = p_new
                if K:
                    cl_min = np.minimum(cl_min, clearance(Xa, t + (j + 1) * h))
            X[act] = Xa
            steps[act] += 1
            vmax[act] = np.maximum(vmax[act], np.hypot(*bm.kinematics(Xa)[1].T))
            min_clear[act] = np.minimum(min_clear[act], cl_min)
            collided[act[cl_min < 0]] = True
            hit = cl_min < self.stop_clearance
            dist = np.hypot(*(goal[act] - bm.position(Xa)).T)
            arrive = (~hit) & (dist <= self.goal_tol)
            reached[act[arrive]] = True
            t_goal[act[arrive]] = t + self.dt
            active[act[hit | arrive]] = False
        return RunMetrics(collided, min_clear, reached, t_goal, path, infeas, steps, modified, vmax)

    def _filter(self, bm, X, U_ref, C, Vo, rr, mask):
        pos, vel, a0, Bv, Bp = bm.kinematics(X)
        Bn, K = rr.shape
        p = C - pos[:, None, :]
        v = Vo - vel[:, None, :]
        axes = np.repeat(rr[..., None], 2, axis=2)
        hval, hp, hv, _flags = self.barrier.value_and_grad(
            p.reshape(-1, 2), v.reshape(-1, 2), rr.reshape(-1), axes.reshape(-1, 2)
        )
        hval = hval.reshape(Bn, K)
        hp = hp.reshape(Bn, K, 2)
        hv = hv.reshape(Bn, K, 2)
        Lf = hp[..., 0] * v[..., 0] + hp[..., 1] * v[..., 1] - (hv[..., 0] * a0[:, None, 0] + hv[..., 1] * a0[:, None, 1])
        A = -(hv[..., 0, None] * Bv[:, None, 0, :] + hv[..., 1, None] * Bv[:, None, 1, :])
        if Bp is not None:
            A = A - (hp[..., 0, None] * Bp[:, None, 0, :] + hp[..., 1, None] * Bp[:, None, 1, :])
        b = -(Lf + self.gamma * hval)
        A = np.where(mask[..., None], A, 0.0)
        b = np.where(mask, b, -_BIG)
        U, feas = solve_batch_qp(U_ref, A, b, bm.lo, bm.hi)
        for i in np.flatnonzero(~feas):
            m = mask[i]
            res = solve_least_violation(np.eye(2), U_ref[i], A[i, m], b[i, m], bm.lo, bm.hi)
            U[i] = res.u
        return U, feas
