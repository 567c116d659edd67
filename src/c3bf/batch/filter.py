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

Options as the single-state filter: ``slack_penalty`` (every row with an obstacle is solved as
its slack QP, DAQP row by row, status ``"relaxed"`` where slack was used) and ``fallback``
(the least-violation method).  Fallbacks, as the single-state filter:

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
same floating-point operations and tolerances.  Infeasible rows with
``fallback="exact"`` get the exact least-violating input inside the compiled
row loop (:func:`c3bf._numba.qp.least_violation_into`, the compiled twin of
:func:`c3bf.qp.solve_least_violation_exact` that the numpy backend calls:
equal to about 1e-7 of the box); with ``fallback="penalty"`` they go through
the single filter's DAQP slack QP in Python, row by row, as do all rows with
``slack_penalty``.  ``"auto"``
(default) takes numba when it is importable and the model and barrier are
built-in ones it covers (unicycle, bicycle, bicycle-exact, point2d;
c3bf, c3bf-projection, hocbf, ho-sqrt, ellipse), numpy otherwise.  The first
numba call compiles the kernels (a few seconds, cached on disk afterwards).
"""

from __future__ import annotations

import inspect
import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, Sequence

import numpy as np

from c3bf.barriers.base import FLAG_NO_INPUT, NO_INPUT_TOL, Barrier, flag_names
from c3bf.batch.qp2 import solve_qp2
from c3bf.errors import C3BFInputError
from c3bf.filter import FEAS_TOL, SafetyFilter
from c3bf.geometry import Obstacle
from c3bf.models.base import Model
from c3bf.qp import solve_daqp, solve_least_violation_rows

__all__ = ["BatchSafetyFilter", "BatchInfo", "Status", "obstacle_arrays"]



class Status(IntEnum):
    """Status of a filter call; the integer codes the compiled kernels write.

    Temporary twin of ``c3bf.filter.Status`` (branch filter-single, interface F): same members and
    values; replaced by an import of that one when the branches merge.
    """

    OPTIMAL = 0
    INFEASIBLE = 1
    ERROR = 2
    RELAXED = 3

    @property
    def label(self) -> str:
        """The status string of :class:`BatchInfo` / :class:`c3bf.FilterInfo` (``"optimal"`` ...)."""
        return self.name.lower()

    def __str__(self) -> str:
        return self.label


class ModelKind(IntEnum):
    """Reference-point kinematics compiled in :mod:`c3bf.batch._kernels`."""

    UNICYCLE = 0
    BICYCLE = 1
    POINT2D = 2


class BarrierKind(IntEnum):
    """Barriers compiled in :mod:`c3bf.batch._kernels`."""

    C3BF = 0
    HOCBF = 1
    HO_SQRT = 2
    ELLIPSE = 3


#: status strings indexed by code
_LABELS = np.array([s.label for s in sorted(Status)])
_CODE_OF = {s.label: int(s) for s in Status}
BACKENDS = ("auto", "numba", "numpy")
#: the default least-violation method: the single filter's (one source)
_SINGLE_FALLBACK = inspect.signature(SafetyFilter).parameters["fallback"].default


def numba_available() -> bool:
    """Whether the compiled backend can be used (numba importable)."""
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


def _numba_model(model: Model) -> tuple[ModelKind, float] | None:
    """``(kind, parameter)`` of the compiled kinematics, or None for a model the kernels do not cover."""
    from c3bf.models.bicycle import Bicycle, BicycleExact
    from c3bf.models.point_mass import PointMass2D
    from c3bf.models.unicycle import Unicycle

    t = type(model)  # exact classes only: a subclass may change point()
    if t is Unicycle:
        return ModelKind.UNICYCLE, float(model.params.l)
    if t is Bicycle or t is BicycleExact:
        return ModelKind.BICYCLE, float(model.params.l_r)
    if t is PointMass2D:
        return ModelKind.POINT2D, 0.0
    return None


def _numba_barrier(barrier: Barrier) -> tuple[BarrierKind, float] | None:
    """``(kind, parameter)`` of the compiled barrier, or None."""
    from c3bf.barriers.cone import CollisionConeCBF, ProjectionC3BF
    from c3bf.barriers.ellipse import EllipseCBF
    from c3bf.barriers.hocbf import HOCBF, HOSqrtCBF

    t = type(barrier)  # ProjectionC3BF equals c3bf on planar obstacles (it projects cylinders only)
    if t is CollisionConeCBF or t is ProjectionC3BF:
        return BarrierKind.C3BF, 0.0
    if t is HOCBF:
        return BarrierKind.HOCBF, float(barrier.k1)
    if t is HOSqrtCBF:
        return BarrierKind.HO_SQRT, float(barrier.k)
    if t is EllipseCBF:
        return BarrierKind.ELLIPSE, 0.0
    return None


def _numba_consts() -> np.ndarray:
    from c3bf.barriers import base
    from c3bf.batch import qp2

    from c3bf._numba import qp as compiled_qp

    return np.array([base.BAND, base.LOW_SPEED * base.LOW_SPEED, base.SPEED_EPS, NO_INPUT_TOL, qp2.FEAS_REL,
                     qp2.MULT_TOL, qp2.DET_TOL, FEAS_TOL, compiled_qp.FEAS_REL, compiled_qp.DEP_TOL])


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
    slack_penalty : float, optional
        ``rho`` of the relaxed QP (as :class:`c3bf.SafetyFilter`): every row with an obstacle is
        solved as the single filter's slack QP (DAQP, row by row), status ``"relaxed"`` where
        slack was used.  ``None`` (default): hard constraints.
    fallback : {"penalty", "exact"}
        The least-violation method for infeasible rows (as :class:`c3bf.SafetyFilter`).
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
        slack_penalty: float | None = None,
        fallback: str = _SINGLE_FALLBACK,
        max_obstacles: int = 20,
        backend: str = "auto",
        parallel: bool = False,
    ) -> None:
        # the single-state filter validates everything and is the fallback for infeasible rows
        self.single = SafetyFilter(model, barrier, gamma, weights, u_min, u_max, robot_radius, margin,
                                   slack_penalty, fallback)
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
        self.slack_penalty, self.fallback = s.slack_penalty, s.fallback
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

            self._kernels = _kernels
            kind, self._model_param = _numba_model(model)
            self._model_kind = int(kind)
            bkind, self._barrier_param = _numba_barrier(s.barrier)
            self._barrier_kind = int(bkind)
            self._consts = _numba_consts()
        self.parallel = bool(parallel)

    # ------------------------------------------------------------------
    def _obstacles(self, B: int, centers: Any, velocities: Any, radii: Any, axes: Any, check: bool = True,
                   mask: Any = None):
        """Obstacle arrays broadcast to (B, N, ...) and the mask (B, N) or None; values checked if ``check``."""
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
        M = self._mask(B, N, mask)
        if check:  # else shapes only (the numba backend checks the values in compiled code)
            self._check_values(C, V, R, Ax, M)
        return C, V, R, Ax, M

    @staticmethod
    def _check_values(C, V, R, Ax, mask) -> None:
        """Finite obstacle data, radii and axes > 0, on the present entries (masked ones are never read)."""
        if mask is None:
            sel = (C, V, R, Ax)
        else:
            sel = (C[mask], V[mask], R[mask], Ax[mask])
        for name, arr in zip(("centers", "velocities", "radii", "axes"), sel):
            if not np.all(np.isfinite(arr)):
                raise C3BFInputError(f"BatchSafetyFilter {name}: expected finite values")
        if np.any(sel[2] <= 0) or np.any(sel[3] <= 0):
            raise C3BFInputError("BatchSafetyFilter: expected radii and axes > 0")

    @staticmethod
    def _mask(B: int, N: int, mask: Any) -> np.ndarray | None:
        """The obstacle mask as (B, N) bool (True = present), or None when every entry is present."""
        if mask is None:
            return None
        M = np.asarray(mask)
        if M.dtype != np.bool_:
            raise C3BFInputError(f"BatchSafetyFilter mask: expected a bool array, got dtype {M.dtype}")
        if M.shape == (N,):
            M = np.broadcast_to(M, (B, N))
        if M.shape != (B, N):
            raise C3BFInputError(f"BatchSafetyFilter mask: expected shape ({N},) or ({B}, {N}), got {M.shape}")
        return None if M.all() else np.ascontiguousarray(M)

    def lie(self, x: Any, centers: Any, velocities: Any = None, radii: Any = None, axes: Any = None,
            mask: Any = None):
        """``h, L_f h, L_g h`` (B, N), (B, N), (B, N, 2), flags (B, N), enclosing radius (B, N).

        Same maths as :meth:`c3bf.barriers.Barrier.lie_batch`, over all (robot, obstacle) pairs;
        masked entries (``mask`` False) report ``h = inf``, ``L_f h = 0``, ``L_g h = 0``, flags 0, r 0.
        """
        X = self._states(x)
        B = X.shape[0]
        C, V, R, Ax, M = self._obstacles(B, centers, velocities, radii, axes, mask=mask)
        return self._lie(X, C, V, R, Ax, M)

    def _states(self, x: Any) -> np.ndarray:
        X = np.asarray(x, dtype=float)
        n = self.model.n
        if X.ndim != 2 or X.shape[1] != n:
            raise C3BFInputError(f"BatchSafetyFilter x: expected shape (B, {n}), got {X.shape}")
        if not np.all(np.isfinite(X)):
            raise C3BFInputError("BatchSafetyFilter x: expected finite values")
        return X

    def _lie(self, X, C, V, R, Ax, M=None):
        """Lie derivatives of every present (row, obstacle) pair; masked pairs get the neutral values."""
        B, N = C.shape[0], C.shape[1]
        pos, vel, a0, Bv, Bp = self.model.point(X)
        rr, mg = self.robot_radius, self.margin
        # the pairs evaluated: all, or the present ones (masked data is never read: it may be padding)
        bi, oj = (np.repeat(np.arange(B), N), np.tile(np.arange(N), B)) if M is None else np.nonzero(M)
        P = C[bi, oj] - pos[bi]
        Vr = V[bi, oj] - vel[bi]
        r = R[bi, oj] + rr + mg
        hh, hp, hv, fl = self.barrier.value_and_grad(P, Vr, r, Ax[bi, oj] + rr + mg)
        fl = np.array(fl, dtype=np.int64)
        a0p = a0[bi]
        lf = (hp[:, 0] * Vr[:, 0] + hp[:, 1] * Vr[:, 1]) - (hv[:, 0] * a0p[:, 0] + hv[:, 1] * a0p[:, 1])
        Bvp = Bv[bi]
        lg = np.empty((bi.size, 2))
        for j in range(2):
            lg[:, j] = -(hv[:, 0] * Bvp[:, 0, j] + hv[:, 1] * Bvp[:, 1, j])
            if Bp is not None:
                Bpp = Bp[bi]
                lg[:, j] -= hp[:, 0] * Bpp[:, 0, j] + hp[:, 1] * Bpp[:, 1, j]
        scale = (np.abs(hp[:, 0]) + np.abs(hp[:, 1])) + (np.abs(hv[:, 0]) + np.abs(hv[:, 1])) + 1e-300
        no_input = np.maximum(np.abs(lg[:, 0]), np.abs(lg[:, 1])) <= NO_INPUT_TOL * scale
        fl[no_input] |= FLAG_NO_INPUT
        h = np.full((B, N), math.inf)
        Lf = np.zeros((B, N))
        Lg = np.zeros((B, N, 2))
        flags = np.zeros((B, N), dtype=np.int64)
        rad = np.zeros((B, N))
        h[bi, oj], Lf[bi, oj], Lg[bi, oj], flags[bi, oj], rad[bi, oj] = hh, lf, lg, fl, r
        return h, Lf, Lg, flags, rad

    def _row_constraints(self, i: int, Lg, b, M) -> tuple[np.ndarray, np.ndarray]:
        """``A = L_g h``, ``b`` of row ``i``'s present obstacles (in order)."""
        if M is None:
            return Lg[i], b[i]
        return Lg[i, M[i]], b[i, M[i]]

    def _least_violation_row(self, i: int, U, A, bb) -> tuple[np.ndarray, str]:
        """The single filter's least-violation fallback (its ``fallback`` option) on one row."""
        single = self.single
        if self.fallback == "penalty":
            uk, sk = solve_least_violation_rows(single.W, U[i : i + 1], A[None], bb[None], single._lo, single._hi)
            return uk[0], str(sk[0])
        res = single._least_violation(single.W, U[i], A, bb, single._lo, single._hi)
        return res.u, res.status

    def _least_violation(self, rows: np.ndarray, U, Lg, b, M) -> tuple[np.ndarray, np.ndarray]:
        """The least-violation fallback on ``rows``, each with its present constraints only.

        One row per call: the row's answer must not depend on the other rows (a matrix product over
        several rows may round differently from the same product over one).
        """
        u = np.empty((rows.size, 2))
        status = np.empty(rows.size, dtype=object)
        for k, i in enumerate(rows):
            u[k], status[k] = self._least_violation_row(i, U, *self._row_constraints(i, Lg, b, M))
        return u, status

    def _relaxed(self, rows: np.ndarray, U, Lg, b, M) -> tuple[np.ndarray, np.ndarray]:
        """Rows solved as the single filter's slack QP (``slack_penalty``), each with its present constraints.

        ``min (u - u_ref)^T W (u - u_ref) + rho |s|^2`` s.t. ``L_f h_j + L_g h_j u + gamma h_j + s_j >= 0``,
        ``s >= 0``, ``u_min <= u <= u_max`` (DAQP); a failed solve takes the least-violation fallback.
        """
        single = self.single
        u = np.empty((rows.size, 2))
        status = np.empty(rows.size, dtype=object)
        for k, i in enumerate(rows):
            A, bb = self._row_constraints(i, Lg, b, M)
            res = solve_daqp(single.W, U[i], A, bb, single._lo, single._hi, self.slack_penalty)
            u[k], status[k] = res.u, res.status
            if res.status == "infeasible":
                u[k], status[k] = self._least_violation_row(i, U, A, bb)
        return u, status

    def __call__(
        self,
        x: Any,
        u_ref: Any,
        centers: Any,
        velocities: Any = None,
        radii: Any = None,
        axes: Any = None,
        mask: Any = None,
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
        mask : array_like of bool, shape (N,) or (B, N), optional
            True where an obstacle is present (default: all).  A masked entry is
            padding: its data is not read or checked, it never enters the QP (the
            row's ``u`` and status are those of the same row without it), and it
            reports ``h = inf``, ``Lf_h = 0``, ``Lg_h = 0``, ``residual = 0``,
            ``slack = 0``, ``active = False``, ``flags = 0``, ``r = 0``.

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
            return self._call_numba(X, U, centers, velocities, radii, axes, mask)
        C, V, R, Ax, M = self._obstacles(B, centers, velocities, radii, axes, mask=mask)
        N = C.shape[1]
        h, Lf, Lg, flags, r = self._lie(X, C, V, R, Ax, M)
        b = -(Lf + self.gamma * h)  # -inf on masked entries: a row no input can violate
        lo, hi = self.u_min, self.u_max
        status = np.full(B, "optimal", dtype=object)
        n_present = np.full(B, N) if M is None else M.sum(axis=1)
        u = np.clip(U, lo, hi)  # rows without a present obstacle: as the single filter without obstacles
        qp_rows = np.flatnonzero(n_present > 0)
        if qp_rows.size and self.slack_penalty is not None:
            u[qp_rows], status[qp_rows] = self._relaxed(qp_rows, U, Lg, b, M)
        elif qp_rows.size:
            kb = self._box_g.shape[0]
            Bq = qp_rows.size
            G = np.concatenate([Lg[qp_rows], np.broadcast_to(self._box_G, (Bq, kb, 2))], axis=1)
            g = np.concatenate([b[qp_rows], np.broadcast_to(self._box_g, (Bq, kb))], axis=1)
            fixed = np.array([(-1, 0.0)] * N + [(c, v) for c, v in self._box_fixed], dtype=float).reshape(-1, 2)
            uq, ok = solve_qp2(self.Winv, self.W, U[qp_rows], G, g, fixed)
            u[qp_rows] = np.clip(uq, lo, hi)
            bad = qp_rows[~ok]
            if bad.size:
                closed = (n_present[bad] == 1) & (self.single._w_diag is not None)
                cf = bad[closed]
                if cf.size:  # the closed form's fallback: the box point maximising a.u (ties toward u_ref)
                    a = Lg[cf].sum(axis=1)  # the one present row (masked rows are zero)
                    u0 = np.clip(U[cf], lo, hi)
                    u[cf] = np.where(a > 0, hi, np.where(a < 0, lo, u0))
                    status[cf] = "infeasible"
                lv = bad[~closed]
                if lv.size:
                    u[lv], status[lv] = self._least_violation(lv, U, Lg, b, M)
        bad_u = ~np.all(np.isfinite(u), axis=1)
        if np.any(bad_u):  # never hand NaN to an actuator
            u[bad_u] = np.clip(U[bad_u], lo, hi)
            status[bad_u] = "error"
        with np.errstate(invalid="ignore"):
            residual = np.einsum("bnd,bd->bn", Lg, u) - b
        absent = np.isneginf(b)  # the masked entries (a present entry has a finite b)
        residual[absent] = 0.0
        slack = np.maximum(-residual, 0.0)
        viol = np.any(slack > FEAS_TOL * (1.0 + np.abs(b)), axis=1)
        status[(status == "optimal") & viol] = "infeasible" if self.slack_penalty is None else "relaxed"
        active = (np.abs(residual) <= 1e-6 * (1.0 + np.abs(b))) & ~absent
        info = BatchInfo(
            status=status.astype(str),
            h=h,
            Lf_h=Lf,
            Lg_h=Lg,
            residual=residual,
            active=active,
            slack=slack,
            flags=flags,
            modified=np.any(u != U, axis=1),
            r=r,
        )
        return u, info

    def _solve_numba(self, X, U, C, V, R, Ax, has_axes: bool, M: np.ndarray | None = None):
        """Compiled filter on validated arrays: ``u, status codes, h, Lf, Lg, b, flags, r`` and diagnostics.

        ``M`` (B, N) bool or None: the obstacle mask (see :meth:`__call__`).
        """
        kern = self._kernels
        X, U, C, V, R = (np.ascontiguousarray(a, dtype=float) for a in (X, U, C, V, R))
        Ax = np.ascontiguousarray(Ax, dtype=float) if has_axes else np.zeros((1, 1, 2))
        has_mask = M is not None
        Mc = np.ascontiguousarray(M, dtype=np.bool_) if has_mask else np.ones((1, 1), dtype=np.bool_)
        B, N = C.shape[0], C.shape[1]
        h, Lf, b, r, residual, slack = (np.empty((B, N)) for _ in range(6))
        Lg = np.empty((B, N, 2))
        flags = np.empty((B, N), dtype=np.int64)
        active = np.empty((B, N), dtype=bool)
        u = np.empty((B, 2))
        code = np.empty(B, dtype=np.int8)
        modified = np.empty(B, dtype=bool)
        single = self.single
        relaxed = self.slack_penalty is not None
        run = kern.filter_batch_parallel if self.parallel else kern.filter_batch
        run(self._model_kind, self._model_param, self._barrier_kind, self._barrier_param, self.gamma, X, U, C, V, R, Ax, Mc,
            self.robot_radius, self.margin, self._box_G, self._box_g, self._fixc, self._fixv,
            self.Winv, self.W, self.u_min, self.u_max, single._w_diag is not None, relaxed, self.fallback == "exact",
            self._consts, h, Lf, Lg, b, flags, r, u, code, residual, active, slack, modified, has_axes, has_mask)
        bad = np.flatnonzero(code == kern.NEEDS_CALLER_QP)
        if bad.size:  # the numpy backend's DAQP solves (slack QP or least violation), then the same diagnostics
            ub, sb = (self._relaxed if relaxed else self._least_violation)(bad, U, Lg, b, M)
            u[bad] = ub
            code[bad] = [_CODE_OF[str(st)] for st in sb]
            kern.finish_rows(bad, U, Lg, b, self.u_min, self.u_max, relaxed, self._consts, u, code, residual, active,
                             slack, modified)
        return u, code, h, Lf, Lg, b, flags, r, residual, active, slack, modified

    def _call_numba(self, X, U, centers, velocities, radii, axes, mask) -> tuple[np.ndarray, BatchInfo]:
        B = X.shape[0]
        C, V, R, Ax, M = self._obstacles(B, centers, velocities, radii, axes, check=False, mask=mask)
        has_axes = axes is not None
        C, V, R = (np.ascontiguousarray(a, dtype=float) for a in (C, V, R))
        if has_axes:
            Ax = np.ascontiguousarray(Ax, dtype=float)
        Mc = M if M is not None else np.ones((1, 1), dtype=np.bool_)
        if not self._kernels.check_obstacles(C, V, R, Ax if has_axes else np.zeros((1, 1, 2)), Mc, has_axes,
                                          M is not None):
            self._check_values(C, V, R, Ax, M)  # raises the numpy backend's message
        u, code, h, Lf, Lg, b, flags, r, residual, active, slack, modified = self._solve_numba(
            X, U, C, V, R, Ax, has_axes, M)
        info = BatchInfo(status=_LABELS[code], h=h, Lf_h=Lf, Lg_h=Lg, residual=residual,
                         active=active, slack=slack, flags=flags, modified=modified, r=r)
        return u, info

    # c3bf.batch.sim (replaced by sim-batch's c3bf.sim.batch) still reads the old private names
    @property
    def _kern(self):
        return self._kernels

    @property
    def _kind(self) -> int:
        return self._model_kind

    @property
    def _mpar(self) -> float:
        return self._model_param

    def __repr__(self) -> str:
        return f"BatchSafetyFilter(model={self.model.name!r}, barrier={self.barrier!r}, gamma={self.gamma})"
