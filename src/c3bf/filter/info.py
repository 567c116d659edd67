"""What a filter call reports: :class:`FilterInfo` and the status codes :class:`Status`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

import numpy as np

from c3bf.barriers.base import LieBatch, flag_names

__all__ = ["FilterInfo", "Status", "FEAS_TOL"]

#: constraint residual tolerance for "satisfied": ``residual_j >= -FEAS_TOL (1 + |b_j|)``
FEAS_TOL = 1e-7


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


@dataclass(frozen=True)
class FilterInfo:
    """Diagnostics of one filter call.

    Attributes
    ----------
    status : str
        ``"optimal"`` (every constraint and bound holds), ``"relaxed"`` (slack
        was needed), ``"infeasible"`` (fallback used) or ``"error"``.
    h, Lf_h : ndarray, shape (N,)
    Lg_h : ndarray, shape (N, m)
    residual : ndarray, shape (N,)
        ``Lf_h + Lg_h u + gamma h`` at the returned ``u`` (>= 0 when satisfied).
    active : ndarray of bool, shape (N,)
        Constraints holding with equality at ``u``.
    slack : ndarray, shape (N,)
        Violation left (slack used, or the fallback's violation); zeros when optimal.
    flags : tuple of tuple of str
        Per-obstacle flags: ``low_speed``, ``inside``, ``boundary_band``, ``no_input``.
    modified : bool
        ``u`` differs from ``u_ref``.
    solver : str
        ``"none"`` (no obstacle), ``"closed_form"`` or ``"daqp"``.
    solve_time_s : float
        Wall time of the whole call, s.
    lie : LieBatch or None
        The raw barrier data (relative position/velocity, radii, gradients).
    """

    status: str
    h: np.ndarray
    Lf_h: np.ndarray
    Lg_h: np.ndarray
    residual: np.ndarray
    active: np.ndarray
    slack: np.ndarray
    flags: tuple[tuple[str, ...], ...]
    modified: bool
    solver: str
    solve_time_s: float
    lie: LieBatch | None = field(default_factory=lambda: None)

    @property
    def ok(self) -> bool:
        """Every constraint holds (status optimal)."""
        return self.status == "optimal"

    @property
    def min_h(self) -> float:
        """Smallest barrier value, ``inf`` without obstacles."""
        d = self.__dict__
        if "h" not in d and "_lazy" in d:
            rows = d["_lazy"][0]
            return min([row[0] for row in rows]) if rows else math.inf
        return float(self.h.min()) if self.h.size else math.inf

    def __getattr__(self, name: str) -> Any:
        # Only reached for fields the fast path left to be built on first access.
        d = self.__dict__
        if name.startswith("_") or "_lazy" not in d or name not in _LAZY_FIELDS:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        value = _LAZY_FIELDS[name](self, d["_lazy"])
        object.__setattr__(self, name, value)
        return value


def _lazy_lie(info: FilterInfo, z: tuple) -> LieBatch:
    rows, _res, m, d = z
    k = len(rows)
    return LieBatch(
        info.h,
        info.Lf_h,
        info.Lg_h,
        np.array([row[3] for row in rows], dtype=np.int64),
        np.array([row[4] for row in rows], dtype=float).reshape(k, d),
        np.array([row[5] for row in rows], dtype=float).reshape(k, d),
        np.array([row[6] for row in rows], dtype=float).reshape(k, d),
        np.array([row[7] for row in rows], dtype=float).reshape(k, d),
        np.array([row[8] for row in rows], dtype=float),
    )


def _lazy_active(info: FilterInfo, z: tuple) -> np.ndarray:
    b = np.array([row[9] for row in z[0]], dtype=float)
    return np.abs(info.residual) <= 1e-6 * (1.0 + np.abs(b))


# lazy FilterInfo fields of the fast path: name -> builder(info, data); data = (rows, residual, m, d),
# rows[j] = (h, Lf_h, Lg_h, flags, dh_dp, dh_dv, p, v, r, b) for obstacle j
_LAZY_FIELDS = {
    "h": lambda info, z: np.array([row[0] for row in z[0]], dtype=float),
    "Lf_h": lambda info, z: np.array([row[1] for row in z[0]], dtype=float),
    "Lg_h": lambda info, z: np.array([row[2] for row in z[0]], dtype=float).reshape(len(z[0]), z[2]),
    "residual": lambda info, z: np.array(z[1], dtype=float),
    "slack": lambda info, z: np.maximum(-info.residual, 0.0),
    "active": _lazy_active,
    "flags": lambda info, z: tuple(flag_names(row[3]) for row in z[0]),
    "lie": _lazy_lie,
}


