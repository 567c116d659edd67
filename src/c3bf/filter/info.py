"""What a filter call reports: :class:`FilterInfo` and the status codes :class:`Status`."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from functools import cached_property
from typing import NamedTuple, Sequence

import numpy as np

from c3bf.barriers.base import LieBatch, flag_names

__all__ = ["FilterInfo", "ObstacleTerms", "Status", "FEAS_TOL", "ACTIVE_TOL"]

#: constraint residual tolerance for "satisfied": ``residual_j >= -FEAS_TOL (1 + |b_j|)``
FEAS_TOL = 1e-7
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
        ``"optimal"`` (every constraint and bound holds), ``"relaxed"`` (slack
        was needed), ``"infeasible"`` (fallback used) or ``"error"``
        (the labels of :class:`Status`).
    modified : bool
        ``u`` differs from ``u_ref``.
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
    h, Lf_h : ndarray, shape (N,)
    Lg_h : ndarray, shape (N, m)
    residual : ndarray, shape (N,)
        ``Lf_h + Lg_h u + gamma h`` at the returned ``u`` (>= 0 when satisfied).
    active : ndarray of bool, shape (N,)
        Constraints holding with equality at ``u`` (``|residual| <= ACTIVE_TOL (1 + |b|)``).
    slack : ndarray, shape (N,)
        ``max(0, -residual)``: violation left (slack used, or the fallback's violation).
    flags : tuple of tuple of str
        Per-obstacle flag names: ``low_speed``, ``inside``, ``boundary_band``, ``no_input``.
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

    @cached_property
    def h(self) -> np.ndarray:
        return np.array([t.h for t in self.terms], dtype=float).reshape(len(self.terms))

    @cached_property
    def Lf_h(self) -> np.ndarray:
        return np.array([t.Lf_h for t in self.terms], dtype=float).reshape(len(self.terms))

    @cached_property
    def Lg_h(self) -> np.ndarray:
        return np.array([t.Lg_h for t in self.terms], dtype=float).reshape(len(self.terms), self.m)

    @cached_property
    def b(self) -> np.ndarray:
        """``-(L_f h + gamma h)`` per obstacle (the constraints are ``L_g h u >= b``)."""
        return np.array([t.b for t in self.terms], dtype=float).reshape(len(self.terms))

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
        terms = self.terms
        k, d = len(terms), self.d

        def vectors(values: list) -> np.ndarray:
            return np.array(values, dtype=float).reshape(k, d)

        return LieBatch(
            self.h,
            self.Lf_h,
            self.Lg_h,
            np.array([t.flags for t in terms], dtype=np.int64).reshape(k),
            vectors([t.dh_dp for t in terms]),
            vectors([t.dh_dv for t in terms]),
            vectors([t.p for t in terms]),
            vectors([t.v for t in terms]),
            np.array([t.r for t in terms], dtype=float).reshape(k),
        )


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
