"""The CBF-QP safety filter, paper eq. (10).

.. math::

    u^* = \\arg\\min_u\\ (u - u_{ref})^T W (u - u_{ref})
    \\quad\\text{s.t.}\\quad L_f h_j + L_g h_j\\, u + \\gamma h_j \\ge 0 \\ \\ (j = 1..N),
    \\quad u_{min} \\le u \\le u_{max}.

Bounds are *inside* the QP, so the returned input is certified as it is
(no clipping afterwards).  One constraint with a diagonal ``W`` is solved in
closed form (exactly, bounds included); otherwise by the compiled dual
active-set QP when numba is installed, else DAQP.  Optional slack:
``L_f h_j + L_g h_j u + gamma h_j + s_j >= 0``, ``s_j >= 0``, cost
``+ rho |s|^2``.

Inside a control loop the filter never raises for a bad *situation*:

* infeasible QP (no input within bounds meets every constraint): returns the
  least-violating input within the bounds (the ``fallback`` option,
  :mod:`c3bf.qp.least_violation`), ``info.status == "infeasible"``;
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
import struct
import time
import warnings
from functools import cached_property, partial
from operator import attrgetter
from typing import Any, Callable, NamedTuple, Sequence

import numpy as np

from c3bf._checks import MAX_OBSTACLES, count_at_most, obstacle_tuple, real_array
from c3bf.barriers.base import FLAG_ENCLOSED, FLAG_NO_INPUT, NO_INPUT_TOL, Barrier, LieBatch, paired, stack_obstacles
from c3bf.errors import C3BFInputError
from c3bf.filter.config import FilterConfig
from c3bf.filter.info import (
    ACTIVE_TOL, FEAS_TOL, FilterInfo, ObstacleTerms, finish_step, new_info,
    prepare_terms,
)
from c3bf.geometry import Obstacle
from c3bf.models.base import Model
from c3bf.qp import INF, ActiveSetDriver, DaqpDriver, closed_form, solve_daqp, solve_least_violation_auto
from c3bf.qp.scaling import rescale_rows

__all__ = ["SafetyFilter"]

_F64 = np.dtype(np.float64)
_clock = time.perf_counter
_new_terms = tuple.__new__  # ObstacleTerms from a plain tuple, without NamedTuple.__new__'s call overhead


def _too_many(count: int) -> None:
    """Refuse a call with more than :data:`~c3bf._checks.MAX_OBSTACLES` obstacles (every entry's message)."""
    count_at_most(count, MAX_OBSTACLES, "SafetyFilter obstacles per call",
                  hint="split the scene or keep the nearest ones")


def _obstacle_args(obstacles: Any) -> Any:
    """The ``obstacles`` argument of a call as the evaluation paths take it: one :class:`Obstacle`, or a
    tuple or list of at most :data:`~c3bf._checks.MAX_OBSTACLES` (another iterable becomes a tuple, so the
    reference path sees the same obstacles; None, a number or a string raises)."""
    if type(obstacles) is not tuple and type(obstacles) is not list:
        if isinstance(obstacles, Obstacle):
            return obstacles
        obstacles = obstacle_tuple(obstacles, "SafetyFilter obstacles")
    if len(obstacles) > MAX_OBSTACLES:
        _too_many(len(obstacles))
    return obstacles


def _read(path: str, doc: str = "") -> property:
    """A read-only attribute of the filter that reads its config (``path``: dotted, below ``_config``)."""
    return property(attrgetter("_config." + path), doc=doc)


def _option(name: str, arg: str | None = None, doc: str = "") -> property:
    """A filter option read from the config; setting it rebuilds (and re-validates) the config."""

    def set_(self: "SafetyFilter", value: Any) -> None:
        self._replace(**{arg or name: value})

    return property(attrgetter("_config." + name), set_, doc=doc)


class SafetyFilter:
    """CBF-QP safety filter (see module docstring).

    Parameters
    ----------
    model : Model
    barrier : Barrier or str
        A barrier object or a name for :func:`~c3bf.barriers.make_barrier`.
    gamma : float
        ``gamma > 0`` of the linear class-K function ``kappa(h) = gamma h`` (paper: 1), 1/s.
    weights : array_like, optional
        Diagonal (m,) or full (m, m) symmetric positive-definite ``W``; default identity.
    u_min, u_max : array_like, optional
        Input bounds (default: the model's); scalars broadcast; ``np.inf`` entries remove a bound.
    robot_radius : float, optional
        Vehicle enclosing radius ``w/2`` (default: the model's), m.
    margin : float
        Extra safety margin added to every enclosing radius, m.
    slack_penalty : float, optional
        ``rho > 0`` of the relaxed QP; ``None`` (default) means hard constraints.
    fallback : {"exact", "penalty"}, optional
        How an infeasible QP's least-violating input is computed:
        ``"exact"`` (default) the exact two-stage method, compiled when numba is
        installed (:func:`c3bf.qp.solve_least_violation_auto`), else in NumPy
        (:func:`c3bf.qp.solve_least_violation_exact`); ``"penalty"`` one
        large-penalty slack QP through DAQP with a retry ladder
        (:func:`c3bf.qp.solve_least_violation`; badly conditioned for large
        ``|L_g h|``, e.g. the quadrotor with many obstacles).
    limits : bool or dict, default True
        Add the model's speed and state limits (:meth:`~c3bf.models.base.Model.limit_rows`) to the
        QP as hard constraints: True (the model's values), False (none), or a dict overriding some
        values (e.g. ``{"v_max": 0.3, "gain": 5.0}``).
    sample_period : float, optional
        Control period ``T`` (s) of the zero-order hold the filter runs under: every enclosing radius
        grows by the sampled-data margin :func:`c3bf.filter.config.sampled_margin` (from ``T``, the
        input box and the speeds the limits allow; the model's default limits when ``limits`` is
        False).  None (default): no sampled-data margin, the paper's continuous-time setting.
    tie_break : bool or dict, optional
        Break symmetric deadlocks by a consistent clockwise rotation of a stalled reference
        (:mod:`c3bf.filter.tie_break`; off by default): True, or a dict with ``angle`` (rad) and/or
        ``speed`` (stall speed, m/s).  ``info.tie_break`` marks the steps it acted on.

    The options are validated once into :attr:`config`
    (:class:`~c3bf.filter.config.FilterConfig`); assigning an option attribute
    (``filt.gamma = 2.0``) validates it and rebuilds the config.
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
        limits: bool | dict[str, float] = True,
        sample_period: float | None = None,
        tie_break: bool | dict[str, float] = False,
    ) -> None:
        self._set_config(FilterConfig.from_args(
            model, barrier, gamma, weights, u_min, u_max, robot_radius, margin, slack_penalty, fallback, limits,
            sample_period, tie_break,
        ))

    # -- options -------------------------------------------------------
    @property
    def config(self) -> FilterConfig:
        """The validated options."""
        return self._config

    def _set_config(self, config: FilterConfig) -> None:
        self._config = config
        self._solver = _StepSolver(config)
        self._warn_enclosed = _EnclosedWarning(config)
        self._fast = _FastPath(config, self._solver)
        self._fast.warn_enclosed = self._warn_enclosed
        if self._fast.value_and_grad is None:
            self._fast = None
        self._compiled = _CompiledPath.build(config, self._solver)
        self._plain = config.tie_break is None  # __call__ may return the compiled answer as it is

    def __getstate__(self) -> dict:
        return {"config": self._config}  # the solver stages are rebuilt from it

    def __setstate__(self, state: dict) -> None:
        self._set_config(state["config"])

    def _replace(self, **changes: Any) -> None:
        self._set_config(self._config.replace(**changes))

    model = _option("model", doc="The vehicle model.")
    barrier = _option("barrier", doc="The barrier function.")
    gamma = _option("gamma", doc="``gamma`` of ``kappa(h) = gamma h``, 1/s.")
    W = _option("W", "weights", doc="Tracking weight ``W``, shape (m, m).")
    u_min = _option("u_min", doc="Lower input bounds, shape (m,).")
    u_max = _option("u_max", doc="Upper input bounds, shape (m,).")
    robot_radius = _option("robot_radius", doc="Vehicle enclosing radius, m.")
    margin = _option("margin", doc="Safety margin, m.")
    slack_penalty = _option("slack_penalty", doc="``rho`` of the relaxed QP, or None.")
    fallback = _option("fallback", doc="Name of the least-violation fallback.")
    limits = _option("limits", doc="The model's limit values the filter enforces, or None.")
    sample_period = _option("sample_period", doc="Control period of the sampled-data margin, s, or None.")
    tie_break = _option("tie_break", doc="The tie-breaker (:class:`~c3bf.filter.tie_break.TieBreak`), or None.")

    m = _read("model.m", "Input dimension.")
    relative_degree = _read("relative_degree", "Relative degree of the barrier for the model.")
    # the QP-ready values under their former names (tests and callers of the old attributes read them)
    _w_diag = _read("w_diag", "The diagonal of ``W`` when it is diagonal, else None.")
    _lo = _read("lo", "Lower bounds as the QP solvers take them (``-INF`` for none), or None.")
    _hi = _read("hi", "Upper bounds as the QP solvers take them (``INF`` for none), or None.")

    # ------------------------------------------------------------------
    def constraints(self, x: np.ndarray, obstacles: Sequence[Obstacle]) -> tuple[np.ndarray, np.ndarray, LieBatch]:
        """The CBF constraints ``A u >= b`` at ``x``: ``A = L_g h``, ``b = -(L_f h + gamma h)``."""
        c = self._config
        arr = stack_obstacles(obstacles, c.model.dim, c.robot_radius, c.margin, c.barrier)
        lie = c.barrier.lie_batch(c.model, x, arr)
        return lie.Lg_h, -(lie.Lf_h + c.gamma * lie.h), lie

    def __call__(self, x: Any, u_ref: Any, obstacles: Sequence[Obstacle] = ()) -> tuple[np.ndarray, FilterInfo]:
        """Filter ``u_ref`` at state ``x`` against ``obstacles``.

        Evaluated by the compiled single call (:class:`_CompiledPath`,
        :mod:`c3bf._numba.single`) when numba is installed and the kernels
        cover the model and barrier; else by the fast path (:class:`_FastPath`:
        Python floats, no per-call array allocation but the returned ``u``)
        whenever the model and barrier provide float twins; otherwise by the
        vectorised reference path :meth:`call_reference`.  All compute the same
        maths, the model's state limits (``limits``, on by default) included;
        a step the compiled QP does not finish (slack QP, a refused step, a
        QP it could not settle) goes to the shared QP stage
        (:class:`_StepSolver`).  Callers with obstacle arrays:
        :meth:`filter_arrays` (no per-call packing of objects).

        Returns
        -------
        u : ndarray, shape (m,)
            The safe input (never NaN).
        info : FilterInfo

        Raises
        ------
        C3BFInputError
            More than :data:`c3bf._checks.MAX_OBSTACLES` obstacles in one call.
        """
        t0 = _clock()
        compiled = self._compiled
        if compiled is not None and self._plain:
            # first choice: the compiled single call (numba installed, kernels cover the pair; it defers on
            # input it cannot take, which the checks below then see)
            out = compiled(x, u_ref, obstacles, t0)
            if out is not None:
                return out
            if type(obstacles) is tuple or type(obstacles) is list or type(obstacles) is Obstacle:
                compiled = None  # deferred as it was: not twice
        obstacles = _obstacle_args(obstacles)
        out = self._call(x, u_ref, obstacles, t0, compiled)
        tie = self._config.tie_break
        if tie is None or not out[1].modified:
            return out
        return self._tie_break(tie, x, u_ref, obstacles, out, t0)

    def _call(self, x: Any, u_ref: Any, obstacles: Any, t0: float,
              compiled: "_CompiledPath | None") -> tuple[np.ndarray, FilterInfo]:
        if compiled is not None:  # first choice: the compiled single call (numba installed, kernels cover the pair)
            out = compiled(x, u_ref, obstacles, t0)
            if out is not None:
                return out
        fast = self._fast
        if fast is not None:
            out = fast(x, u_ref, obstacles, t0)
            if out is not None:
                return out
        return self.call_reference(x, u_ref, obstacles)

    def _tie_break(self, tie: Any, x: Any, u_ref: Any, obstacles: Any, out: tuple, t0: float) -> tuple:
        """The step again with the rotated reference if the first one stalled the robot (:mod:`.tie_break`)."""
        c = self._config
        xa = c.model.check_state(x)
        ur = c.model.check_input(u_ref, "reference input u_ref")
        B = tie.stalled(c.model, xa, ur, out[0])
        if B is None:
            return out
        u, info = self._call(xa, tie.rotated(B, ur, c.W, c.lo, c.hi), obstacles, t0, self._compiled)
        object.__setattr__(info, "tie_break", True)  # the frozen info of this call, before anyone reads it
        object.__setattr__(info, "modified", True)  # u differs from the caller's u_ref (the rotation moved it)
        return u, info

    def call_reference(
        self, x: Any, u_ref: Any, obstacles: Sequence[Obstacle] = ()
    ) -> tuple[np.ndarray, FilterInfo]:
        """:meth:`__call__` with the constraints from the vectorised NumPy barrier code
        (:meth:`~c3bf.barriers.base.Barrier.lie_batch`); the reference the fast path is tested against."""
        t0 = time.perf_counter()
        obstacles = _obstacle_args(obstacles)
        model = self._config.model
        x = model.check_state(x)
        u_ref = model.check_input(u_ref, "reference input u_ref")
        A, b, lie = self.constraints(x, obstacles)
        if not self._warn_enclosed.done and np.any(lie.flags & FLAG_ENCLOSED):
            self._warn_enclosed(next(ob for ob in obstacles if self._config.barrier.encloses(ob)), stacklevel=3)
        return self._solve_lie(x, u_ref, A, b, lie, t0)

    def _solve_lie(self, x: np.ndarray, u_ref: np.ndarray, A: np.ndarray, b: np.ndarray, lie: LieBatch,
                   t0: float) -> tuple[np.ndarray, FilterInfo]:
        """The shared QP stage on the constraints of a :class:`LieBatch` (the reference paths)."""
        terms = tuple(
            _new_terms(ObstacleTerms, row)
            for row in zip(
                lie.h.tolist(), lie.Lf_h.tolist(), map(tuple, A.tolist()), b.tolist(), lie.flags.tolist(),
                map(tuple, lie.dh_dp.tolist()), map(tuple, lie.dh_dv.tolist()), map(tuple, lie.p.tolist()),
                map(tuple, lie.v.tolist()), lie.r.tolist(),
            )
        )
        return self._solver.solve(u_ref.tolist(), terms, t0, self._solver.limit_data(x))

    def filter_arrays(
        self,
        x: Any,
        u_ref: Any,
        centers: Any,
        velocities: Any = None,
        radii: Any = None,
        axes: Any = None,
        projection_axes: Any = None,
        enclosed: Any = None,
    ) -> tuple[np.ndarray, FilterInfo]:
        """:meth:`__call__` with the obstacles given as arrays (no :class:`~c3bf.geometry.Obstacle` objects).

        The same problem and answer as ``filt(x, u_ref, obstacles)`` for the obstacles that
        :func:`c3bf.batch.obstacle_arrays` turns into these arrays (``filt.filter_arrays(x, u_ref,
        **obstacle_arrays(obstacles, filt.barrier))``), without the per-call packing of objects: the
        arrays go to the compiled single call as one block (numba installed), else to the vectorised
        reference path.  The arrays are validated on every call (shapes, ``radii > 0``; non-finite
        values raise), as the object form validates its obstacles.

        Parameters
        ----------
        x : array_like, shape (n,)
        u_ref : array_like, shape (m,)
        centers : array_like, shape (N, d)
            Obstacle centres, m.
        velocities : array_like, shape (N, d), optional
            Obstacle velocities, m/s (default: static).
        radii : array_like, shape (N,)
            Largest semi-axis of each obstacle (a cylinder the barrier does not project: the radius of
            its enclosing sphere), m, before the robot radius and margin are added.  Default: the
            largest entry of ``axes``.
        axes : array_like, shape (N, d), optional
            Semi-axes (the ellipse barriers read them); default ``radii`` in every axis.
        projection_axes : array_like, shape (N, d), optional
            Axis of each cylinder the barrier projects (``c3bf-projection``); a zero row is not projected.
        enclosed : array_like of bool, shape (N,), optional
            Obstacles given through an enclosing sphere: flagged ``"enclosed"`` (no warning: the caller
            built the sphere).

        Returns
        -------
        u : ndarray, shape (m,)
        info : FilterInfo

        Raises
        ------
        C3BFInputError
            Wrong shapes, non-finite values, radii or axes <= 0, projection axes for a barrier that does
            not project, more than :data:`c3bf._checks.MAX_OBSTACLES` obstacles.
        """
        t0 = _clock()
        compiled = self._compiled
        if compiled is not None and enclosed is None:
            # the arrays as they come (float64, C order, right shapes) go straight to the kernel, which makes
            # the value checks; anything else, or a check that fails, takes the validating path below
            out = compiled.arrays_as_given(x, u_ref, centers, velocities, radii, axes, projection_axes, t0)
            if out is not None:
                return out
        d = self._config.model.dim
        C = _array2(centers, d, "centers")
        N = C.shape[0]
        if N > MAX_OBSTACLES:
            _too_many(N)
        V = np.zeros((N, d)) if velocities is None else _array2(velocities, d, "velocities", N)
        Ax = None if axes is None else _array2(axes, d, "axes", N)
        if radii is None:
            if Ax is None:
                raise C3BFInputError("SafetyFilter.filter_arrays: expected radii (N,) or axes (N, d)")
            R = Ax.max(axis=1) if N else np.zeros(0)
        else:
            R = _array1(radii, N, "radii")
        if N and not (min(R.tolist()) > 0.0 and (Ax is None or Ax.min() > 0.0)):  # NaN fails too
            raise C3BFInputError("SafetyFilter.filter_arrays: expected finite radii and axes > 0, got "
                                 f"radii={R.tolist()}" + ("" if Ax is None else f" axes={Ax.tolist()}"))
        Pn = None
        if projection_axes is not None:
            if "cylinder" not in self._config.barrier.project_kinds:
                raise C3BFInputError(
                    f"SafetyFilter.filter_arrays projection_axes: barrier {self._config.barrier.name!r} does not "
                    "project cylinders (expected projection_axes=None, or barrier 'c3bf-projection')")
            Pn = _array2(projection_axes, d, "projection_axes", N)
            norm = np.sqrt((Pn * Pn).sum(axis=1))
            if not np.all(np.isfinite(norm)):
                raise C3BFInputError("SafetyFilter.filter_arrays projection_axes: expected finite values")
            Pn = np.divide(Pn, norm[:, None], out=np.zeros_like(Pn), where=norm[:, None] > 0)
        E = None
        if enclosed is not None:
            E = np.asarray(enclosed)
            if E.dtype != np.bool_ or E.shape != (N,):
                raise C3BFInputError(f"SafetyFilter.filter_arrays enclosed: expected a bool array of shape ({N},), "
                                     f"got {E.dtype} {E.shape}")
            if not E.any():
                E = None
        compiled = self._compiled
        if compiled is not None:
            out = compiled.call_arrays(x, u_ref, C, V, R, Ax, Pn, E, t0)
            if out is not None:
                return out
        return self._reference_arrays(x, u_ref, C, V, R, Ax, Pn, E, t0)

    def _reference_arrays(self, x, u_ref, C, V, R, Ax, Pn, E, t0) -> tuple[np.ndarray, FilterInfo]:
        """:meth:`filter_arrays` by the vectorised reference path (``lie_batch`` on the stacked arrays)."""
        from c3bf.barriers.base import ObstacleArrays

        c = self._config
        model = c.model
        x = model.check_state(x)
        u_ref = model.check_input(u_ref, "reference input u_ref")
        for name, arr in (("centers", C), ("velocities", V), ("radii", R), ("axes", R if Ax is None else Ax)):
            if not np.all(np.isfinite(arr)):
                raise C3BFInputError(f"SafetyFilter.filter_arrays {name}: expected finite values")
        N, d = C.shape
        grow = c.robot_radius + c.margin
        axes = (np.broadcast_to(R[:, None], (N, d)) if Ax is None else Ax) + grow
        proj = None
        if Pn is not None and np.any(Pn != 0.0):
            proj = np.eye(d)[None] - Pn[:, :, None] * Pn[:, None, :]
        arr = ObstacleArrays(np.ascontiguousarray(C, dtype=float), np.ascontiguousarray(V, dtype=float), R + grow,
                             np.ascontiguousarray(axes, dtype=float), proj, (), E)
        lie = c.barrier.lie_batch(model, x, arr)
        return self._solve_lie(x, u_ref, lie.Lg_h, -(lie.Lf_h + c.gamma * lie.h), lie, t0)

    def __repr__(self) -> str:
        c = self._config
        return (
            f"SafetyFilter(model={c.model.name!r}, barrier={c.barrier!r}, gamma={c.gamma}, "
            f"robot_radius={c.robot_radius}, margin={c.margin})"
        )


class _Limits(NamedTuple):
    """The limit rows of one state split for the QP stage (:meth:`_StepSolver.limit_data`)."""

    lo: list  #: input box tightened by the single-input limit rows (``+-INF`` for none)
    hi: list
    rows_A: list  #: every limit row for the QP (single-input rows with their clipped bounds)
    rows_b: list
    gen_A: list  #: the rows with more than one input (kept as rows in every solve)
    gen_b: list
    A: list  #: the model's rows as given, for the residuals
    b: list
    names: tuple


class _StepSolver:
    """The QP stage of one filter step, shared by the fast and the reference path.

    Given the reference input and the per-obstacle terms (constraints
    ``L_g h_j u >= b_j``): no obstacle -> ``clip(u_ref)``; hard constraints,
    one obstacle, diagonal ``W`` -> the closed form
    (:func:`c3bf.qp.closed_form`); otherwise the compiled dual active-set
    solver (:class:`c3bf.qp.ActiveSetDriver`, numba installed) or DAQP
    (:class:`c3bf.qp.DaqpDriver`; also the slack QP); an infeasible answer ->
    the configured least-violation fallback.  Before the QP,
    :func:`c3bf.filter.info.prepare_terms` drops rounding-noise entries of
    ``L_g h`` and refuses non-finite or overflowing terms (status ``"error"``,
    ``clip(u_ref)``), and so is a step whose limit rows (:meth:`limit_data`)
    are not finite (they are named in ``info.limits_active``); after it, :func:`c3bf.filter.info.finish_step` verifies
    the answer (scaled, NaN-aware residual check; ``modified`` by
    ``MODIFIED_TOL``).
    """

    def __init__(self, config: FilterConfig) -> None:
        self.config = config
        self.m, self.d = config.model.m, config.model.dim
        self.w = None if config.w_diag is None else config.w_diag.tolist()
        self.lo = None if config.lo is None else config.lo.tolist()
        self.hi = None if config.hi is None else config.hi.tolist()
        self.umin, self.umax = config.u_min.tolist(), config.u_max.tolist()
        self.slack_penalty = config.slack_penalty
        self.closed_form_ok = self.w is not None and config.slack_penalty is None
        self.daqp = DaqpDriver(config.W, config.w_diag, config.lo, config.hi)
        self.active_set = ActiveSetDriver(config.W, config.lo, config.hi)
        self.least_violation = config.least_violation
        self.limits = config.limits
        self.model = config.model

    def limit_data(self, x: Any) -> _Limits | None:
        """The model's limit rows at state ``x`` split for the QP stage, or None without limits.

        A row with a single coefficient ``+-1`` (``u_i >= c`` or ``u_i <= c``: the limits of states that
        integrate one input) tightens the box; it is clipped to the input bounds first, so that the
        limits never make the box empty (the input bounds are the actuator's, the limit then gives:
        the input saturates toward the limit).  Other rows ("general") stay rows.
        """
        if self.limits is None:
            return None
        A, b, names = self.model.limit_rows(np.asarray(x, dtype=float), self.limits)
        A, b = A.tolist(), b.tolist()
        lo = list(self.umin)
        hi = list(self.umax)
        rows_A, rows_b, gen_A, gen_b = [], [], [], []
        for row, bj in zip(A, b):
            nz = [i for i, a in enumerate(row) if a != 0.0]
            if len(nz) == 1 and abs(row[nz[0]]) == 1.0:
                i = nz[0]
                if row[i] > 0.0:  # u_i >= bj
                    val = min(bj, self.umax[i])
                    lo[i] = max(lo[i], val)
                    rows_b.append(val)
                else:  # -u_i >= bj, i.e. u_i <= -bj
                    val = max(-bj, self.umin[i])
                    hi[i] = min(hi[i], val)
                    rows_b.append(-val)
                rows_A.append(tuple(row))
            else:
                gen_A.append(tuple(row))
                gen_b.append(bj)
        rows_A += gen_A
        rows_b += gen_b
        lo = [v if math.isfinite(v) else -INF for v in lo]
        hi = [v if math.isfinite(v) else INF for v in hi]
        return _Limits(lo, hi, rows_A, rows_b, gen_A, gen_b, A, b, names)

    def _project_limits(self, u: list, lim: _Limits) -> list:
        """``u`` moved (in the ``W`` metric) onto the general limit rows within the tightened box.

        Keeps the limits hard after a least-violation or slack solve of the obstacle rows.
        """
        if not lim.gen_A or all(sum(a * e for a, e in zip(row, u)) >= bj for row, bj in zip(lim.gen_A, lim.gen_b)):
            return u
        if len(lim.gen_A) == 1 and self.w is not None:
            return closed_form(self.w, u, lim.gen_A[0], lim.gen_b[0], lim.lo, lim.hi)[0]
        c = self.config
        GA, Gb = np.array(lim.gen_A, dtype=float), np.array(lim.gen_b, dtype=float)
        res = solve_daqp(c.W, np.array(u), GA, Gb, np.array(lim.lo), np.array(lim.hi))
        if res.status == "optimal":
            return res.u.tolist()
        # the limit rows conflict among themselves in the box (a state the box cannot keep within every
        # limit, e.g. the quadrotor's speed and tilt rows at once): they are kept in the model's order of
        # priority (its limit_rows order; the quadrotor's speed row first), a row joining only if the
        # rows kept so far and it remain feasible
        keep: list[int] = []
        best = None
        for j in range(len(lim.gen_A)):
            trial = keep + [j]
            r = solve_daqp(c.W, np.array(u), GA[trial], Gb[trial], np.array(lim.lo), np.array(lim.hi))
            if r.status == "optimal":
                keep, best = trial, r
        return best.u.tolist() if best is not None else u

    def solve(self, ur: list, terms: tuple, t0: float, lim: _Limits | None = None) -> tuple[np.ndarray, FilterInfo]:
        """``(u, info)`` for reference input ``ur`` (m floats), ``terms`` (ObstacleTerms per obstacle) and
        the limit rows ``lim`` (:meth:`limit_data`; None: no limits)."""
        k = len(terms)
        qp_terms, usable = prepare_terms(terms) if k else (terms, True)
        # limit rows that are not finite (a state so far out that the model's rows overflow): refused as
        # prepare_terms refuses obstacle rows, status "error", clip(u_ref); the rows are named in limits_active
        limits_ok = lim is None or _rows_finite(lim.A, lim.b)
        if not usable or not limits_ok:  # overflowing magnitudes or non-finite terms: refused, never "optimal"
            solver = "none"
            u = [min(max(a, lo), hi) for a, lo, hi in zip(ur, self.umin, self.umax)]
            status = "error"
        elif k == 0 and (lim is None or not lim.gen_A):
            solver = "none"
            lo, hi = (self.umin, self.umax) if lim is None else (lim.lo, lim.hi)
            u = [min(max(a, lo), hi) for a, lo, hi in zip(ur, lo, hi)]
            status = "optimal"
        elif k == 1 and self.closed_form_ok and (lim is None or not lim.gen_A):
            solver = "closed_form"
            t = qp_terms[0]
            if lim is None:
                u, status = closed_form(self.w, ur, t.Lg_h, t.b, self.lo, self.hi)
            else:
                u, status = closed_form(self.w, ur, t.Lg_h, t.b, lim.lo, lim.hi)
                if status == "infeasible":  # the box point maximising L_g h u: the limits stay hard
                    u = self._project_limits(u, lim)
        else:
            u, status, solver = self._solve_general(ur, qp_terms, lim)
        u, status, residuals, modified = finish_step(
            ur, u, status, qp_terms if usable else terms, self.umin, self.umax, self.slack_penalty is not None
        )
        if not usable or not limits_ok:
            status = "error"
        active = ()
        if lim is not None:
            names = []
            for row, bj, name in zip(lim.A, lim.b, lim.names):
                rl = sum([a * e for a, e in zip(row, u)]) - bj
                if not limits_ok and not _rows_finite((row,), (bj,)):
                    names.append(name)  # a row that cannot be evaluated is not known to hold
                elif rl <= ACTIVE_TOL * (1.0 + abs(bj)):
                    names.append(name)
                    if status == "optimal" and -rl > FEAS_TOL * (1.0 + abs(bj)):
                        status = "infeasible"  # a limit the input bounds cannot meet (state beyond it)
            active = tuple(names)
        info = new_info(status, modified, solver, time.perf_counter() - t0, qp_terms, residuals, self.m, self.d,
                        active)
        return np.array(u), info

    def _solve_general(self, ur: list, terms: tuple, lim: _Limits | None = None) -> tuple[list, str, str]:
        """``(u, status, solver)``: the compiled active-set QP (numba installed; else, or if it fails or
        finds the problem infeasible, DAQP), or the slack QP through DAQP; then the least-violation fallback
        if infeasible."""
        c = self.config
        A, b = rescale_rows([t.Lg_h for t in terms], [t.b for t in terms])
        if c.slack_penalty is None:
            if lim is not None:
                A = A + lim.rows_A
                b = b + lim.rows_b
            out = self.active_set.solve(ur, A, b)
            if out is not None and out[1] == "optimal":
                solver = "active_set"
                u, status = out
            else:  # no kernel, a kernel error, or an infeasible verdict: DAQP decides (a second opinion on the
                # degenerate problems, e.g. a feasible set that is a single point, where the kernel can call a
                # feasible problem infeasible)
                solver = "daqp"
                u, status = self.daqp.solve(ur, A, b)
            if status != "infeasible":
                return u, status, solver
        else:
            solver = "daqp"
        if not terms:  # limit rows alone and infeasible (a state beyond a limit): nearest point to them
            return self._project_limits([min(max(e, l), h) for e, l, h in zip(ur, lim.lo, lim.hi)], lim), \
                "infeasible", solver
        A = np.array(A[:len(terms)], dtype=float).reshape(len(terms), self.m)
        b = np.array(b[:len(terms)], dtype=float)
        # limits are hard: the obstacle rows relax inside the box the limits tighten, then the general limit
        # rows are restored by a projection (docs/validity.md, "Speed and state limits")
        lo, hi = (c.lo, c.hi) if lim is None else (np.array(lim.lo), np.array(lim.hi))
        if c.slack_penalty is not None:
            relaxed = solve_daqp(c.W, np.array(ur), A, b, lo, hi, c.slack_penalty)
            if relaxed.status == "optimal":  # a DAQP failure goes to the fallback, never clip(u_ref) unfiltered
                u = relaxed.u.tolist()
                return (u if lim is None else self._project_limits(u, lim)), relaxed.status, solver
        least = self.least_violation(c.W, np.array(ur), A, b, lo, hi)
        u = least.u.tolist()
        return (u if lim is None else self._project_limits(u, lim)), least.status, solver


def _rows_finite(A: list, b: list) -> bool:
    """Whether every entry of the rows ``A`` (lists of floats) and of ``b`` is finite (no inf, no NaN)."""
    isfinite = math.isfinite
    return all(map(isfinite, b)) and all([all(map(isfinite, row)) for row in A])


class _EnclosedWarning:
    """Warns once per filter that the barrier sees a cylinder only through its enclosing sphere.

    The per-obstacle flag ``"enclosed"`` (:data:`~c3bf.barriers.base.FLAG_ENCLOSED`) is set on
    every call; this warning (:func:`warnings.warn`, a ``UserWarning``) is given on the first.
    """

    __slots__ = ("config", "done")

    def __init__(self, config: FilterConfig) -> None:
        self.config, self.done = config, False

    def __call__(self, ob: Obstacle, stacklevel: int = 5) -> None:
        if self.done:
            return
        self.done = True
        c = self.config
        r = ob.enclosing_radius(c.robot_radius, c.margin)
        warnings.warn(
            f"barrier {c.barrier.name!r} sees the cylinder {ob.name + ' ' if ob.name else ''}(radius {ob.radius:g} m, height "
            f"{ob.height:g} m) as the sphere enclosing it (radius {r:g} m with the robot radius and margin): "
            "the robot keeps clear of that sphere, far wider than the cylinder; use barrier 'c3bf-projection' "
            "for long obstacles (info.flags marks such obstacles 'enclosed')",
            UserWarning,
            stacklevel=stacklevel,
        )


class _FastPath:
    """The constraint evaluation of :meth:`SafetyFilter.__call__` in Python floats.

    Computes what :meth:`~c3bf.barriers.base.Barrier.lie_batch` computes
    (module docstring of :mod:`c3bf.barriers.base`) for one state: the model's
    ``_point_lists`` (float twin of :meth:`~c3bf.models.base.Model.point`:
    ``p_v, v_v, a_0`` and the columns of ``B_v``, ``B_p``), per obstacle
    ``p = c - p_v``, ``v = c_dot - v_v`` (projected, ``P = I - n n^T``, for
    obstacles the barrier projects), the barrier's
    :meth:`~c3bf.barriers.base.Barrier.scalar_value_and_grad`, and

    .. math::

        L_f h = \\langle \\partial_p h, v\\rangle - \\langle \\partial_v h, a_0\\rangle, \\qquad
        L_g h = -\\partial_p h^T B_p - \\partial_v h^T B_v,

    with ``dh/dp = P dh/dp'``, ``dh/dv = P dh/dv'`` on projected obstacles.
    The dot products are written out for ``d = 2`` and ``d = 3``; the
    ``L_g h`` columns for the common input counts.  Anything unusual (a
    non-Obstacle, a wrong dimension, a non-finite obstacle, an unbounded
    cylinder the barrier does not project, input needing the strict checks)
    returns None and the reference path decides (it raises the same errors).
    """

    def __init__(self, config: FilterConfig, solver: _StepSolver) -> None:
        model, barrier = config.model, config.barrier
        self.solver = solver
        self.check_state, self.check_input = model.check_state, model.check_input
        self.value_and_grad: Callable | None = barrier.fast_kernel()
        # the model's float twin of point(), or (a subclass that overrides point() alone) the generic one
        self.kin = model._point_lists if paired(type(model), "point", "_point_lists") else partial(
            Model._point_lists, model
        )
        self.n, self.m, self.d = model.n, model.m, model.dim
        self.needs_axes = bool(getattr(barrier, "scalar_needs_axes", False))
        self.projects_cylinders = "cylinder" in barrier.project_kinds
        self.gamma = config.gamma
        self.rr, self.mg = config.robot_radius, config.margin

    def __call__(self, x: Any, u_ref: Any, obstacles: Any, t0: float) -> tuple[np.ndarray, FilterInfo] | None:
        xl = _floats(x, self.n)
        if xl is None:
            xl = self.check_state(x).tolist()
        ur = _floats(u_ref, self.m)
        if ur is None:
            ur = self.check_input(u_ref, "reference input u_ref").tolist()
        if isinstance(obstacles, Obstacle):
            obstacles = (obstacles,)
        terms = self.evaluate_planar(xl, obstacles) if self.d == 2 else self.evaluate_spatial(xl, obstacles)
        if terms is None:
            return None
        return self.solver.solve(ur, terms, t0, None if self.solver.limits is None else self.solver.limit_data(xl))

    def evaluate_planar(self, xl: list, obstacles: Sequence[Obstacle]) -> tuple | None:
        """Per-obstacle :class:`ObstacleTerms` for a 2D workspace (circles, ellipses), or None."""
        value_and_grad, needs_axes, gamma, m = self.value_and_grad, self.needs_axes, self.gamma, self.m
        rr, mg = self.rr, self.mg
        (px, py), (wx, wy), (ax, ay), bv, bp = self.kin(xl)
        if m == 2:
            (b00, b10), (b01, b11) = bv
            if bp is not None:
                (c00, c10), (c01, c11) = bp
        terms = []
        append = terms.append
        for ob in obstacles:
            if not isinstance(ob, Obstacle):
                return None
            kind = ob.kind
            if (kind != "circle" and kind != "ellipse") or ob.center.shape[0] != 2:
                return None
            cx, cy = ob.center.tolist()
            vx, vy = ob.velocity.tolist()
            if not (cx + cy + vx + vy) * 0.0 == 0.0:  # non-finite (or huge): the reference path decides
                return None
            r = ob.radius + rr + mg
            p = (cx - px, cy - py)
            v = (vx - wx, vy - wy)
            h, (hp0, hp1), (hv0, hv1), fl = value_and_grad(p, v, r, [a + rr + mg for a in ob.axes.tolist()] if needs_axes else None)
            lf = (hp0 * v[0] + hp1 * v[1]) - (hv0 * ax + hv1 * ay)
            if m == 2:
                g0 = -(hv0 * b00 + hv1 * b10)
                g1 = -(hv0 * b01 + hv1 * b11)
                if bp is not None:
                    g0 = g0 - (hp0 * c00 + hp1 * c10)
                    g1 = g1 - (hp0 * c01 + hp1 * c11)
                lg = (g0, g1)
                gmax = abs(g0) if abs(g0) > abs(g1) else abs(g1)
            else:
                lg = [-(hv0 * e0 + hv1 * e1) for e0, e1 in bv]
                if bp is not None:
                    lg = [g - (hp0 * e0 + hp1 * e1) for g, (e0, e1) in zip(lg, bp)]
                lg = tuple(lg)
                gmax = max(map(abs, lg))
            if gmax <= NO_INPUT_TOL * ((abs(hp0) + abs(hp1)) + (abs(hv0) + abs(hv1)) + 1e-300):
                fl |= FLAG_NO_INPUT
            append(_new_terms(ObstacleTerms, (h, lf, lg, -(lf + gamma * h), fl, (hp0, hp1), (hv0, hv1), p, v, r)))
        return tuple(terms)

    def evaluate_spatial(self, xl: list, obstacles: Sequence[Obstacle]) -> tuple | None:
        """Per-obstacle :class:`ObstacleTerms` for a 3D workspace (spheres, ellipsoids, cylinders), or None."""
        value_and_grad, needs_axes, gamma, m = self.value_and_grad, self.needs_axes, self.gamma, self.m
        rr, mg = self.rr, self.mg
        (px, py, pz), (wx, wy, wz), (ax, ay, az), bv, bp = self.kin(xl)
        unroll = bp is None and (m == 3 or m == 4)
        if unroll:
            (e00, e01, e02), (e10, e11, e12), (e20, e21, e22) = bv[:3]
            if m == 4:
                e30, e31, e32 = bv[3]
        terms = []
        append = terms.append
        for ob in obstacles:
            if not isinstance(ob, Obstacle):
                return None
            if ob.center.shape[0] != 3:
                return None
            kind = ob.kind
            axis = None
            if kind == "cylinder":
                if self.projects_cylinders:
                    r = ob.radius + rr + mg
                    axis = ob.axis.tolist()
                else:
                    r = ob.enclosing_radius(rr, mg, projected=False)
                    if not math.isfinite(r):
                        return None
                    if not self.warn_enclosed.done:
                        self.warn_enclosed(ob)
            elif kind == "sphere" or kind == "ellipsoid":
                r = ob.radius + rr + mg
            else:
                return None
            cx, cy, cz = ob.center.tolist()
            vx, vy, vz = ob.velocity.tolist()
            if not (cx + cy + cz + vx + vy + vz) * 0.0 == 0.0:  # non-finite (or huge): the reference path decides
                return None
            p = (cx - px, cy - py, cz - pz)
            v = (vx - wx, vy - wy, vz - wz)
            axes = [a + rr + mg for a in ob.axes.tolist()] if needs_axes else None
            if axis is None:
                h, hp, hv, fl = value_and_grad(p, v, r, axes)
                hp0, hp1, hp2 = hp
                hv0, hv1, hv2 = hv
            else:  # h(P p, P v) with P = I - n n^T; dh/dp = P dh/dp', dh/dv = P dh/dv' (P symmetric)
                n0, n1, n2 = axis
                s = n0 * p[0] + n1 * p[1] + n2 * p[2]
                pq = (p[0] - s * n0, p[1] - s * n1, p[2] - s * n2)
                s = n0 * v[0] + n1 * v[1] + n2 * v[2]
                vq = (v[0] - s * n0, v[1] - s * n1, v[2] - s * n2)
                h, (q0, q1, q2), (t0, t1, t2), fl = value_and_grad(pq, vq, r, axes)
                s = n0 * q0 + n1 * q1 + n2 * q2
                hp0, hp1, hp2 = q0 - s * n0, q1 - s * n1, q2 - s * n2
                s = n0 * t0 + n1 * t1 + n2 * t2
                hv0, hv1, hv2 = t0 - s * n0, t1 - s * n1, t2 - s * n2
            if kind == "cylinder" and axis is None:
                fl |= FLAG_ENCLOSED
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
                lg = tuple(lg)
                gmax = max(map(abs, lg))
            if gmax <= NO_INPUT_TOL * ((abs(hp0) + abs(hp1) + abs(hp2)) + (abs(hv0) + abs(hv1) + abs(hv2)) + 1e-300):
                fl |= FLAG_NO_INPUT
            append(_new_terms(ObstacleTerms, (
                h, lf, lg, -(lf + gamma * h), fl, (hp0, hp1, hp2), (hv0, hv1, hv2), p, v, r
            )))
        return tuple(terms)


def _floats(value: Any, size: int) -> list | None:
    """``value`` as a list of ``size`` finite floats, or None to defer to the strict checker."""
    if type(value) is np.ndarray:
        if value.dtype is not _F64 or value.shape != (size,):
            return None
        out = value.tolist()
    elif type(value) is list or type(value) is tuple:
        if len(value) != size:
            return None
        for e in value:  # bools and strings are not numbers: the strict checker refuses them
            if type(e) is bool or type(e) is str:
                return None
        try:
            out = [float(e) for e in value]
        except (TypeError, ValueError):
            return None
    else:
        return None
    # finite iff 0 * sum == 0 (a NaN/inf or an overflowing sum fails; the strict check then decides)
    return out if sum(out) * 0.0 == 0.0 else None


def _array2(value: Any, d: int, name: str, N: int | None = None) -> np.ndarray:
    """An (N, d) float array of obstacle data (strictly checked unless it already is a float64 array)."""
    if not (type(value) is np.ndarray and value.dtype is _F64):
        value = real_array(value, f"SafetyFilter.filter_arrays {name}")
    if value.ndim != 2 or value.shape[1] != d or (N is not None and value.shape[0] != N):
        want = f"({'N' if N is None else N}, {d})"
        raise C3BFInputError(f"SafetyFilter.filter_arrays {name}: expected shape {want}, got {value.shape}")
    return value


def _array1(value: Any, N: int, name: str) -> np.ndarray:
    """An (N,) float array of obstacle data."""
    if not (type(value) is np.ndarray and value.dtype is _F64):
        value = real_array(value, f"SafetyFilter.filter_arrays {name}")
    if value.shape != (N,):
        raise C3BFInputError(f"SafetyFilter.filter_arrays {name}: expected shape ({N},), got {value.shape}")
    return value


#: whether :class:`SafetyFilter` may use the compiled single call (numba importable); tests set it False
USE_COMPILED = True


class _CompiledInfo(FilterInfo):
    """:class:`FilterInfo` whose per-obstacle fields are read from a copy of the compiled call's buffer
    (``_T``, columns as :func:`c3bf._numba.single.filter_one`), built only when first read."""

    @cached_property
    def terms(self) -> tuple:  # type: ignore[override]
        return _terms_of(self._T, self.m, self.d)

    @cached_property
    def constraint_residuals(self) -> tuple:  # type: ignore[override]
        return tuple(self._T[:, 5].tolist())

    @cached_property
    def limits_active(self) -> tuple:  # type: ignore[override]
        """The limit rows holding with equality or violated (``A_l u - b_l <= ACTIVE_TOL (1 + |b_l|)``)."""
        if self._L is None:
            return ()
        return tuple(name for name, (rl, bl) in zip(self._names, self._L) if rl <= ACTIVE_TOL * (1.0 + abs(bl)))


def _terms_of(T: np.ndarray, m: int, d: int) -> tuple:
    """ObstacleTerms per row of a compiled terms buffer ``T`` (N, 6 + m + 4 d)."""
    o = 6 + m
    return tuple(
        _new_terms(ObstacleTerms, (row[0], row[1], tuple(row[6:o]), row[2], int(row[3]), tuple(row[o:o + d]),
                                   tuple(row[o + d:o + 2 * d]), tuple(row[o + 2 * d:o + 3 * d]),
                                   tuple(row[o + 3 * d:o + 4 * d]), row[4]))
        for row in T.tolist()
    )


class _CompiledPath:
    """The compiled single call (:func:`c3bf._numba.single.filter_one`) behind :meth:`SafetyFilter.__call__`.

    The filter's constants are packed once (:func:`c3bf._numba.single.pack_constants`), and so is the
    kernel's workspace (:func:`c3bf._numba.single.workspace`, sized for ``MAX_OBSTACLES``: the kernel
    allocates nothing; one filter object is therefore not for concurrent calls from several threads).
    Per call each obstacle's packed row (``Obstacle._row``, or ``_prow`` with the projection axis: the
    immutable buffer behind its arrays, :mod:`c3bf.geometry`) is copied into a reused ``(N, k)`` buffer
    (one ``bytes`` join and one copy; a row dropped by an attribute assignment is rebuilt and cached
    first, :meth:`_pack`; barriers reading semi-axes pack the floats with one ``struct`` packer), the
    kernel writes ``u`` and the per-obstacle terms into two fresh arrays, and :class:`FilterInfo` reads
    them lazily (:class:`_CompiledInfo`, its other fields from a per-return-code template).
    The model's state-limit rows are the kernel's too (:mod:`c3bf._numba.limits`, packed once when the
    model's limit set is one the kernel knows by name; otherwise :meth:`build` returns None and the
    float path keeps every row), and so are the verification rules of the QP stage (noise entries,
    overflow refusal, row scaling, :func:`~c3bf.filter.info.finish_step`'s rule, the limit check).
    A step the kernel hands back (a refused or slack step, a QP it could not finish) goes to the shared
    QP stage (:class:`_StepSolver`) with the terms it computed; input it cannot take (not float64
    arrays or float sequences of the right length, non-finite values, non-Obstacle items, a wrong
    dimension) returns None and the next path decides.  :meth:`call_arrays` takes the obstacles as
    arrays (:meth:`SafetyFilter.filter_arrays`).
    """

    @classmethod
    def build(cls, config: FilterConfig, solver: _StepSolver) -> "_CompiledPath | None":
        """The compiled path of ``config``, or None (no numba, or a model/barrier the kernels do not cover)."""
        if not USE_COMPILED:
            return None
        try:
            import numba  # noqa: F401
        except ImportError:
            return None
        from c3bf.batch.filter import _numba_barrier, _numba_consts
        from c3bf.models.bicycle import Bicycle, BicycleExact
        from c3bf.models.bicycle_steer import BicycleSteer
        from c3bf.models.point_mass import PointMass2D, PointMass3D
        from c3bf.models.quadrotor import Quadrotor
        from c3bf.models.unicycle import Unicycle

        bar = _numba_barrier(config.barrier)
        if bar is None:
            return None
        from c3bf._numba import limits as compiled_limits
        from c3bf._numba import single as kernel

        packed = compiled_limits.pack_limits(config.model, config.limits)
        if packed is None:  # a limit set the kernel does not know by name: the float path keeps every row
            return None

        model, t = config.model, type(config.model)  # exact classes: a subclass may change point()
        extras = np.zeros(0)
        if t is Unicycle:
            kind, param = kernel.UNICYCLE, float(model.params.l)
        elif t is Bicycle or t is BicycleExact:
            kind, param = kernel.BICYCLE, float(model.params.l_r)
        elif t is PointMass2D:
            kind, param = kernel.POINT2D, 0.0
        elif t is PointMass3D:
            kind, param = kernel.POINT3D, 0.0
        elif t is Quadrotor:
            kind, param, extras = kernel.QUADROTOR, 0.0, kernel.quadrotor_extras(model)
        elif t is BicycleSteer:
            kind, param, extras = kernel.BICYCLE_STEER, 0.0, np.array([model.params.l_f, model.params.l_r], float)
        else:
            return None
        return cls(config, solver, kernel, kind, param, int(bar[0]), float(bar[1]), extras, _numba_consts(None),
                   packed)

    def __init__(self, config: FilterConfig, solver: _StepSolver, kernel: Any, kind: int, param: float,
                 barrier_kind: int, barrier_param: float, extras: np.ndarray, consts: np.ndarray,
                 limits: tuple[np.ndarray, tuple[str, ...]]) -> None:
        model, barrier = config.model, config.barrier
        m, d = model.m, model.dim
        self.solver, self.kernel, self.run = solver, kernel, kernel.filter_one
        self.run_arrays = kernel.filter_one_arrays
        self.none_rows = np.empty((0, d))  # an absent optional array of filter_one_arrays
        self.n, self.m, self.d = model.n, m, d
        self.needs_axes = bool(getattr(barrier, "scalar_needs_axes", False))
        self.projects = d == 3 and "cylinder" in barrier.project_kinds
        self.xshape, self.ushape = (model.n,), (m,)
        self.simple = not self.needs_axes and not self.projects  # rows: centre, velocity, radius
        self.projects_only = self.projects and not self.needs_axes  # rows: centre, velocity, radius, axis
        self.cols = 2 * d + 1 + (d if self.needs_axes else 0) + (d if self.projects else 0)
        self.tcols = 6 + m + 4 * d  # the terms buffer's columns (kernel.filter_one)
        self.no_axis = [0.0] * d
        lo = np.full(m, -np.inf) if config.lo is None else config.lo
        hi = np.full(m, np.inf) if config.hi is None else config.hi
        self.P = kernel.pack_constants(kind, param, barrier_kind, barrier_param, config.gamma, config.robot_radius,
                                       config.margin, self.needs_axes, self.projects, config.slack_penalty is not None,
                                       config.w_diag is not None, config.least_violation is solve_least_violation_auto,
                                       m, d, consts, lo, hi,
                                       np.asarray(config.W, dtype=float), extras,
                                       np.asarray(config.u_min, dtype=float), np.asarray(config.u_max, dtype=float),
                                       limits[0])
        self.limit_names = limits[1]
        self.n_limits = len(limits[1])
        # one workspace per filter, sized for MAX_OBSTACLES: the kernel carves every scratch array from it
        # (a filter object is therefore not for concurrent calls from several threads: one filter per thread)
        self.WS, self.IWS = kernel.workspace(m, d, MAX_OBSTACLES)
        self.LR = self.WS[:2 * kernel.LR_ROWS].reshape(kernel.LR_ROWS, 2)  # the limit rows' residual and b
        # the obstacle rows of the object API are copied (or written by struct) into one buffer (views per N)
        self.obuf = np.empty(MAX_OBSTACLES * self.cols)
        self.obytes = memoryview(self.obuf).cast("B")  # its bytes: the obstacles' packed rows are copied in
        # per N: (view, packer, shape of the terms buffer, size in bytes), made on first use (_block); index N
        self.blocks: list[tuple[np.ndarray, Callable, tuple[int, int], int] | None] = [None] * (MAX_OBSTACLES + 1)
        # per kernel return code: the FilterInfo fields but the time and the terms buffer (_template)
        self.templates: dict[int, dict[str, Any]] = {}

    def _row(self, ob: Obstacle) -> list:
        row = ob.center.tolist() + ob.velocity.tolist()
        if ob.kind == "cylinder" and not self.projects:
            # enclosed in a sphere: the float path sets the 'enclosed' flag and warns (issue 9 item 6)
            raise TypeError("enclosed cylinder")
        row.append(ob.radius)
        if self.needs_axes:
            row += ob.axes.tolist()
        if self.projects:
            row += ob.axis.tolist() if ob.kind == "cylinder" else self.no_axis
        return row

    def _block(self, N: int) -> tuple[np.ndarray, Callable, tuple[int, int], int]:
        """The (N, cols) view of the obstacle buffer, the ``struct`` packer of its N rows, the shape
        ``(N, tcols)`` of the terms buffer and the block's size in bytes (made once per N)."""
        view = self.obuf[:N * self.cols].reshape(N, self.cols)
        pack = struct.Struct(f"{N * self.cols}d").pack_into
        block = self.blocks[N] = (view, pack, (N, self.tcols), 8 * N * self.cols)
        return block

    def _pack(self, obstacles: Sequence[Any], block: tuple) -> bool:
        """The obstacles' rows written into the block, each built (and cached on the obstacle) if it is not
        yet; False (defer) for input the kernel cannot take: not Obstacles, an enclosed cylinder, rows of
        another dimension."""
        try:
            if self.simple:
                data = b"".join([ob._kernel_row() if ob._row is None else ob._row for ob in obstacles])
            elif self.projects_only:  # a cylinder's axis, zeros (no projection) for the other shapes
                no_axis = self.no_axis
                data = b"".join([ob._kernel_row_axis(no_axis) if ob._prow is None else ob._prow for ob in obstacles])
            else:
                flat: list = []
                for ob in obstacles:
                    flat += self._row(ob)
                block[1](self.obuf, 0, *flat)
                return True
            self.obytes[:block[3]] = data
        except (AttributeError, TypeError, ValueError, struct.error):  # not Obstacles, rows of mixed dimension
            return False
        return True

    def _template(self, code: int) -> dict[str, Any]:
        """The :class:`_CompiledInfo` fields of a step that returned ``code`` (a finished step: not 4, 5),
        in the order of the info's ``__dict__``; ``solve_time_s`` and ``_T`` are set per call."""
        tmpl = self.templates[code] = {
            "status": _LABELS[code & 7], "modified": code >= 32, "solver": _SOLVERS[(code >> 3) & 3],
            "solve_time_s": 0.0, "m": self.m, "d": self.d, "_T": None, "_L": None, "_names": self.limit_names,
        }
        return tmpl

    def _inputs(self, x: Any, u_ref: Any) -> tuple[np.ndarray | None, np.ndarray | None]:
        """``x`` and ``u_ref`` as contiguous float64 arrays of the right shape (None: the next path decides).

        A 1-D float64 array of strides ``(8,)`` and the right length is taken as it is (used by
        :meth:`__call__` and :meth:`call_arrays`)."""
        if type(x) is _ND and x.dtype is _F64 and x.strides == _S8 and len(x) == self.n:
            xa = x
        else:
            xa = _float_array(x, self.n)
        ua = u_ref
        if not (type(ua) is _ND and ua.dtype is _F64 and ua.strides == _S8 and len(ua) == self.m):
            ua = _float_array(u_ref, self.m)
        return xa, ua

    def __call__(self, x: Any, u_ref: Any, obstacles: Any, t0: float) -> tuple[np.ndarray, FilterInfo] | None:
        """The step on the kernel, or None (defer): input it cannot take, more than MAX_OBSTACLES obstacles.

        The hot path of :meth:`SafetyFilter.__call__`, written out (no helper calls on a finished step):
        a float64 ``x`` / ``u_ref`` is taken as it is when its strides are ``(8,)`` (1-D, C order) and its
        length is right; each obstacle's floats are its cached kernel row (:meth:`Obstacle._kernel_row`,
        built on first use and dropped when an attribute is assigned); the info's fields come from a
        per-code template (:meth:`_template`), as :meth:`finish` builds them.
        """
        xa, ua = self._inputs(x, u_ref)
        if xa is None or ua is None:
            return None
        to = type(obstacles)
        if to is Obstacle:
            obstacles = (obstacles,)
        elif to is not list and to is not tuple:
            return None
        N = len(obstacles)
        if N > MAX_OBSTACLES:
            return None
        block = self.blocks[N]
        if block is None:
            block = self._block(N)
        if self.simple or self.projects_only:
            # the obstacles' cached rows (packed doubles) copied into the block; a row not built yet (None),
            # an item that is not an Obstacle or a row of another length fails the join or the copy, and
            # _pack builds the rows or defers
            try:
                if not self.simple:
                    self.obytes[:block[3]] = b"".join([ob._prow for ob in obstacles])
                elif N == 1:
                    self.obytes[:block[3]] = obstacles[0]._row
                else:
                    self.obytes[:block[3]] = b"".join([ob._row for ob in obstacles])
            except (AttributeError, TypeError, ValueError):
                if not self._pack(obstacles, block):
                    return None
        elif not self._pack(obstacles, block):
            return None
        u = _empty(self.m)
        T = _empty(block[2])
        code = self.run(self.P, xa, ua, block[0], u, T, self.WS, self.IWS)
        return self.finish(xa, ua, u, T, code, t0)

    def arrays_as_given(self, x: Any, u_ref: Any, C: Any, V: Any, R: Any, Ax: Any, Pn: Any,
                        t0: float) -> tuple[np.ndarray, FilterInfo] | None:
        """:meth:`call_arrays` when every array is a float64 array of the shape :meth:`SafetyFilter.filter_arrays`
        expects (and projection axes only for a projecting barrier); else None, without checking more."""
        nd = _ND
        if type(C) is not nd or type(R) is not nd or C.dtype is not _F64 or R.dtype is not _F64:
            return None
        shape = C.shape
        if len(shape) != 2 or shape[1] != self.d or shape[0] > MAX_OBSTACLES or R.shape != shape[:1]:
            return None
        if V is not None and not (type(V) is nd and V.dtype is _F64 and V.shape == shape):
            return None
        if Ax is not None or Pn is not None:
            if Ax is not None and not (type(Ax) is nd and Ax.dtype is _F64 and Ax.shape == shape):
                return None
            if Pn is not None and not (type(Pn) is nd and Pn.dtype is _F64 and Pn.shape == shape):
                return None
            if Pn is not None and not self.projects:
                return None  # the validating path raises
        return self.call_arrays(x, u_ref, C, V, R, Ax, Pn, None, t0)

    def call_arrays(self, x: Any, u_ref: Any, C: np.ndarray, V: np.ndarray | None, R: np.ndarray,
                    Ax: np.ndarray | None, Pn: np.ndarray | None, E: np.ndarray | None,
                    t0: float) -> tuple[np.ndarray, FilterInfo] | None:
        """:meth:`SafetyFilter.filter_arrays` on the kernel (:func:`c3bf._numba.single.filter_one_arrays`, which
        builds the obstacle block and makes the value checks), or None (defer).  ``V``, ``Ax``, ``Pn`` None:
        static, ``R`` in every axis, no projection."""
        xa, ua = self._inputs(x, u_ref)
        if xa is None or ua is None:
            return None
        none = self.none_rows
        N = C.shape[0]
        u = _empty(self.m)
        T = _empty((N, self.tcols))
        code = self.run_arrays(self.P, xa, ua, C, none if V is None else V, R, none if Ax is None else Ax,
                               none if Pn is None else Pn, u, T, self.WS, self.IWS)
        if E is not None and code != 5:  # rows seen through an enclosing sphere
            T[E, 3] = (T[E, 3].astype(np.int64) | FLAG_ENCLOSED).astype(float)
        return self.finish(xa, ua, u, T, code, t0)

    def finish(self, xa: np.ndarray, ua: np.ndarray, u: np.ndarray, T: np.ndarray, code: int,
               t0: float) -> tuple[np.ndarray, FilterInfo] | None:
        """``(u, info)`` from the kernel's return ``code`` and its buffers ``u``, ``T`` (N, tcols), or None (defer)."""
        if code == 4 or code == 5:
            if code == 5:  # DEFER
                return None
            solver = self.solver  # NEEDS_CALLER: the shared QP stage, with the terms the kernel wrote
            lim = None if solver.limits is None else solver.limit_data(xa)
            return solver.solve(ua.tolist(), _terms_of(T, self.m, self.d), t0, lim)
        tmpl = self.templates.get(code)
        if tmpl is None:
            tmpl = self._template(code)
        info = _new_object(_CompiledInfo)
        fields = info.__dict__  # filled in place: cheaper than assigning a new __dict__
        fields.update(tmpl)
        fields["solve_time_s"] = _clock() - t0
        fields["_T"] = T
        if self.n_limits:
            fields["_L"] = self.LR[:self.n_limits].tolist()
        return u, info


_new_object = object.__new__
_set_attr = object.__setattr__
_empty = np.empty
_ND = np.ndarray
_S8 = (8,)  # the strides of a 1-D C-ordered float64 array


_LABELS = ("optimal", "infeasible", "error", "relaxed")  # Status codes
_SOLVERS = ("none", "active_set", "closed_form")  # code >> 3 of c3bf._numba.single.filter_one


def _float_array(value: Any, size: int) -> np.ndarray | None:
    """``value`` as a contiguous float64 array of shape (size,), or None to defer to the next path."""
    if type(value) is np.ndarray:
        if value.dtype is _F64 and value.shape == (size,):
            return value if value.flags.c_contiguous else np.ascontiguousarray(value)
        return None
    if type(value) is list or type(value) is tuple:
        out = _floats(value, size)  # bools, strings and complex numbers: the strict checker decides
        return None if out is None else np.array(out)
    return None
