"""What a filter call reports: :class:`FilterInfo` and the status codes :class:`Status`."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from functools import cached_property
from typing import NamedTuple, Sequence

import numpy as np

from c3bf.barriers.base import LieBatch, flag_names

__all__ = [
    "FilterInfo", "ObstacleTerms", "Status", "FEAS_TOL", "ACTIVE_TOL", "LG_NOISE_REL", "MODIFIED_TOL",
    "MAGNITUDE_MAX", "feasibility_tolerance", "prepare_terms", "finish_step", "denoise_rows", "verify_rows",
    "modified_rows",
]

#: constraint residual tolerance for "satisfied", relative to the row's scale:
#: ``residual_j >= -FEAS_TOL (1 + |b_j| + sum_i |L_g h_ji u_i|)`` (:func:`feasibility_tolerance`)
FEAS_TOL = 1e-7
#: an entry of ``L_g h_j`` with ``|L_g h_ji| <= LG_NOISE_REL max_k |L_g h_jk|`` is rounding noise: that input
#: direction is treated as absent (the entry is set to 0 before the QP, so no solver can lean on it)
LG_NOISE_REL = 1e-12
#: ``u`` is "modified" when some ``|u_i - u_ref_i| > MODIFIED_TOL (1 + |u_ref_i|)``; within it the filter
#: returns ``clip(u_ref)`` itself (a one-ulp move of the solver is no intervention)
MODIFIED_TOL = 1e-9
#: relative position, velocity or radius beyond this magnitude (m, m/s) overflows the barrier's squares:
#: the step is refused with status ``"error"`` (``clip(u_ref)``, never ``"optimal"``)
MAGNITUDE_MAX = 1e150
#: a constraint is active when ``|residual_j| <= ACTIVE_TOL (1 + |b_j|)``
ACTIVE_TOL = 1e-6


class Status(IntEnum):
    """Outcome of one filter step; the integer values are the codes compiled kernels use.

    ``str(s)`` and ``s.label`` give the name :attr:`FilterInfo.status` carries.
    """

    OPTIMAL = 0
    INFEASIBLE = 1
    ERROR = 2
    RELAXED = 3

    @property
    def label(self) -> str:
        """``"optimal"``, ``"infeasible"``, ``"error"`` or ``"relaxed"``."""
        return self.name.lower()

    def __str__(self) -> str:
        return self.name.lower()


class ObstacleTerms(NamedTuple):
    """The terms of one obstacle's constraint ``L_g h u >= b`` at one state.

    Attributes
    ----------
    h : float
        Barrier value.
    Lf_h : float
        ``L_f h`` (with the obstacle's motion).
    Lg_h : tuple of float, length m
        ``L_g h``.
    b : float
        ``-(L_f h + gamma h)``: the constraint is ``L_g h u >= b``.
    flags : int
        Flag bits (:data:`~c3bf.barriers.base.FLAG_LOW_SPEED` ...).
    dh_dp, dh_dv : tuple of float, length d
        Partial derivatives of ``h`` (after projection for projected obstacles).
    p, v : tuple of float, length d
        Relative position ``c - p_v`` and velocity ``c_dot - v_v`` (before projection), m and m/s.
    r : float
        Enclosing radius used, m.
    """

    h: float
    Lf_h: float
    Lg_h: Sequence[float]
    b: float
    flags: int
    dh_dp: Sequence[float]
    dh_dv: Sequence[float]
    p: Sequence[float]
    v: Sequence[float]
    r: float


def _stacked(terms: Sequence[ObstacleTerms], name: str, width: int | None = None,
             dtype: type = float) -> np.ndarray:
    """Field ``name`` of every obstacle's terms as one array: shape (N,), or (N, ``width``) for a vector field."""
    shape = (len(terms),) if width is None else (len(terms), width)
    return np.array([getattr(t, name) for t in terms], dtype=dtype).reshape(shape)


def _terms_array(name: str, doc: str, width: str | None = None) -> cached_property:
    """A :class:`FilterInfo` array read from its terms when first read, then cached (``width``: the
    attribute, ``"m"`` or ``"d"``, giving a vector field's length)."""

    def get(self: "FilterInfo") -> np.ndarray:
        return _stacked(self.terms, name, None if width is None else getattr(self, width))

    get.__doc__ = doc
    return cached_property(get)


@dataclass(frozen=True)
class FilterInfo:
    """Diagnostics of one filter call.

    Built from the per-obstacle :class:`ObstacleTerms` and the constraint
    residuals; the array fields (``h``, ``Lf_h``, ``Lg_h``, ``residual``,
    ``active``, ``slack``, ``flags``, ``lie``) are computed from them when
    first read and then cached.

    Attributes
    ----------
    status : str
        ``"optimal"`` (every constraint and bound holds, verified after the
        solve by :func:`finish_step`), ``"relaxed"`` (slack was needed),
        ``"infeasible"`` (fallback used) or ``"error"`` (refused: non-finite
        or overflowing terms; or a solver failure) (the labels of :class:`Status`;
        docs/reliability.md, "What a status promises").
    modified : bool
        ``u`` differs from ``u_ref`` (a move within :data:`MODIFIED_TOL` of
        ``clip(u_ref)`` is undone first, so this marks real interventions).
    solver : str
        ``"none"`` (no obstacle), ``"closed_form"``, ``"active_set"`` (the compiled
        QP, numba installed) or ``"daqp"``.
    solve_time_s : float
        Wall time of the whole call, s.
    terms : tuple of ObstacleTerms
        One per obstacle, in the order given.
    constraint_residuals : tuple of float
        ``L_g h_j u - b_j`` at the returned ``u``, per obstacle.
    m, d : int
        Input and workspace dimension (shapes of the empty arrays).
    limits_active : tuple of str
        Names of the model's limit rows (:meth:`~c3bf.models.base.Model.limit_rows`) holding with
        equality or violated at ``u`` (empty when the filter has no limits or none binds).
    tie_break : bool
        The reference was rotated by the tie-breaker before this solve (:mod:`c3bf.filter.tie_break`).
    h, Lf_h : ndarray, shape (N,)
    Lg_h : ndarray, shape (N, m)
    residual : ndarray, shape (N,)
        ``Lf_h + Lg_h u + gamma h`` at the returned ``u`` (>= 0 when satisfied).
    active : ndarray of bool, shape (N,)
        Constraints holding with equality at ``u`` (``|residual| <= ACTIVE_TOL (1 + |b|)``).
    slack : ndarray, shape (N,)
        ``max(0, -residual)``: violation left (slack used, or the fallback's violation).
    flags : tuple of tuple of str
        Per-obstacle flag names: ``low_speed``, ``inside``, ``boundary_band``, ``no_input``,
        ``enclosed`` (:meth:`~c3bf.barriers.base.Barrier.encloses`).
    lie : LieBatch
        The raw barrier data (relative position/velocity, radii, gradients).
    """

    status: str
    modified: bool
    solver: str
    solve_time_s: float
    terms: tuple[ObstacleTerms, ...] = ()
    constraint_residuals: tuple[float, ...] = ()
    m: int = 0
    d: int = 0
    limits_active: tuple[str, ...] = ()
    tie_break: bool = False

    @property
    def ok(self) -> bool:
        """Every constraint holds (status optimal)."""
        return self.status == "optimal"

    @property
    def code(self) -> Status:
        """:attr:`status` as a :class:`Status`."""
        return Status[self.status.upper()]

    @property
    def min_h(self) -> float:
        """Smallest barrier value, ``inf`` without obstacles."""
        terms = self.terms
        return min([t.h for t in terms]) if terms else math.inf

    h = _terms_array("h", "Barrier value per obstacle, shape (N,).")
    Lf_h = _terms_array("Lf_h", "``L_f h`` per obstacle, shape (N,).")
    Lg_h = _terms_array("Lg_h", "``L_g h`` per obstacle, shape (N, m).", width="m")
    b = _terms_array("b", "``-(L_f h + gamma h)`` per obstacle (the constraints are ``L_g h u >= b``), shape (N,).")

    @cached_property
    def residual(self) -> np.ndarray:
        return np.array(self.constraint_residuals, dtype=float).reshape(len(self.terms))

    @cached_property
    def slack(self) -> np.ndarray:
        return np.maximum(-self.residual, 0.0)

    @cached_property
    def active(self) -> np.ndarray:
        return np.abs(self.residual) <= ACTIVE_TOL * (1.0 + np.abs(self.b))

    @cached_property
    def flags(self) -> tuple[tuple[str, ...], ...]:
        return tuple(flag_names(t.flags) for t in self.terms)

    @cached_property
    def lie(self) -> LieBatch:
        return LieBatch(
            self.h,
            self.Lf_h,
            self.Lg_h,
            _stacked(self.terms, "flags", dtype=np.int64),
            *(_stacked(self.terms, name, self.d) for name in ("dh_dp", "dh_dv", "p", "v")),
            _stacked(self.terms, "r"),
        )


def feasibility_tolerance(lg: Sequence[float], b: float, u: Sequence[float]) -> float:
    """``FEAS_TOL (1 + |b_j| + sum_i |L_g h_ji u_i|)``: the residual a satisfied row may show (rounding)."""
    return FEAS_TOL * (1.0 + abs(b) + sum([abs(a * e) for a, e in zip(lg, u)]))


def prepare_terms(terms: tuple) -> tuple[tuple, bool]:
    """The terms the QP sees, and whether they are usable: ``(terms', ok)``.

    Per obstacle: an entry of ``L_g h_j`` below ``LG_NOISE_REL max_k |L_g h_jk|`` is set to 0 (rounding
    noise carries no constraint); ``ok`` is False when some ``h_j``, ``L_f h_j``, ``L_g h_j`` or ``b_j`` is
    not finite or some ``|p_j|``, ``|v_j|``, ``r_j`` exceeds :data:`MAGNITUDE_MAX` (overflowing squares:
    the step is refused).  Returns ``terms`` itself when nothing changes.
    """
    out = None
    ok = True
    for j, t in enumerate(terms):
        lg = t.Lg_h
        g = max(map(abs, lg)) if lg else 0.0
        if not (t.h + t.Lf_h + t.b + g) * 0.0 == 0.0 or not sum(lg) * 0.0 == 0.0:
            ok = False
        elif abs(t.r) > MAGNITUDE_MAX or max(map(abs, t.p)) > MAGNITUDE_MAX or max(map(abs, t.v)) > MAGNITUDE_MAX:
            ok = False
        thr = LG_NOISE_REL * g
        if any([0.0 < abs(a) <= thr for a in lg]):
            if out is None:
                out = list(terms)
            out[j] = t._replace(Lg_h=tuple([a if abs(a) > thr else 0.0 for a in lg]))
    return (terms if out is None else tuple(out)), ok


def within_modified_tol(u: Sequence[float], uc: Sequence[float]) -> bool:
    """Whether ``u`` is within ``MODIFIED_TOL`` of ``uc = clip(u_ref)``, entry by entry,
    ``|u_i - uc_i| <= MODIFIED_TOL (1 + |uc_i|)``: such a move is no intervention (:func:`finish_step`)."""
    return all([abs(a - e) <= MODIFIED_TOL * (1.0 + abs(e)) for a, e in zip(u, uc)])


def finish_step(
    ur: list, u: list, status: str, terms: tuple, umin: list, umax: list, relaxed: bool
) -> tuple[list, str, tuple, bool]:
    """The final-status step of every filter path: ``(u, status, residuals, modified)``.

    * a non-finite ``u`` becomes ``clip(u_ref)``, status ``"error"``;
    * ``u`` within ``MODIFIED_TOL`` of ``clip(u_ref)`` (and ``clip(u_ref)`` meets the constraints when
      ``u`` did) is replaced by ``clip(u_ref)``: ``modified`` is False exactly when ``u == u_ref``;
    * residuals ``r_j = L_g h_j u - b_j``; an ``"optimal"`` answer is kept only if every
      ``r_j >= -tol_j`` (:func:`feasibility_tolerance`; a NaN residual fails) and ``u`` is inside the box,
      else it becomes ``"relaxed"`` (``relaxed``: the slack QP was used) or ``"infeasible"``.
    """
    if not sum(u) * 0.0 == 0.0:  # never hand NaN to an actuator
        u = [min(max(a, lo), hi) for a, lo, hi in zip(ur, umin, umax)]
        status = "error"
    uc = [min(max(a, lo), hi) for a, lo, hi in zip(ur, umin, umax)]
    near = u != uc and within_modified_tol(u, uc)
    if near and all([sum([a * e for a, e in zip(t.Lg_h, uc)]) - t.b >= -feasibility_tolerance(t.Lg_h, t.b, uc)
                     for t in terms]):
        u = uc
    residuals = tuple([sum([a * e for a, e in zip(t.Lg_h, u)]) - t.b for t in terms])
    if status == "optimal":
        inside = all([lo <= a <= hi for a, lo, hi in zip(u, umin, umax)])  # also without any obstacle
        if not inside or not all([rj >= -feasibility_tolerance(t.Lg_h, t.b, u) for rj, t in zip(residuals, terms)]):
            status = "relaxed" if relaxed else "infeasible"
    return u, status, residuals, u != ur


def denoise_rows(Lg: np.ndarray) -> np.ndarray:
    """:func:`prepare_terms`' noise rule over batch axes: ``Lg`` (..., N, m) with noise entries set to 0."""
    g = np.max(np.abs(Lg), axis=-1, keepdims=True) if Lg.shape[-1] else np.zeros(Lg.shape[:-1] + (1,))
    with np.errstate(invalid="ignore"):
        return np.where(np.abs(Lg) <= LG_NOISE_REL * g, 0.0, Lg)


def verify_rows(Lg: np.ndarray, b: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`finish_step`'s check over batch axes: ``(residual (..., N), holds (..., N))``.

    ``Lg`` (..., N, m), ``b`` (..., N) (``-inf`` marks an absent row: residual 0, holds), ``u`` (..., m).
    """
    with np.errstate(invalid="ignore", over="ignore"):
        prod = Lg * u[..., None, :]
        residual = prod.sum(axis=-1) - b
        tol = FEAS_TOL * (1.0 + np.abs(b) + np.abs(prod).sum(axis=-1))
        absent = np.isneginf(b)
        residual = np.where(absent, 0.0, residual)
        holds = absent | (residual >= -tol)
    return residual, holds


def modified_rows(u: np.ndarray, u_ref: np.ndarray) -> np.ndarray:
    """``|u - u_ref| > MODIFIED_TOL (1 + |u_ref|)`` in some entry, over batch axes (..., m) -> (...)."""
    return np.any(np.abs(u - u_ref) > MODIFIED_TOL * (1.0 + np.abs(u_ref)), axis=-1)


def new_info(
    status: str, modified: bool, solver: str, solve_time_s: float, terms: tuple, residuals: tuple, m: int, d: int,
    limits_active: tuple = (),
) -> FilterInfo:
    """``FilterInfo(status, modified, solver, solve_time_s, terms, residuals, m, d)`` without the
    per-field cost of a frozen dataclass's ``__init__`` (the filter builds one per call)."""
    info = object.__new__(FilterInfo)
    object.__setattr__(info, "__dict__", {
        "status": status,
        "modified": modified,
        "solver": solver,
        "solve_time_s": solve_time_s,
        "terms": terms,
        "constraint_residuals": residuals,
        "m": m,
        "d": d,
        "limits_active": limits_active,
    })
    return info
