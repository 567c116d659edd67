"""Batched CBF-QP safety filter: B states filtered at once, same answers as :class:`~c3bf.SafetyFilter`.

For every row ``b`` of the batch the filter solves the QP of
:mod:`c3bf.filter` (paper eq. 10),

.. math::

    u_b^* = \\arg\\min_u (u - u_{ref,b})^T W (u - u_{ref,b})
    \\ \\text{s.t.}\\ L_f h_{bj} + L_g h_{bj} u + \\gamma h_{bj} \\ge 0,\\
    u_{min} \\le u \\le u_{max},

for planar models with two inputs (unicycle, bicycle, point2d).  The Lie
derivatives are the barrier's vectorised ``value_and_grad`` over all
``B x N`` (robot, obstacle) pairs with the model's vectorised point
kinematics, i.e. the same maths as :meth:`c3bf.barriers.Barrier.lie_batch`.
The QP is solved exactly by :func:`c3bf.batch.qp2.solve_qp2` (active-set
enumeration with KKT checks; the box edges are constraint rows).

Fallbacks, as the single-state filter:

* one obstacle (``N = 1``) and diagonal ``W``: an infeasible row returns the
  box point maximising ``a.u`` (ties toward ``u_ref``), as the closed form;
* otherwise an infeasible row is handed to
  :func:`c3bf.qp.solve_least_violation` (the single filter's fallback, row
  by row: it is the rare case), status ``"infeasible"``.

Differences from the single-state filter (documented, tested): where DAQP
accepts a point that violates a constraint by less than its own primal
tolerance, the exact enumeration projects instead, so the two can differ by
about that tolerance (1e-6 relative) on nearly-degenerate rows; the
``solver`` diagnostic is ``"enumeration"``.

Backends (``backend=``): ``"numpy"`` is the vectorised implementation above;
``"numba"`` (optional extra ``fast``: ``pip install 'c3bf[fast]'``) runs
compiled kernels (:mod:`c3bf.batch._kernels`) that compute the same
kinematics, barrier, Lie derivatives and enumeration row by row, with the
same floating-point operations and tolerances; rows that need the
least-violation QP still go through the same DAQP fallback.  ``"auto"``
(default) takes numba when it is importable and the model and barrier are
built-in ones it covers (unicycle, bicycle, bicycle-exact, point2d;
c3bf, c3bf-projection, hocbf, ho-sqrt, ellipse), numpy otherwise.  The first
numba call compiles the kernels (a few seconds, cached on disk afterwards).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from c3bf.barriers.base import FLAG_NO_INPUT, NO_INPUT_TOL, Barrier, flag_names
from c3bf.batch.qp2 import solve_qp2
from c3bf.errors import C3BFInputError
from c3bf.filter import FEAS_TOL, SafetyFilter
from c3bf.geometry import Obstacle
from c3bf.models.base import Model
from c3bf.qp import solve_least_violation_rows

__all__ = ["BatchSafetyFilter", "BatchInfo", "obstacle_arrays"]

STATUS_NAMES = ("optimal", "infeasible", "error")
_STATUS_CODE = {name: i for i, name in enumerate(STATUS_NAMES)}
BACKENDS = ("auto", "numba", "numpy")


def numba_available() -> bool:
    """Whether the compiled backend can be used (numba importable)."""
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


def _numba_model(model: Model) -> tuple[int, float] | None:
    """``(kind, parameter)`` of the compiled kinematics, or None for a model the kernels do not cover."""
    from c3bf.models.bicycle import Bicycle, BicycleExact
    from c3bf.models.point_mass import PointMass2D
    from c3bf.models.unicycle import Unicycle

    t = type(model)  # exact classes only: a subclass may change point()
    if t is Unicycle:
        return 0, float(model.params.l)
    if t is Bicycle or t is BicycleExact:
        return 1, float(model.params.l_r)
    if t is PointMass2D:
        return 2, 0.0
    return None


def _numba_barrier(barrier: Barrier) -> tuple[int, float] | None:
    """``(kind, parameter)`` of the compiled barrier, or None."""
    from c3bf.barriers.cone import CollisionConeCBF, ProjectionC3BF
    from c3bf.barriers.ellipse import EllipseCBF
    from c3bf.barriers.hocbf import HOCBF, HOSqrtCBF

    t = type(barrier)  # ProjectionC3BF equals c3bf on planar obstacles (it projects cylinders only)
    if t is CollisionConeCBF or t is ProjectionC3BF:
        return 0, 0.0
    if t is HOCBF:
        return 1, float(barrier.k1)
    if t is HOSqrtCBF:
        return 2, float(barrier.k)
    if t is EllipseCBF:
        return 3, 0.0
    return None


def _numba_consts() -> np.ndarray:
    from c3bf.barriers import base
    from c3bf.batch import qp2

    return np.array([base.BAND, base.LOW_SPEED * base.LOW_SPEED, base.SPEED_EPS, NO_INPUT_TOL, qp2.FEAS_REL,
                     qp2.MULT_TOL, qp2.DET_TOL, FEAS_TOL])


def _resolve_backend(backend: str, model: Model, barrier: Barrier) -> str:
    if backend not in BACKENDS:
        raise C3BFInputError(f"BatchSafetyFilter backend: expected one of {BACKENDS}, got {backend!r}")
    if backend == "numpy":
        return "numpy"
    covered = _numba_model(model) is not None and _numba_barrier(barrier) is not None
    if backend == "auto":
        return "numba" if covered and numba_available() else "numpy"
    if not numba_available():
        raise C3BFInputError("BatchSafetyFilter backend='numba': numba is not installed (pip install 'c3bf[fast]')")
    if not covered:
        raise C3BFInputError(
            f"BatchSafetyFilter backend='numba': expected a built-in unicycle/bicycle/point2d model and a "
            f"c3bf/hocbf/ho-sqrt/ellipse barrier, got {type(model).__name__} with {type(barrier).__name__}"
        )
    return "numba"


@dataclass(frozen=True)
class BatchInfo:
    """Diagnostics of one batched call (B rows, N obstacles).

    Attributes
    ----------
    status : ndarray of str, shape (B,)
        ``"optimal"``, ``"infeasible"`` (fallback used) or ``"error"``, as :class:`c3bf.FilterInfo`.
    h, Lf_h : ndarray, shape (B, N)
    Lg_h : ndarray, shape (B, N, 2)
    residual : ndarray, shape (B, N)
        ``Lf_h + Lg_h u + gamma h`` at the returned ``u``.
    active : ndarray of bool, shape (B, N)
    slack : ndarray, shape (B, N)
        Violation left (zero when optimal).
    flags : ndarray of int, shape (B, N)
        Bit flags (:data:`c3bf.barriers.FLAG_LOW_SPEED` ...); :meth:`flag_names` decodes one.
    modified : ndarray of bool, shape (B,)
    r : ndarray, shape (B, N)
        Enclosing radius enforced, m.
    """

    status: np.ndarray
    h: np.ndarray
    Lf_h: np.ndarray
    Lg_h: np.ndarray
    residual: np.ndarray
    active: np.ndarray
    slack: np.ndarray
    flags: np.ndarray
    modified: np.ndarray
    r: np.ndarray

    @property
    def ok(self) -> np.ndarray:
        """Rows where every constraint holds."""
        return self.status == "optimal"

    @property
    def min_h(self) -> np.ndarray:
        """Smallest barrier value per row (``inf`` without obstacles)."""
        return self.h.min(axis=1) if self.h.shape[1] else np.full(self.h.shape[0], math.inf)

    def flag_names(self, row: int, obstacle: int) -> tuple[str, ...]:
        """Names of the flags of one (row, obstacle) pair."""
        return flag_names(int(self.flags[row, obstacle]))


def obstacle_arrays(obstacles: Sequence[Obstacle]) -> dict[str, np.ndarray]:
    """Circles/ellipses as the arrays :meth:`BatchSafetyFilter.__call__` takes.

    Returns ``{"centers": (N, 2), "velocities": (N, 2), "radii": (N,), "axes": (N, 2)}``
    (``radii`` is the largest semi-axis, as :attr:`c3bf.Obstacle.radius`).
    """
    obs = list(obstacles)
    for i, ob in enumerate(obs):
        if not isinstance(ob, Obstacle) or ob.dim != 2 or ob.kind not in ("circle", "ellipse"):
            raise C3BFInputError(f"obstacle {i}: expected a planar c3bf.Obstacle (circle or ellipse), got {ob!r}")
    n = len(obs)
    return {
        "centers": np.array([ob.center for ob in obs], dtype=float).reshape(n, 2),
        "velocities": np.array([ob.velocity for ob in obs], dtype=float).reshape(n, 2),
        "radii": np.array([ob.radius for ob in obs], dtype=float).reshape(n),
        "axes": np.array([ob.axes for ob in obs], dtype=float).reshape(n, 2),
    }


class BatchSafetyFilter:
    """Filter B states at once (see module docstring); parameters as :class:`c3bf.SafetyFilter`.

    Parameters
    ----------
    model : Model
        A planar two-input model (``unicycle``, ``bicycle``, ``point2d``).
    barrier : Barrier or str
    gamma : float
    weights : array_like, optional
        Diagonal (2,) or full (2, 2) SPD ``W``.
    u_min, u_max : array_like, optional
        Input bounds (default: the model's); ``inf`` entries remove a bound.
    robot_radius : float, optional
        ``w/2``, m (default: the model's).
    margin : float
        Added to every enclosing radius, m.
    max_obstacles : int
        Largest ``N`` accepted (the enumeration grows as ``N^3`` on rows that
        need two active constraints), default 20.
    backend : {"auto", "numba", "numpy"}
        Implementation (see module docstring); :attr:`backend` holds the one
        chosen (``"numba"`` or ``"numpy"``).
    parallel : bool
        numba backend only: split the rows over all cores (``prange``, numba's
        threading layer).  Off by default: the serial kernel is safe to call
        from threads and from forked worker processes (numba's GNU OpenMP layer
        is not fork-safe once used); same results either way.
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
        max_obstacles: int = 20,
        backend: str = "auto",
        parallel: bool = False,
    ) -> None:
        # the single-state filter validates everything and is the fallback for infeasible rows
        self.single = SafetyFilter(model, barrier, gamma, weights, u_min, u_max, robot_radius, margin)
        if model.m != 2 or model.dim != 2:
            raise C3BFInputError(
                f"BatchSafetyFilter: expected a planar model with 2 inputs (unicycle, bicycle, point2d), "
                f"got {model.name!r} with m={model.m}, dim={model.dim}"
            )
        s = self.single
        if s.barrier.projects(Obstacle([0.0, 0.0], radius=1.0)):
            raise C3BFInputError(f"BatchSafetyFilter: barrier {s.barrier.name!r} projects planar obstacles")
        self.model, self.barrier, self.gamma = model, s.barrier, s.gamma
        self.W = s.W
        self.Winv = np.linalg.inv(s.W)
        self.u_min, self.u_max = s.u_min, s.u_max
        self.robot_radius, self.margin = s.robot_radius, s.margin
        self.max_obstacles = int(max_obstacles)
        self.relative_degree = s.relative_degree
        rows, fixed = [], []
        for i in range(2):
            if math.isfinite(self.u_min[i]):
                rows.append((i, 1.0, self.u_min[i]))
                fixed.append((i, self.u_min[i]))
            if math.isfinite(self.u_max[i]):
                rows.append((i, -1.0, -self.u_max[i]))
                fixed.append((i, self.u_max[i]))
        self._box_G = np.zeros((len(rows), 2))
        self._box_g = np.zeros(len(rows))
        for k, (i, sgn, val) in enumerate(rows):
            self._box_G[k, i] = sgn
            self._box_g[k] = val
        self._box_fixed = fixed
        self._fixc = np.array([c for c, _v in fixed], dtype=np.int64)
        self._fixv = np.array([v for _c, v in fixed], dtype=float)
        self.backend = _resolve_backend(backend, model, s.barrier)
        if self.backend == "numba":
            from c3bf.batch import _kernels

            self._kern = _kernels
            self._kind, self._mpar = _numba_model(model)
            self._bk, self._bpar = _numba_barrier(s.barrier)
            self._consts = _numba_consts()
        self.parallel = bool(parallel)

    # ------------------------------------------------------------------
    def _obstacles(self, B: int, centers: Any, velocities: Any, radii: Any, axes: Any, check: bool = True):
        C = np.asarray(centers, dtype=float)
        if C.ndim == 2:
            C = np.broadcast_to(C, (B,) + C.shape)
        if C.ndim != 3 or C.shape[0] != B or C.shape[2] != 2:
            raise C3BFInputError(f"BatchSafetyFilter centers: expected shape (N, 2) or ({B}, N, 2), got {C.shape}")
        N = C.shape[1]
        if N > self.max_obstacles:
            raise C3BFInputError(f"BatchSafetyFilter: expected at most {self.max_obstacles} obstacles, got {N}")
        if velocities is None:
            V = np.zeros((B, N, 2))
        else:
            V = np.asarray(velocities, dtype=float)
            if V.ndim == 2:
                V = np.broadcast_to(V, (B,) + V.shape)
            if V.shape != (B, N, 2):
                raise C3BFInputError(
                    f"BatchSafetyFilter velocities: expected shape ({N}, 2) or ({B}, {N}, 2), got {V.shape}"
                )
        if axes is not None:
            Ax = np.asarray(axes, dtype=float)
            if Ax.ndim == 2:
                Ax = np.broadcast_to(Ax, (B,) + Ax.shape)
            if Ax.shape != (B, N, 2):
                raise C3BFInputError(f"BatchSafetyFilter axes: expected shape ({N}, 2) or ({B}, {N}, 2), got {Ax.shape}")
            R = Ax.max(axis=2) if radii is None else np.broadcast_to(np.asarray(radii, dtype=float), (B, N))
        else:
            if radii is None:
                raise C3BFInputError("BatchSafetyFilter: expected radii (N,) or (B, N) (or axes)")
            R = np.asarray(radii, dtype=float)
            if R.ndim == 1:
                R = np.broadcast_to(R, (B, N)) if R.shape == (N,) else R
            if R.shape != (B, N):
                raise C3BFInputError(f"BatchSafetyFilter radii: expected shape ({N},) or ({B}, {N}), got {R.shape}")
            Ax = np.broadcast_to(R[..., None], (B, N, 2))
        if not check:  # shapes only (the numba backend checks the values in compiled code)
            return C, V, R, Ax
        for name, arr in (("centers", C), ("velocities", V), ("radii", R), ("axes", Ax)):
            if not np.all(np.isfinite(arr)):
                raise C3BFInputError(f"BatchSafetyFilter {name}: expected finite values")
        if np.any(R <= 0) or np.any(Ax <= 0):
            raise C3BFInputError("BatchSafetyFilter: expected radii and axes > 0")
        return C, V, R, Ax

    def lie(self, x: Any, centers: Any, velocities: Any = None, radii: Any = None, axes: Any = None):
        """``h, L_f h, L_g h`` (B, N), (B, N), (B, N, 2), flags (B, N), enclosing radius (B, N).

        Same maths as :meth:`c3bf.barriers.Barrier.lie_batch`, over all (robot, obstacle) pairs.
        """
        X = self._states(x)
        B = X.shape[0]
        C, V, R, Ax = self._obstacles(B, centers, velocities, radii, axes)
        return self._lie(X, C, V, R, Ax)

    def _states(self, x: Any) -> np.ndarray:
        X = np.asarray(x, dtype=float)
        n = self.model.n
        if X.ndim != 2 or X.shape[1] != n:
            raise C3BFInputError(f"BatchSafetyFilter x: expected shape (B, {n}), got {X.shape}")
        if not np.all(np.isfinite(X)):
            raise C3BFInputError("BatchSafetyFilter x: expected finite values")
        return X

    def _lie(self, X, C, V, R, Ax):
        B, N = C.shape[0], C.shape[1]
        pos, vel, a0, Bv, Bp = self.model.point(X)
        P = C - pos[:, None, :]
        Vr = V - vel[:, None, :]
        rr, mg = self.robot_radius, self.margin
        r = R + rr + mg
        axes = Ax + rr + mg
        h, hp, hv, flags = self.barrier.value_and_grad(
            P.reshape(B * N, 2), Vr.reshape(B * N, 2), r.reshape(B * N), axes.reshape(B * N, 2)
        )
        h = h.reshape(B, N)
        hp = hp.reshape(B, N, 2)
        hv = hv.reshape(B, N, 2)
        flags = np.array(flags, dtype=np.int64).reshape(B, N)
        Lf = (hp[..., 0] * Vr[..., 0] + hp[..., 1] * Vr[..., 1]) - (
            hv[..., 0] * a0[:, None, 0] + hv[..., 1] * a0[:, None, 1]
        )
        Lg = np.empty((B, N, 2))
        for j in range(2):
            Lg[..., j] = -(hv[..., 0] * Bv[:, None, 0, j] + hv[..., 1] * Bv[:, None, 1, j])
            if Bp is not None:
                Lg[..., j] -= hp[..., 0] * Bp[:, None, 0, j] + hp[..., 1] * Bp[:, None, 1, j]
        scale = (np.abs(hp[..., 0]) + np.abs(hp[..., 1])) + (np.abs(hv[..., 0]) + np.abs(hv[..., 1])) + 1e-300
        no_input = np.maximum(np.abs(Lg[..., 0]), np.abs(Lg[..., 1])) <= NO_INPUT_TOL * scale
        if no_input.any():
            flags[no_input] |= FLAG_NO_INPUT
        return h, Lf, Lg, flags, r

    def __call__(
        self,
        x: Any,
        u_ref: Any,
        centers: Any,
        velocities: Any = None,
        radii: Any = None,
        axes: Any = None,
    ) -> tuple[np.ndarray, BatchInfo]:
        """Filter ``u_ref`` (B, 2) at states ``x`` (B, n) against N obstacles per row.

        Parameters
        ----------
        x : array_like, shape (B, n)
        u_ref : array_like, shape (B, 2)
        centers : array_like, shape (N, 2) (shared) or (B, N, 2)
            Obstacle centres, m.
        velocities : array_like, shape (N, 2) or (B, N, 2), optional
            Obstacle velocities, m/s (default: static).
        radii : array_like, shape (N,) or (B, N)
            Obstacle radii (largest semi-axis), m, before the robot radius and margin are added.
        axes : array_like, shape (N, 2) or (B, N, 2), optional
            Semi-axes (ellipse barrier); default ``radii`` in both axes.

        Returns
        -------
        u : ndarray, shape (B, 2)
            Safe inputs, never NaN.
        info : BatchInfo
        """
        X = self._states(x)
        B = X.shape[0]
        U = np.asarray(u_ref, dtype=float)
        if U.shape != (B, 2):
            raise C3BFInputError(f"BatchSafetyFilter u_ref: expected shape ({B}, 2), got {U.shape}")
        if not np.all(np.isfinite(U)):
            raise C3BFInputError("BatchSafetyFilter u_ref: expected finite values")
        if self.backend == "numba":
            return self._call_numba(X, U, centers, velocities, radii, axes)
        C, V, R, Ax = self._obstacles(B, centers, velocities, radii, axes)
        N = C.shape[1]
        h, Lf, Lg, flags, r = self._lie(X, C, V, R, Ax)
        b = -(Lf + self.gamma * h)
        lo, hi = self.u_min, self.u_max
        status = np.full(B, "optimal", dtype=object)
        if N == 0:
            u = np.clip(U, lo, hi)
        else:
            kb = self._box_g.shape[0]
            G = np.concatenate([Lg, np.broadcast_to(self._box_G, (B, kb, 2))], axis=1)
            g = np.concatenate([b, np.broadcast_to(self._box_g, (B, kb))], axis=1)
            fixed = np.array([(-1, 0.0)] * N + [(c, v) for c, v in self._box_fixed], dtype=float).reshape(-1, 2)
            u, ok = solve_qp2(self.Winv, self.W, U, G, g, fixed)
            u = np.clip(u, lo, hi)
            bad = np.flatnonzero(~ok)
            if bad.size:
                single = self.single
                if N == 1 and single._w_diag is not None:
                    a = Lg[bad, 0, :]
                    u0 = np.clip(U[bad], lo, hi)
                    u[bad] = np.where(a > 0, hi, np.where(a < 0, lo, u0))
                    status[bad] = "infeasible"
                else:
                    u[bad], status[bad] = solve_least_violation_rows(single.W, U[bad], Lg[bad], b[bad], single._lo, single._hi)
        bad_u = ~np.all(np.isfinite(u), axis=1)
        if np.any(bad_u):  # never hand NaN to an actuator
            u[bad_u] = np.clip(U[bad_u], lo, hi)
            status[bad_u] = "error"
        residual = np.einsum("bnd,bd->bn", Lg, u) - b
        slack = np.maximum(-residual, 0.0)
        viol = np.any(slack > FEAS_TOL * (1.0 + np.abs(b)), axis=1)
        status[(status == "optimal") & viol] = "infeasible"
        info = BatchInfo(
            status=status.astype(str),
            h=h,
            Lf_h=Lf,
            Lg_h=Lg,
            residual=residual,
            active=np.abs(residual) <= 1e-6 * (1.0 + np.abs(b)),
            slack=slack,
            flags=flags,
            modified=np.any(u != U, axis=1),
            r=r,
        )
        return u, info

    def _solve_numba(self, X, U, C, V, R, Ax, has_axes: bool):
        """Compiled filter on validated arrays: ``u, status codes, h, Lf, Lg, b, flags, r`` and diagnostics."""
        kern = self._kern
        X, U, C, V, R = (np.ascontiguousarray(a, dtype=float) for a in (X, U, C, V, R))
        Ax = np.ascontiguousarray(Ax, dtype=float) if has_axes else np.zeros((1, 1, 2))
        B, N = C.shape[0], C.shape[1]
        h, Lf, b, r, residual, slack = (np.empty((B, N)) for _ in range(6))
        Lg = np.empty((B, N, 2))
        flags = np.empty((B, N), dtype=np.int64)
        active = np.empty((B, N), dtype=bool)
        u = np.empty((B, 2))
        code = np.empty(B, dtype=np.int8)
        modified = np.empty(B, dtype=bool)
        single = self.single
        run = kern.filter_batch_parallel if self.parallel else kern.filter_batch
        run(self._kind, self._mpar, self._bk, self._bpar, self.gamma, X, U, C, V, R, Ax,
                          self.robot_radius, self.margin, self._box_G, self._box_g,
                          np.concatenate([np.full(N, -1, dtype=np.int64), self._fixc]),
                          np.concatenate([np.zeros(N), self._fixv]),
                          self.Winv, self.W, self.u_min, self.u_max, bool(N == 1 and single._w_diag is not None),
                          self._consts, h, Lf, Lg, b, flags, r, u, code, residual, active, slack, modified, has_axes)
        bad = np.flatnonzero(code == 3)
        if bad.size:  # the least-violation QP of the numpy backend (DAQP), then the same diagnostics
            ub, sb = solve_least_violation_rows(single.W, U[bad], Lg[bad], b[bad], single._lo, single._hi)
            u[bad] = ub
            code[bad] = [_STATUS_CODE[str(st)] for st in sb]
            kern.finish_rows(bad, U, Lg, b, self.u_min, self.u_max, self._consts, u, code, residual, active, slack,
                             modified)
        return u, code, h, Lf, Lg, b, flags, r, residual, active, slack, modified

    def _call_numba(self, X, U, centers, velocities, radii, axes) -> tuple[np.ndarray, BatchInfo]:
        B = X.shape[0]
        C, V, R, Ax = self._obstacles(B, centers, velocities, radii, axes, check=False)
        has_axes = axes is not None
        C, V, R = (np.ascontiguousarray(a, dtype=float) for a in (C, V, R))
        if has_axes:
            Ax = np.ascontiguousarray(Ax, dtype=float)
        if not self._kern.check_obstacles(C, V, R, Ax if has_axes else np.zeros((1, 1, 2)), has_axes):
            self._obstacles(B, centers, velocities, radii, axes)  # raises the numpy backend's message
        u, code, h, Lf, Lg, b, flags, r, residual, active, slack, modified = self._solve_numba(
            X, U, C, V, R, Ax, has_axes)
        info = BatchInfo(status=np.array(STATUS_NAMES)[code], h=h, Lf_h=Lf, Lg_h=Lg, residual=residual,
                         active=active, slack=slack, flags=flags, modified=modified, r=r)
        return u, info

    def __repr__(self) -> str:
        return f"BatchSafetyFilter(model={self.model.name!r}, barrier={self.barrier!r}, gamma={self.gamma})"
