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
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from c3bf.barriers.base import Barrier, LieBatch, check_radius, flag_names, make_barrier, stack_obstacles
from c3bf.errors import C3BFInputError
from c3bf.geometry import Obstacle
from c3bf.models.base import Model, as_vector
from c3bf.qp import QPResult, solve_closed_form, solve_daqp, solve_least_violation

__all__ = ["SafetyFilter", "FilterInfo"]

#: constraint residual tolerance for "satisfied"
FEAS_TOL = 1e-7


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
    lie: LieBatch | None = None

    @property
    def ok(self) -> bool:
        """Every constraint holds (status optimal)."""
        return self.status == "optimal"

    @property
    def min_h(self) -> float:
        return float(self.h.min()) if self.h.size else math.inf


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
    ) -> None:
        if not isinstance(model, Model):
            raise C3BFInputError(f"SafetyFilter: expected a c3bf Model, got {type(model).__name__}")
        self.model = model
        self.barrier = make_barrier(barrier) if isinstance(barrier, str) else barrier
        if not isinstance(self.barrier, Barrier):
            raise C3BFInputError(f"SafetyFilter: expected a Barrier or a barrier name, got {barrier!r}")
        try:
            self.gamma = float(gamma)
        except (TypeError, ValueError):
            raise C3BFInputError(f"SafetyFilter gamma: expected a number > 0, got {gamma!r}") from None
        if not (math.isfinite(self.gamma) and self.gamma > 0):
            raise C3BFInputError(f"SafetyFilter gamma: expected a finite number > 0, got {gamma!r}")
        m = model.m
        self.m = m
        self.W, self._w_diag = self._check_weights(weights, m)
        lo = model.u_min if u_min is None else _bound(u_min, m, "u_min")
        hi = model.u_max if u_max is None else _bound(u_max, m, "u_max")
        if np.any(lo > hi):
            raise C3BFInputError(f"SafetyFilter: expected u_min <= u_max, got u_min={lo.tolist()} u_max={hi.tolist()}")
        self.u_min, self.u_max = lo.copy(), hi.copy()
        self._has_box = bool(np.any(np.isfinite(lo)) or np.any(np.isfinite(hi)))
        self._lo = np.where(np.isfinite(lo), lo, -1e30) if self._has_box else None
        self._hi = np.where(np.isfinite(hi), hi, 1e30) if self._has_box else None
        self.robot_radius = model.default_radius if robot_radius is None else check_radius(robot_radius, "robot_radius")
        self.margin = check_radius(margin, "margin")
        if slack_penalty is not None:
            slack_penalty = float(slack_penalty)
            if not (math.isfinite(slack_penalty) and slack_penalty > 0):
                raise C3BFInputError(f"SafetyFilter slack_penalty: expected a number > 0 or None, got {slack_penalty}")
        self.slack_penalty = slack_penalty
        self.relative_degree = self.barrier.relative_degree(model)
        if self.relative_degree > 1:
            warnings.warn(
                f"barrier {self.barrier.name!r} has relative degree {self.relative_degree} for model "
                f"{model.name!r}: L_g h = 0, so the filter cannot act on it and reports 'infeasible' "
                "whenever L_f h + gamma h < 0 (it is not a valid CBF for this model, paper Table I)",
                stacklevel=2,
            )

    @staticmethod
    def _check_weights(weights: Any, m: int) -> tuple[np.ndarray, np.ndarray | None]:
        if weights is None:
            return np.eye(m), np.ones(m)
        W = np.asarray(weights, dtype=float)
        if W.shape == (m,):
            if not np.all(np.isfinite(W)) or np.any(W <= 0):
                raise C3BFInputError(f"SafetyFilter weights: expected {m} finite values > 0, got {W.tolist()}")
            return np.diag(W), W.copy()
        if W.shape != (m, m):
            raise C3BFInputError(f"SafetyFilter weights: expected shape ({m},) or ({m}, {m}), got {W.shape}")
        if not np.all(np.isfinite(W)) or not np.allclose(W, W.T):
            raise C3BFInputError("SafetyFilter weights: expected a finite symmetric matrix")
        if np.linalg.eigvalsh(W).min() <= 0:
            raise C3BFInputError("SafetyFilter weights: expected a positive-definite matrix")
        diag = np.diag(W).copy() if np.count_nonzero(W - np.diag(np.diag(W))) == 0 else None
        return W, diag

    # ------------------------------------------------------------------
    def constraints(self, x: np.ndarray, obstacles: Sequence[Obstacle]) -> tuple[np.ndarray, np.ndarray, LieBatch]:
        """The CBF constraints ``A u >= b`` at ``x``: ``A = L_g h``, ``b = -(L_f h + gamma h)``."""
        arr = stack_obstacles(obstacles, self.model.dim, self.robot_radius, self.margin, self.barrier)
        lie = self.barrier.lie_batch(self.model, x, arr)
        return lie.Lg_h, -(lie.Lf_h + self.gamma * lie.h), lie

    def __call__(self, x: Any, u_ref: Any, obstacles: Sequence[Obstacle] = ()) -> tuple[np.ndarray, FilterInfo]:
        """Filter ``u_ref`` at state ``x`` against ``obstacles``.

        Returns
        -------
        u : ndarray, shape (m,)
            The safe input (never NaN).
        info : FilterInfo
        """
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
            res = solve_least_violation(self.W, u_ref, A, b, self._lo, self._hi)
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


def _bound(value: Any, m: int, what: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise C3BFInputError(f"SafetyFilter {what}: expected {m} numbers, got {value!r}") from None
    if arr.shape == ():
        arr = np.full(m, float(arr))
    if arr.shape != (m,):
        raise C3BFInputError(f"SafetyFilter {what}: expected shape ({m},), got {arr.shape}")
    if np.any(np.isnan(arr)):
        raise C3BFInputError(f"SafetyFilter {what}: expected numbers (inf allowed), got NaN in {arr.tolist()}")
    return arr
