"""Batched CBF-QP safety filter: B states filtered at once, same answers as :class:`~c3bf.SafetyFilter`.

For every row ``b`` of the batch the filter solves the QP of
:mod:`c3bf.filter` (paper eq. 10),

.. math::

    u_b^* = \\arg\\min_u (u - u_{ref,b})^T W (u - u_{ref,b})
    \\ \\text{s.t.}\\ L_f h_{bj} + L_g h_{bj} u + \\gamma h_{bj} \\ge 0,\\
    u_{min} \\le u \\le u_{max},

for every model (``d``-dimensional workspace, ``m`` inputs).  The Lie
derivatives are the barrier's vectorised ``value_and_grad`` over all
``B x N`` (robot, obstacle) pairs with the model's ``point`` over the batch
axis, i.e. the same maths as :meth:`c3bf.barriers.Barrier.lie_batch`
(cylinders the barrier projects: ``P = I - n n^T`` from ``projection_axes``).
For planar two-input models (unicycle, bicycle, point2d) the QP is solved
exactly by :func:`c3bf.qp.enumeration.solve_two_input` (active-set enumeration with KKT
checks; the box edges are constraint rows); for the others (point3d,
quadrotor) by the compiled dense QP of :mod:`c3bf._numba.qp` when numba is
installed, else by DAQP, row by row.  The single filter's closed form for one
obstacle is exact, so is each of these.

Options as the single-state filter: ``slack_penalty`` (every row with an obstacle is solved as
its slack QP, status ``"relaxed"`` where slack was used) and ``fallback``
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
compiled kernels (:mod:`c3bf.batch._kernels`).  For the built-in planar
two-input models (unicycle, bicycle, bicycle-exact, point2d) the kinematics,
barrier, Lie derivatives and enumeration are compiled row by row with the
same floating-point operations and tolerances as the numpy backend.  For any
other model (point3d, quadrotor, subclasses) the kinematics are the model's own
``point`` evaluated over the batch in numpy, and the barrier, the projection of
cylinders, the Lie derivatives, the dense QP (:func:`c3bf._numba.qp.solve_qp_into`)
and the fallbacks run in one compiled row loop.  Infeasible rows with
``fallback="exact"`` get the exact least-violating input inside the compiled
loop (:func:`c3bf._numba.qp.least_violation_into`, the compiled twin of
:func:`c3bf.qp.solve_least_violation_exact`: equal to about 1e-7 of the box);
with ``fallback="penalty"`` they go through the single filter's DAQP slack QP
in Python, row by row.  With ``slack_penalty`` the slack QP of each row is
solved in the compiled loop too (:func:`c3bf.batch._kernels.solve_relaxed_into`,
the dense QP on ``(u, s)``), DAQP only where that fails.  ``"auto"``
(default) takes numba when it is importable and the barrier is a built-in one
(c3bf, c3bf-projection, c3bf-horizon, hocbf, ho-sqrt, ellipse), numpy otherwise.  The first
numba call compiles the kernels (a few seconds, cached on disk afterwards).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, Sequence

import numpy as np

from c3bf._checks import integer_at_least, real_array
from c3bf.barriers.base import FLAG_ENCLOSED, FLAG_NO_INPUT, NO_INPUT_TOL, Barrier, flag_names, make_barrier
from c3bf.errors import C3BFInputError
from c3bf.filter import FEAS_TOL, FilterConfig, SafetyFilter, Status
from c3bf.filter.info import MAGNITUDE_MAX, ObstacleTerms, denoise_rows, modified_rows, verify_rows
from c3bf.geometry import Obstacle
from c3bf.models.base import Model
from c3bf.qp import enumeration, solve_daqp, solve_least_violation_auto
from c3bf.qp.enumeration import solve_two_input
from c3bf.qp.scaling import rescale_row_arrays

__all__ = ["BatchSafetyFilter", "BatchInfo", "obstacle_arrays"]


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
    HORIZON = 4


#: status strings indexed by code
_LABELS = np.array([s.label for s in sorted(Status)])
_CODE_OF = {s.label: int(s) for s in Status}
BACKENDS = ("auto", "numba", "numpy")
_new_terms = tuple.__new__  # ObstacleTerms from a plain tuple


def _single_filter(config: FilterConfig) -> SafetyFilter:
    """The :class:`SafetyFilter` of an already validated config (no second validation, no second warning)."""
    single = SafetyFilter.__new__(SafetyFilter)
    single._set_config(config)
    return single


def _output_arrays(B: int, N: int, m: int) -> tuple[np.ndarray, ...]:
    """The compiled kernels' output arrays: the per-pair ones carved from one block (one allocation).

    ``h, Lf, b, r, residual, slack`` (B, N) float and ``flags`` (B, N) int64, ``Lg`` (B, N, m) from one
    block; ``u`` (B, m) its own array (a caller keeping only ``u`` does not keep the block); ``active``
    (B, N), ``modified`` (B,) bool and ``code`` (B,) int8 from a second block: each C-contiguous.  One
    block instead of eight large arrays: a large block freed by the previous call is reused by the
    allocator, where separate ones are returned to the system and fault their pages in again on every
    call (a third of the time of a batch of unmodified rows).  The per-pair arrays of one
    :class:`BatchInfo` share the block.
    """
    k = B * N
    f = np.empty(k * (7 + m))
    h, Lf, b, r, residual, slack = (f[i * k:(i + 1) * k].reshape(B, N) for i in range(6))
    flags = f[6 * k:7 * k].view(np.int64).reshape(B, N)
    Lg = f[7 * k:(7 + m) * k].reshape(B, N, m)
    u = np.empty((B, m))
    z = np.empty(k + 2 * B, dtype=np.bool_)
    return (h, Lf, b, r, residual, slack, flags, Lg, u, z[:k].reshape(B, N), z[k:k + B],
            z[k + B:].view(np.int8))


def _compiled_qp():
    """:mod:`c3bf.batch._kernels` (its compiled dense QP over rows), or None without numba."""
    if not numba_available():
        return None
    from c3bf.batch import _kernels

    return _kernels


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
    from c3bf.barriers.horizon import DEFAULT_V_MAX, HorizonC3BF

    t = type(barrier)  # ProjectionC3BF equals c3bf on planar obstacles (it projects cylinders only)
    if t is CollisionConeCBF or t is ProjectionC3BF:
        return BarrierKind.C3BF, 0.0
    if t is HOCBF:
        return BarrierKind.HOCBF, float(barrier.k1)
    if t is HOSqrtCBF:
        return BarrierKind.HO_SQRT, float(barrier.k)
    if t is EllipseCBF:
        return BarrierKind.ELLIPSE, 0.0
    if t is HorizonC3BF:  # the fixed tau (> 0), or -v_max for the per-obstacle default horizon
        if barrier.tau is not None:
            return BarrierKind.HORIZON, float(barrier.tau)
        return BarrierKind.HORIZON, -float(DEFAULT_V_MAX if barrier.v_max is None else barrier.v_max)
    return None


def _numba_consts(slack_penalty: float | None) -> np.ndarray:
    """Tolerances and constants the kernels read (indices in :mod:`c3bf.batch._kernels`).

    ``rho`` (or 0) at index ``_RHO``, then the default-horizon constants of ``c3bf-horizon``, then the
    rest-start constants of :func:`c3bf.barriers.base.speed_term` (``SPEED_SOFT``, ``REST_BLEND``).
    """
    from c3bf.barriers import base
    from c3bf.barriers import horizon as horizon_barrier

    from c3bf._numba import qp as compiled_qp

    return np.array([base.BAND, base.LOW_SPEED * base.LOW_SPEED, base.SPEED_EPS, NO_INPUT_TOL,
                     enumeration.FEAS_REL, enumeration.MULT_TOL, enumeration.DET_TOL, FEAS_TOL,
                     compiled_qp.FEAS_REL, compiled_qp.DEP_TOL,
                     0.0 if slack_penalty is None else float(slack_penalty),
                     horizon_barrier.TAU_MIN, horizon_barrier.TAU_FACTOR,
                     base.SPEED_SOFT, base.REST_BLEND])


def _resolve_backend(backend: str, model: Model, barrier: Barrier) -> str:
    if backend not in BACKENDS:
        raise C3BFInputError(f"BatchSafetyFilter backend: expected one of {BACKENDS}, got {backend!r}")
    if backend == "numpy":
        return "numpy"
    covered = _numba_barrier(barrier) is not None  # any model: the general kernel takes its point() values
    if backend == "auto":
        return "numba" if covered and numba_available() else "numpy"
    if not numba_available():
        raise C3BFInputError("BatchSafetyFilter backend='numba': numba is not installed (pip install 'c3bf[fast]')")
    if not covered:
        raise C3BFInputError(
            f"BatchSafetyFilter backend='numba': expected a built-in c3bf/c3bf-projection/hocbf/ho-sqrt/ellipse "
            f"barrier, got {type(barrier).__name__}"
        )
    return "numba"


@dataclass(frozen=True)
class BatchInfo:
    """Diagnostics of one batched call (B rows, N obstacles).

    Attributes
    ----------
    status : ndarray of str, shape (B,)
        ``"optimal"``, ``"relaxed"`` (slack used), ``"infeasible"`` (fallback used) or ``"error"``,
        as :class:`c3bf.FilterInfo` (the labels of :class:`c3bf.filter.Status`).
    h, Lf_h : ndarray, shape (B, N)
        ``inf`` / 0 on masked entries.
    Lg_h : ndarray, shape (B, N, m)
    residual : ndarray, shape (B, N)
        ``Lf_h + Lg_h u + gamma h`` at the returned ``u`` (0 on masked entries).
    active : ndarray of bool, shape (B, N)
    slack : ndarray, shape (B, N)
        Violation left (zero when optimal).
    flags : ndarray of int, shape (B, N)
        Bit flags (:data:`c3bf.barriers.FLAG_LOW_SPEED` ...); :meth:`flag_names` decodes one.
    modified : ndarray of bool, shape (B,)
    r : ndarray, shape (B, N)
        Enclosing radius enforced, m (0 on masked entries).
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


def obstacle_arrays(obstacles: Sequence[Obstacle], barrier: Barrier | str | None = None) -> dict[str, np.ndarray]:
    """Obstacles of one dimension ``d`` as the arrays :meth:`BatchSafetyFilter.__call__` takes.

    Returns ``{"centers": (N, d), "velocities": (N, d), "radii": (N,), "axes": (N, d)}`` and, when
    ``barrier`` projects cylinders (``"c3bf-projection"``) and there is one, ``"projection_axes"``
    (N, d) (zero rows for the obstacles not projected); when ``barrier`` sees some cylinder only
    through its enclosing sphere (:meth:`c3bf.barriers.Barrier.encloses`), ``"enclosed"`` (N,) bool.  ``radii`` is the largest semi-axis
    (:attr:`c3bf.Obstacle.radius`); for a cylinder that is not projected, the radius of the sphere
    enclosing it (:meth:`c3bf.Obstacle.enclosing_radius`), as :class:`c3bf.SafetyFilter` uses.
    """
    obs = list(obstacles)
    bar = make_barrier(barrier) if isinstance(barrier, str) else barrier
    projects = bar is not None and "cylinder" in bar.project_kinds
    dims = {ob.dim for ob in obs if isinstance(ob, Obstacle)}
    d = dims.pop() if len(dims) == 1 else 2
    for i, ob in enumerate(obs):
        if not isinstance(ob, Obstacle) or ob.dim != d:
            raise C3BFInputError(f"obstacle {i}: expected a {d}D c3bf.Obstacle (all of one dimension), got {ob!r}")
    n = len(obs)
    radii = np.array([ob.enclosing_radius(0.0, 0.0, projected=projects) for ob in obs], dtype=float).reshape(n)
    if not np.all(np.isfinite(radii)):
        raise C3BFInputError("obstacle_arrays: expected cylinders of finite height (or barrier 'c3bf-projection')")
    out = {
        "centers": np.array([ob.center for ob in obs], dtype=float).reshape(n, d),
        "velocities": np.array([ob.velocity for ob in obs], dtype=float).reshape(n, d),
        "radii": radii,
        "axes": np.array([ob.axes for ob in obs], dtype=float).reshape(n, d),
    }
    cyl = [ob.kind == "cylinder" for ob in obs]
    if projects and any(cyl):
        out["projection_axes"] = np.array([ob.axis if c else np.zeros(d) for ob, c in zip(obs, cyl)],
                                          dtype=float).reshape(n, d)
    if bar is not None:
        enclosed = np.array([bar.encloses(ob) for ob in obs], dtype=bool).reshape(n)
        if enclosed.any():  # seen through their enclosing sphere: flagged "enclosed", as SafetyFilter does
            out["enclosed"] = enclosed
    return out


class BatchSafetyFilter:
    """Filter B states at once (see module docstring); parameters as :class:`c3bf.SafetyFilter`.

    Parameters
    ----------
    model : Model
        Any model; the numba backend covers the planar two-input ones (``unicycle``, ``bicycle``,
        ``point2d``).
    barrier : Barrier or str
    gamma : float
    weights : array_like, optional
        Diagonal (m,) or full (m, m) SPD ``W``.
    u_min, u_max : array_like, optional
        Input bounds (default: the model's); ``inf`` entries remove a bound.
    robot_radius : float, optional
        ``w/2``, m (default: the model's).
    margin : float
        Added to every enclosing radius, m.
    slack_penalty : float, optional
        ``rho`` of the relaxed QP (as :class:`c3bf.SafetyFilter`): every row with an obstacle is
        solved as the single filter's slack QP (numpy backend: DAQP row by row; numba: compiled),
        status ``"relaxed"`` where slack was used.  ``None`` (default): hard constraints.
    fallback : {"penalty", "exact"}, optional
        The least-violation method for infeasible rows (as :class:`c3bf.SafetyFilter`; default
        :data:`c3bf.filter.config.DEFAULT_FALLBACK`).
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
    limits : bool or dict, default False
        The model's speed and state limits as hard rows (as :class:`c3bf.SafetyFilter`'s ``limits``,
        whose default is True).  numba backend: the model's ``limit_rows`` over the batch enter the
        compiled row loop (:func:`c3bf.batch._kernels.filter_rows_general`: the single filter's
        tightened box, limit rows and limit check); numpy backend: every row through the single
        filter's QP stage in Python.  Either way row ``i`` equals the single filter's answer (to the
        solvers' tolerance).  Off by default here (the studies pass ``limits=True`` unless ``bare``).
    sample_period : float, optional
        Control period (s) of the sampled-data margin (as :class:`c3bf.SafetyFilter`); it enters as an
        inflated radius, which every backend understands.  None (default): none.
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
        max_obstacles: int = 20,
        backend: str = "auto",
        parallel: bool = False,
        limits: bool | dict[str, float] = False,
        sample_period: float | None = None,
    ) -> None:
        config = FilterConfig.from_args(model, barrier, gamma, weights, u_min, u_max, robot_radius, margin,
                                        slack_penalty, fallback, limits, sample_period, owner="BatchSafetyFilter")
        self.config = config
        # the single-state filter on the same options: the reference the batch equals row by row
        self.single = _single_filter(config)
        self.model, self.barrier, self.gamma = config.model, config.barrier, config.gamma
        self.m, self.d = config.model.m, config.model.dim
        self.W = config.W
        self.Winv = np.linalg.inv(config.W)
        self.u_min, self.u_max = config.u_min, config.u_max
        self.robot_radius, self.margin = config.robot_radius, config.margin
        self.slack_penalty, self.fallback = config.slack_penalty, config.fallback
        self.max_obstacles = integer_at_least(max_obstacles, 1, "BatchSafetyFilter max_obstacles")
        self.relative_degree = config.relative_degree
        #: planar two-input models: the exact enumeration (:func:`solve_two_input`); others: a dense QP per row
        self.planar2 = self.m == 2 and self.d == 2
        self.projects_cylinders = "cylinder" in config.barrier.project_kinds
        rows, fixed = [], []
        for i in range(self.m):
            if math.isfinite(self.u_min[i]):
                rows.append((i, 1.0, self.u_min[i]))
                fixed.append((i, self.u_min[i]))
            if math.isfinite(self.u_max[i]):
                rows.append((i, -1.0, -self.u_max[i]))
                fixed.append((i, self.u_max[i]))
        self._box_G = np.zeros((len(rows), self.m))
        self._box_g = np.zeros(len(rows))
        for k, (i, sgn, val) in enumerate(rows):
            self._box_G[k, i] = sgn
            self._box_g[k] = val
        self._box_fixed = fixed
        self._box_fixed_coord = np.array([c for c, _v in fixed], dtype=np.int64)
        self._box_fixed_value = np.array([v for _c, v in fixed], dtype=float)
        self.limits = config.limits
        self.backend = _resolve_backend(backend, model, config.barrier)
        if self.backend == "numba":
            from c3bf.batch import _kernels

            self._kernels = _kernels
            planar = _numba_model(model)
            #: the planar two-input kernel (compiled kinematics, enumeration) or the general one
            self._planar_kernel = planar is not None
            kind, self._model_param = planar if planar is not None else (-1, 0.0)
            self._model_kind = int(kind)
            bkind, self._barrier_param = _numba_barrier(config.barrier)
            self._barrier_kind = int(bkind)
            self._consts = _numba_consts(config.slack_penalty)
        self.parallel = bool(parallel)

    # ------------------------------------------------------------------
    def _obstacles(self, B: int, centers: Any, velocities: Any, radii: Any, axes: Any, check: bool = True,
                   mask: Any = None):
        """Obstacle arrays broadcast to (B, N, ...) and the mask (B, N) or None; values checked if ``check``."""
        d = self.d
        C = real_array(centers, "BatchSafetyFilter centers")
        if C.ndim == 2:
            C = np.broadcast_to(C, (B,) + C.shape)
        if C.ndim != 3 or C.shape[0] != B or C.shape[2] != d:
            raise C3BFInputError(f"BatchSafetyFilter centers: expected shape (N, {d}) or ({B}, N, {d}), got {C.shape}")
        N = C.shape[1]
        if N > self.max_obstacles:
            raise C3BFInputError(f"BatchSafetyFilter: expected at most {self.max_obstacles} obstacles, got {N}")
        V = np.zeros((B, N, d)) if velocities is None else self._per_obstacle(velocities, B, N, "velocities")
        if axes is not None:
            Ax = self._per_obstacle(axes, B, N, "axes")
            R = (Ax.max(axis=2) if radii is None
                 else np.broadcast_to(real_array(radii, "BatchSafetyFilter radii"), (B, N)))
        else:
            if radii is None:
                raise C3BFInputError("BatchSafetyFilter: expected radii (N,) or (B, N) (or axes)")
            R = real_array(radii, "BatchSafetyFilter radii")
            if R.ndim == 1:
                R = np.broadcast_to(R, (B, N)) if R.shape == (N,) else R
            if R.shape != (B, N):
                raise C3BFInputError(f"BatchSafetyFilter radii: expected shape ({N},) or ({B}, {N}), got {R.shape}")
            Ax = np.broadcast_to(R[..., None], (B, N, d))
        M = self._mask(B, N, mask)
        if check:  # else shapes only (the numba backend checks the values in compiled code)
            self._check_values(C, V, R, Ax, M)
        return C, V, R, Ax, M

    def _per_obstacle(self, value: Any, B: int, N: int, name: str) -> np.ndarray:
        """An (N, d) or (B, N, d) per-obstacle vector array, broadcast to (B, N, d)."""
        d = self.d
        arr = real_array(value, f"BatchSafetyFilter {name}")
        if arr.ndim == 2:
            arr = np.broadcast_to(arr, (B,) + arr.shape)
        if arr.shape != (B, N, d):
            raise C3BFInputError(
                f"BatchSafetyFilter {name}: expected shape ({N}, {d}) or ({B}, {N}, {d}), got {arr.shape}")
        return arr

    def _projection_axes(self, B: int, N: int, value: Any, M: np.ndarray | None) -> np.ndarray | None:
        """Unit axes ``n`` (B, N, d) of the obstacles projected by ``P = I - n n^T`` (zero rows: not projected)."""
        if value is None:
            return None
        if not self.projects_cylinders:
            raise C3BFInputError(
                f"BatchSafetyFilter projection_axes: barrier {self.barrier.name!r} does not project cylinders "
                "(expected projection_axes=None, or barrier 'c3bf-projection')")
        n = np.array(self._per_obstacle(value, B, N, "projection_axes"))
        if M is not None:
            n[~M] = 0.0
        if not np.all(np.isfinite(n)):
            raise C3BFInputError("BatchSafetyFilter projection_axes: expected finite values")
        norm = np.linalg.norm(n, axis=2)
        nz = norm > 0
        n[nz] /= norm[nz][:, None]
        return n if nz.any() else None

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
            mask: Any = None, projection_axes: Any = None):
        """``h, L_f h, L_g h`` (B, N), (B, N), (B, N, m), flags (B, N), enclosing radius (B, N).

        Same maths as :meth:`c3bf.barriers.Barrier.lie_batch`, over all (robot, obstacle) pairs;
        masked entries (``mask`` False) report ``h = inf``, ``L_f h = 0``, ``L_g h = 0``, flags 0, r 0.
        """
        X = self._states(x)
        B = X.shape[0]
        C, V, R, Ax, M = self._obstacles(B, centers, velocities, radii, axes, mask=mask)
        return self._lie(X, C, V, R, Ax, M, self._projection_axes(B, C.shape[1], projection_axes, M))

    def _states(self, x: Any) -> np.ndarray:
        X = real_array(x, "BatchSafetyFilter x")
        n = self.model.n
        if X.ndim != 2 or X.shape[1] != n:
            raise C3BFInputError(f"BatchSafetyFilter x: expected shape (B, {n}), got {X.shape}")
        if not np.all(np.isfinite(X)):
            raise C3BFInputError("BatchSafetyFilter x: expected finite values")
        return X

    def _lie(self, X, C, V, R, Ax, M=None, Pn=None, huge_out=None):
        """Lie derivatives of every present (row, obstacle) pair; masked pairs get the neutral values.

        With the model's point kinematics ``p_v, v_v, a_0, B_v, B_p`` over the batch and, per pair,
        ``p = c - p_v``, ``v = c_dot - v_v`` (for a projected obstacle ``P p``, ``P v`` with
        ``P = I - n n^T``, and ``dh/dp = P dh/dp'``, ``dh/dv = P dh/dv'``):
        ``L_f h = <dh/dp, v> - <dh/dv, a_0>``, ``L_g h = -dh/dp^T B_p - dh/dv^T B_v``.
        """
        B, N = C.shape[0], C.shape[1]
        m = self.m
        pos, vel, a0, Bv, Bp = self.model.point(X)
        rr, mg = self.robot_radius, self.margin
        # the pairs evaluated: all, or the present ones (masked data is never read: it may be padding)
        bi, oj = (np.repeat(np.arange(B), N), np.tile(np.arange(N), B)) if M is None else np.nonzero(M)
        P = C[bi, oj] - pos[bi]
        Vr = V[bi, oj] - vel[bi]
        r = R[bi, oj] + rr + mg
        if Pn is None:
            hh, hp, hv, fl = self.barrier.value_and_grad(P, Vr, r, Ax[bi, oj] + rr + mg)
        else:
            n = Pn[bi, oj]
            proj = np.eye(self.d) - n[:, :, None] * n[:, None, :]  # identity where n = 0
            pp = np.einsum("kij,kj->ki", proj, P)
            vp = np.einsum("kij,kj->ki", proj, Vr)
            hh, hp, hv, fl = self.barrier.value_and_grad(pp, vp, r, Ax[bi, oj] + rr + mg)
            hp = np.einsum("kij,kj->ki", proj, hp)
            hv = np.einsum("kij,kj->ki", proj, hv)
        fl = np.array(fl, dtype=np.int64)
        lf = (hp * Vr).sum(axis=1) - (hv * a0[bi]).sum(axis=1)
        lg = -(hv[:, :, None] * Bv[bi]).sum(axis=1)
        if Bp is not None:
            lg = lg - (hp[:, :, None] * Bp[bi]).sum(axis=1)
        scale = np.abs(hp).sum(axis=1) + np.abs(hv).sum(axis=1) + 1e-300
        no_input = np.abs(lg).max(axis=1, initial=0.0) <= NO_INPUT_TOL * scale
        fl[no_input] |= FLAG_NO_INPUT
        h = np.full((B, N), math.inf)
        Lf = np.zeros((B, N))
        Lg = np.zeros((B, N, m))
        flags = np.zeros((B, N), dtype=np.int64)
        rad = np.zeros((B, N))
        h[bi, oj], Lf[bi, oj], Lg[bi, oj], flags[bi, oj], rad[bi, oj] = hh, lf, lg, fl, r
        if huge_out is not None:  # pairs whose |p|, |v| or r overflow the barrier's squares (filter.info)
            huge_out[bi, oj] = ((np.abs(P).max(axis=1) > MAGNITUDE_MAX) | (np.abs(Vr).max(axis=1) > MAGNITUDE_MAX)
                                | (np.abs(r) > MAGNITUDE_MAX))
        return h, Lf, Lg, flags, rad

    def _row_constraints(self, i: int, Lg, b, M) -> tuple[np.ndarray, np.ndarray]:
        """``A = L_g h``, ``b`` of row ``i``'s present obstacles (in order)."""
        if M is None:
            return Lg[i], b[i]
        return Lg[i, M[i]], b[i, M[i]]

    def _least_violation_row(self, i: int, U, A, bb) -> tuple[np.ndarray, str]:
        """The single filter's least-violation fallback (its ``fallback`` option) on one row."""
        c = self.config
        res = c.least_violation(c.W, U[i], A, bb, c.lo, c.hi)
        return res.u, res.status

    def _least_violation(self, rows: np.ndarray, U, Lg, b, M) -> tuple[np.ndarray, np.ndarray]:
        """The least-violation fallback on ``rows``, each with its present constraints only.

        One row per call: the row's answer must not depend on the other rows (a matrix product over
        several rows may round differently from the same product over one).
        """
        u = np.empty((rows.size, self.m))
        status = np.empty(rows.size, dtype=object)
        todo = np.arange(rows.size)
        c = self.config
        compiled = _compiled_qp()
        if (compiled is not None and M is None and rows.size > 1 and c.least_violation is solve_least_violation_auto):
            # fallback="exact" with numba: the per-row kernel calls of solve_least_violation_auto in one compiled
            # loop (the same arguments row by row, without the per-row Python checks); what it cannot finish,
            # row by row as before
            A = np.ascontiguousarray(Lg[rows], dtype=float)
            bb = np.ascontiguousarray(b[rows], dtype=float)
            Ur = np.ascontiguousarray(U[rows], dtype=float)
            finite = (np.isfinite(A).all(axis=(1, 2)) & np.isfinite(bb).all(axis=1) & np.isfinite(Ur).all(axis=1))
            if finite.all():
                m = self.m
                lo = np.full(m, -np.inf) if c.lo is None else np.ascontiguousarray(c.lo, dtype=float)
                hi = np.full(m, np.inf) if c.hi is None else np.ascontiguousarray(c.hi, dtype=float)
                code = compiled.least_violation_batch(np.ascontiguousarray(c.W, dtype=float), Ur, A, bb, lo, hi,
                                                      compiled.compiled_qp.FEAS_REL, compiled.compiled_qp.DEP_TOL, u)
                done = (code == int(Status.INFEASIBLE)) & np.isfinite(u).all(axis=1)
                status[done] = "infeasible"
                todo = np.flatnonzero(~done)
        for k in todo:
            i = rows[k]
            u[k], status[k] = self._least_violation_row(i, U, *self._row_constraints(i, Lg, b, M))
        return u, status

    def _relaxed(self, rows: np.ndarray, U, Lg, b, M) -> tuple[np.ndarray, np.ndarray]:
        """Rows solved as the single filter's slack QP (``slack_penalty``), each with its present constraints.

        ``min (u - u_ref)^T W (u - u_ref) + rho |s|^2`` s.t. ``L_f h_j + L_g h_j u + gamma h_j + s_j >= 0``,
        ``s >= 0``, ``u_min <= u <= u_max`` (DAQP); a failed solve takes the least-violation fallback.
        """
        c = self.config
        u = np.empty((rows.size, self.m))
        status = np.empty(rows.size, dtype=object)
        for k, i in enumerate(rows):
            A, bb = self._row_constraints(i, Lg, b, M)
            res = solve_daqp(c.W, U[i], A, bb, c.lo, c.hi, self.slack_penalty)
            u[k], status[k] = res.u, res.status
            if res.status != "optimal":  # a DAQP failure goes to the fallback, never clip(u_ref) unfiltered
                u[k], status[k] = self._least_violation_row(i, U, A, bb)
        return u, status

    def _limited(self, X, U, Lg, b, M, rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``rows`` (default: all) through the single filter's QP stage with the model's limit rows (``limits`` on).

        Row ``i`` gets exactly the single filter's answer for the same constraints (one row at a time).
        """
        solver = self.single._solver
        rows = np.arange(X.shape[0]) if rows is None else rows
        u = np.empty((rows.size, self.m))
        status = np.empty(rows.size, dtype=object)
        zero = (0.0,) * self.d
        for k, i in enumerate(rows):
            A, bb = self._row_constraints(i, Lg, b, M)
            # only L_g h and b enter the QP stage; the other fields are finite placeholders (h = 0,
            # L_f h = -b) so the stage's own refusal of non-finite terms does not fire (this filter has
            # already refused the rows it must, as `unusable`)
            terms = tuple(_new_terms(ObstacleTerms, (0.0, -float(bj), tuple(a), float(bj), 0, zero, zero, zero,
                                                     zero, 0.0))
                          for a, bj in zip(A.tolist(), bb.tolist()))
            ui, info = solver.solve(U[i].tolist(), terms, 0.0, solver.limit_data(X[i]))
            u[k], status[k] = ui, info.status
        return u, status

    def _dense_qp(self, rows: np.ndarray, U, Lg, b, M) -> tuple[np.ndarray, np.ndarray]:
        """The hard-constraint QP of ``rows`` for any ``m``: ``u`` and a status code per row.

        The compiled dense QP :func:`c3bf._numba.qp.solve_qp_into` (masked rows have ``b = -inf``:
        inert) when numba imports, else DAQP on the present rows, one row at a time.  Codes: OPTIMAL,
        INFEASIBLE (no input meets every constraint; ``u`` is ``clip(u_ref)``) or ERROR.
        """
        c = self.config
        compiled = _compiled_qp()
        if compiled is not None:
            u = np.empty((rows.size, self.m))
            code = compiled.solve_qp_batch(np.ascontiguousarray(c.W), np.ascontiguousarray(U[rows]),
                                           np.ascontiguousarray(Lg[rows]), np.ascontiguousarray(b[rows]),
                                           np.ascontiguousarray(c.u_min), np.ascontiguousarray(c.u_max),
                                           compiled.compiled_qp.FEAS_REL, compiled.compiled_qp.DEP_TOL, u)
            return u, code
        u = np.empty((rows.size, self.m))
        code = np.empty(rows.size, dtype=np.int8)
        for k, i in enumerate(rows):
            A, bb = self._row_constraints(i, Lg, b, M)
            res = solve_daqp(c.W, U[i], A, bb, c.lo, c.hi)
            u[k] = res.u
            code[k] = _CODE_OF[res.status]
        return u, code

    def __call__(
        self,
        x: Any,
        u_ref: Any,
        centers: Any,
        velocities: Any = None,
        radii: Any = None,
        axes: Any = None,
        mask: Any = None,
        projection_axes: Any = None,
        enclosed: Any = None,
    ) -> tuple[np.ndarray, BatchInfo]:
        """Filter ``u_ref`` (B, m) at states ``x`` (B, n) against N obstacles per row.

        Parameters
        ----------
        x : array_like, shape (B, n)
        u_ref : array_like, shape (B, m)
        centers : array_like, shape (N, d) (shared) or (B, N, d)
            Obstacle centres, m.
        velocities : array_like, shape (N, d) or (B, N, d), optional
            Obstacle velocities, m/s (default: static).
        radii : array_like, shape (N,) or (B, N)
            Obstacle radii (largest semi-axis; a cylinder the barrier does not project: the radius
            of its enclosing sphere), m, before the robot radius and margin are added.
        axes : array_like, shape (N, d) or (B, N, d), optional
            Semi-axes (ellipse barrier); default ``radii`` in every axis.
        mask : array_like of bool, shape (N,) or (B, N), optional
            True where an obstacle is present (default: all).  A masked entry is
            padding: its data is not read or checked, it never enters the QP (the
            row's ``u`` and status are those of the same row without it), and it
            reports ``h = inf``, ``Lf_h = 0``, ``Lg_h = 0``, ``residual = 0``,
            ``slack = 0``, ``active = False``, ``flags = 0``, ``r = 0``.
        projection_axes : array_like, shape (N, d) or (B, N, d), optional
            Axis of each cylinder the barrier projects (``c3bf-projection``): ``h(P p, P v)`` with
            ``P = I - n n^T``, ``n`` the normalised axis; a zero row is not projected.
        enclosed : array_like of bool, shape (N,) or (B, N), optional
            True for an obstacle given through the sphere enclosing it (a cylinder the barrier does
            not project; ``radii`` its enclosing radius): its ``flags`` carry
            :data:`c3bf.barriers.FLAG_ENCLOSED` (``"enclosed"``), as :class:`c3bf.SafetyFilter`
            reports (:func:`obstacle_arrays` fills it).  The QP is unchanged.

        Returns
        -------
        u : ndarray, shape (B, m)
            Safe inputs, never NaN.
        info : BatchInfo
        """
        X = self._states(x)
        B = X.shape[0]
        m = self.m
        U = real_array(u_ref, "BatchSafetyFilter u_ref")
        if U.shape != (B, m):
            raise C3BFInputError(f"BatchSafetyFilter u_ref: expected shape ({B}, {m}), got {U.shape}")
        if not np.all(np.isfinite(U)):
            raise C3BFInputError("BatchSafetyFilter u_ref: expected finite values")
        E = None
        if enclosed is not None:
            E = np.asarray(enclosed)
            N_ = np.shape(centers)[-2] if np.ndim(centers) >= 2 else -1
            if E.dtype != np.bool_ or E.shape not in ((N_,), (B, N_)):
                raise C3BFInputError(f"BatchSafetyFilter enclosed: expected a bool array of shape ({N_},) or "
                                     f"({B}, {N_}), got {E.dtype} {E.shape}")
            E = np.broadcast_to(E, (B, N_))
        if self.backend == "numba":
            if self._planar_kernel and projection_axes is None and self.limits is None:
                u, info = self._call_numba(X, U, centers, velocities, radii, axes, mask)
            else:
                u, info = self._call_numba_general(X, U, centers, velocities, radii, axes, mask, projection_axes)
            return u, self._flag_enclosed(info, E, mask)
        return self._call_numpy(X, U, centers, velocities, radii, axes, mask, projection_axes, E)

    @staticmethod
    def _flag_enclosed(info: BatchInfo, E: np.ndarray | None, mask: Any) -> BatchInfo:
        """``info`` with :data:`~c3bf.barriers.FLAG_ENCLOSED` set on the present entries ``E`` marks."""
        if E is None or not E.any():
            return info
        sel = E if mask is None else E & np.broadcast_to(np.asarray(mask, dtype=bool), E.shape)
        info.flags[sel] |= FLAG_ENCLOSED
        return info

    def _call_numpy(self, X, U, centers, velocities, radii, axes, mask, projection_axes, E):
        """The numpy backend of :meth:`__call__`."""
        B, m = U.shape
        C, V, R, Ax, M = self._obstacles(B, centers, velocities, radii, axes, mask=mask)
        N = C.shape[1]
        huge = np.zeros((B, N), dtype=bool)
        h, Lf, Lg, flags, r = self._lie(X, C, V, R, Ax, M, self._projection_axes(B, N, projection_axes, M), huge)
        Lg = denoise_rows(Lg)  # rounding-noise input directions carry no constraint (as the single filter)
        b = -(Lf + self.gamma * h)  # -inf on masked entries: a row no input can violate
        # overflowing or non-finite terms: the step is refused (status "error", clip(u_ref)), as the single filter
        present = np.ones(b.shape, dtype=bool) if M is None else M
        unusable = np.any(present & (huge | ~(np.isfinite(b) & np.isfinite(h) & np.isfinite(Lf)
                                              & np.all(np.isfinite(Lg), axis=-1))), axis=1)
        lo, hi = self.u_min, self.u_max
        status = np.full(B, "optimal", dtype=object)
        n_present = np.full(B, N) if M is None else M.sum(axis=1)
        u = np.clip(U, lo, hi)  # rows without a present obstacle: as the single filter without obstacles
        qp_rows = np.flatnonzero((n_present > 0) & ~unusable)
        Lg_v, b_v = Lg, b  # the rows the answer is verified against
        Lg, b = rescale_row_arrays(Lg, b)  # rows beyond ROW_SCALE_MAX scaled to size ~1 for the solvers
        if self.limits is not None:  # state limits: every row through the single filter's QP stage
            u, status = self._limited(X, U, Lg, b, M)
        elif qp_rows.size and self.slack_penalty is not None:
            u[qp_rows], status[qp_rows] = self._relaxed(qp_rows, U, Lg, b, M)
        elif qp_rows.size:
            if self.planar2:
                kb = self._box_g.shape[0]
                Bq = qp_rows.size
                G = np.concatenate([Lg[qp_rows], np.broadcast_to(self._box_G, (Bq, kb, 2))], axis=1)
                g = np.concatenate([b[qp_rows], np.broadcast_to(self._box_g, (Bq, kb))], axis=1)
                fixed = np.array([(-1, 0.0)] * N + [(c, v) for c, v in self._box_fixed], dtype=float).reshape(-1, 2)
                uq, ok = solve_two_input(self.Winv, self.W, U[qp_rows], G, g, fixed)
            else:
                uq, code = self._dense_qp(qp_rows, U, Lg, b, M)
                ok = code != int(Status.INFEASIBLE)
                status[qp_rows[code == int(Status.ERROR)]] = "error"
            u[qp_rows] = np.clip(uq, lo, hi)
            bad = qp_rows[~ok]
            if bad.size:
                closed = (n_present[bad] == 1) & (self.config.w_diag is not None)
                cf = bad[closed]
                if cf.size:  # the closed form's fallback: the box point maximising a.u (ties toward u_ref)
                    a = Lg[cf].sum(axis=1)  # the one present row (masked rows are zero)
                    u0 = np.clip(U[cf], lo, hi)
                    u[cf] = np.where(a > 0, hi, np.where(a < 0, lo, u0))
                    status[cf] = "infeasible"
                lv = bad[~closed]
                if lv.size:
                    u[lv], status[lv] = self._least_violation(lv, U, Lg, b, M)
        Lg, b = Lg_v, b_v
        # the final-status step, the rule of c3bf.filter.info.finish_step over the batch
        bad_u = ~np.all(np.isfinite(u), axis=1)
        if np.any(bad_u):  # never hand NaN to an actuator
            u[bad_u] = np.clip(U[bad_u], lo, hi)
            status[bad_u] = "error"
        uc = np.clip(U, lo, hi)
        near = np.any(u != uc, axis=1) & ~modified_rows(u, uc)
        if np.any(near):  # a move within MODIFIED_TOL is no intervention: clip(u_ref) if it verifies
            near &= np.all(verify_rows(Lg, b, uc)[1], axis=1)
            u[near] = uc[near]
        residual, holds = verify_rows(Lg, b, u)
        absent = np.isneginf(b)  # the masked entries (a present entry has a finite b)
        slack = np.maximum(-residual, 0.0)
        viol = ~np.all(holds, axis=1) | ~np.all((u >= lo) & (u <= hi), axis=1)
        status[(status == "optimal") & viol] = "infeasible" if self.slack_penalty is None else "relaxed"
        if np.any(unusable):  # refused steps (overflowing magnitudes, non-finite terms)
            u[unusable] = uc[unusable]
            status[unusable] = "error"
            with np.errstate(invalid="ignore", over="ignore"):
                residual[unusable] = np.einsum("bnd,bd->bn", Lg[unusable], u[unusable]) - b[unusable]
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
        return u, self._flag_enclosed(info, E, mask)

    def _solve_numba(self, X, U, C, V, R, Ax, has_axes: bool, M: np.ndarray | None = None):
        """Compiled filter on arrays of checked shapes: ``u, status codes, h, Lf, Lg, b, flags, r`` and diagnostics.

        ``M`` (B, N) bool or None: the obstacle mask (see :meth:`__call__`).  The obstacle values are checked
        in the kernel (:func:`c3bf.batch._kernels.filter_rows`), which counts the invalid entries; then
        the numpy backend's check raises its message.
        """
        kern = self._kernels
        X, U, C, V, R = (np.ascontiguousarray(a, dtype=float) for a in (X, U, C, V, R))
        Axc = np.ascontiguousarray(Ax, dtype=float) if has_axes else np.zeros((1, 1, 2))
        has_mask = M is not None
        Mc = np.ascontiguousarray(M, dtype=np.bool_) if has_mask else np.ones((1, 1), dtype=np.bool_)
        B, N = C.shape[0], C.shape[1]
        h, Lf, b, r, residual, slack, flags, Lg, u, active, modified, code = _output_arrays(B, N, 2)
        relaxed = self.slack_penalty is not None
        run = kern.run_parallel if self.parallel else kern.filter_batch
        n_bad = run(self._model_kind, self._model_param, self._barrier_kind, self._barrier_param, self.gamma, X, U, C,
                    V, R, Axc, Mc, self.robot_radius, self.margin, self._box_G, self._box_g, self._box_fixed_coord,
                    self._box_fixed_value, self.Winv, self.W, self.u_min, self.u_max, self.config.w_diag is not None,
                    relaxed, self.fallback == "exact", self._consts, h, Lf, Lg, b, flags, r, u, code, residual,
                    active, slack, modified, has_axes, has_mask)
        if n_bad:
            self._check_values(C, V, R, Ax, M)  # raises the numpy backend's message
            raise C3BFInputError("BatchSafetyFilter: expected finite obstacle data, radii and axes > 0")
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
        u, code, h, Lf, Lg, b, flags, r, residual, active, slack, modified = self._solve_numba(
            X, U, C, V, R, Ax, axes is not None, M)
        info = BatchInfo(status=_LABELS.take(code), h=h, Lf_h=Lf, Lg_h=Lg, residual=residual,
                         active=active, slack=slack, flags=flags, modified=modified, r=r)
        return u, info

    def _call_numba_general(self, X, U, centers, velocities, radii, axes, mask, projection_axes):
        """The compiled filter for any model: the rest (barrier, Lie derivatives, dense QP, fallbacks) in
        :func:`c3bf.batch._kernels.filter_rows_general`; the kinematics in the kernel, row by row, for a model
        the compiled kinematics know (:func:`c3bf._numba.kinematics.kinematics_vector`) without limits, else
        from ``model.point`` (numpy, over the batch; the compiled limit rows take its values too)."""
        kern = self._kernels
        B, m = U.shape
        C, V, R, Ax, M = self._obstacles(B, centers, velocities, radii, axes, check=False, mask=mask)
        N = C.shape[1]
        if not kern.check_obstacles(C, V, R, Ax if axes is not None else np.zeros((1, 1, self.d)),
                                    M if M is not None else np.ones((1, 1), dtype=np.bool_), axes is not None,
                                    M is not None):
            self._check_values(C, V, R, Ax, M)  # raises the numpy backend's message
        Pn = self._projection_axes(B, N, projection_axes, M)
        f64 = (lambda a: np.ascontiguousarray(a, dtype=float))
        if not hasattr(self, "_kinematics_vector"):  # the compiled kinematics' constants (None: numpy's point)
            from c3bf._numba import kinematics

            self._kinematics_vector = kinematics.kinematics_vector(self.model), kinematics.BASE
        KP, kbase = self._kinematics_vector
        kin = KP is not None and self.limits is None
        if kin:  # evaluated in the kernel: these are not read
            POS = VEL = A0 = np.zeros((1, 1))
            BV = BP = np.zeros((1, 1, 1))
            has_bp = False
        else:
            pos, vel, a0, Bv, Bp = self.model.point(X)
            has_bp = Bp is not None
            POS, VEL, A0, BV = f64(pos), f64(vel), f64(a0), f64(Bv)
            BP = f64(Bp) if has_bp else np.zeros((1, 1, 1))
            KP = np.zeros(1)
        C, V, R, U = f64(C), f64(V), f64(R), f64(U)
        has_axes = axes is not None
        Axc = f64(Ax) if has_axes else np.zeros((1, 1, self.d))
        has_mask = M is not None
        Mc = M if has_mask else np.ones((1, 1), dtype=np.bool_)
        PN = f64(Pn) if Pn is not None else np.zeros((1, 1, self.d))
        h, Lf, b, r, residual, slack, flags, Lg, u, active, modified, code = _output_arrays(B, N, m)
        relaxed = self.slack_penalty is not None
        lo, hi = f64(self.u_min), f64(self.u_max)
        if self.limits is not None:  # the model's limit rows over the batch, hard rows: compiled
            # (c3bf._numba.limits) for a limit set that module knows by name, else the core's limit_rows
            if not hasattr(self, "_packed_limits"):
                self._packed_limits = self._kernels.compiled_limits.pack_limits(self.model, self.limits)
            if self._packed_limits is not None:
                LA, Lb = self._kernels.compiled_limits.batch_rows(self.model, self._packed_limits, X, VEL, A0, BV)
            else:
                LA, Lb, _names = self.model.limit_rows(X, self.limits)
                LA, Lb = self._kernels.compiled_limits.refuse_nonfinite(LA, Lb)  # as batch_rows: never optimal
            LA, Lb = f64(LA), f64(Lb)
            if LA.shape[1] > self._kernels.compiled_limits.MAX_ROWS:  # more rows than the kernel's buffers
                raise C3BFInputError(f"BatchSafetyFilter: at most {self._kernels.compiled_limits.MAX_ROWS} limit "
                                     f"rows on the numba backend, got {LA.shape[1]} (use backend='numpy')")
        else:
            LA, Lb = np.zeros((1, 1, m)), np.zeros((1, 1))
        n_lim = LA.shape[1] if self.limits is not None else 0
        args = (self._barrier_kind, self._barrier_param, self.gamma, kin, f64(X), KP, kbase, POS, VEL, A0, BV, BP,
                has_bp, U, C, V, R, Axc,
                PN, Mc, self.robot_radius, self.margin, f64(self.W), lo, hi, self.config.w_diag is not None, relaxed,
                self.fallback == "exact", self._consts, h, Lf, Lg, b, flags, r, u, code, residual, active, slack,
                modified, has_axes, has_mask, Pn is not None, LA, Lb, n_lim)
        if self.parallel:
            kern.filter_rows_general_parallel(*args)
        else:
            kern.filter_rows_general(0, B, *args)
        bad = np.flatnonzero(code == kern.NEEDS_CALLER_QP)
        if bad.size:  # the numpy backend's DAQP solves (slack QP or least violation), then the same diagnostics
            if self.limits is not None:  # with limits: the single filter's QP stage, row by row
                ub, sb = self._limited(X, U, Lg, b, M, bad)
            else:
                ub, sb = (self._relaxed if relaxed else self._least_violation)(bad, U, Lg, b, M)
            u[bad] = ub
            code[bad] = [_CODE_OF[str(st)] for st in sb]
            kern.finish_rows_general(bad, U, Lg, b, lo, hi, relaxed, self._consts, u, code, residual, active, slack,
                                     modified)
        info = BatchInfo(status=_LABELS[code], h=h, Lf_h=Lf, Lg_h=Lg, residual=residual, active=active,
                         slack=slack, flags=flags, modified=modified, r=r)
        return u, info

    def __repr__(self) -> str:
        return f"BatchSafetyFilter(model={self.model.name!r}, barrier={self.barrier!r}, gamma={self.gamma})"
