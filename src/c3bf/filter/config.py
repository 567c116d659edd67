"""The validated options of a CBF-QP safety filter, shared by the single and the batched filter.

:class:`FilterConfig` holds everything that defines the QP of paper eq. (10)

.. math::

    u^* = \\arg\\min_u\\ (u - u_{ref})^T W (u - u_{ref})
    \\quad\\text{s.t.}\\quad L_f h_j + L_g h_j\\, u + \\gamma h_j \\ge 0,
    \\quad u_{min} \\le u \\le u_{max},

apart from the state and the obstacles: the model, the barrier, ``gamma``,
``W``, the bounds, the radii (m) and the infeasible-step options.  It is built
once per filter by :meth:`FilterConfig.from_args`, which does all the
validation; :class:`~c3bf.filter.SafetyFilter` and
:class:`~c3bf.batch.BatchSafetyFilter` both build one from the same keyword
options.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from c3bf._checks import fail, non_negative_length, number, positive, real_array
from c3bf.barriers.base import Barrier, make_barrier
from c3bf.errors import C3BFInputError
from c3bf.filter.tie_break import TieBreak, make_tie_break
from c3bf.models.base import Model
from c3bf.qp import INF, solve_least_violation, solve_least_violation_auto

__all__ = ["FilterConfig", "FALLBACKS", "DEFAULT_FALLBACK", "sampled_margin", "SAMPLED_MARGIN_FACTOR"]

#: ``kappa`` of :func:`sampled_margin`: the margin is ``kappa`` times the one-hold deviation bound
SAMPLED_MARGIN_FACTOR = 2.0


def sampled_margin(model: Model, period: float, u_min: Any = None, u_max: Any = None,
                   limits: dict[str, float] | None = None) -> float:
    """The sampled-data margin ``delta = kappa (w T + a T^2 / 2)`` for a zero-order hold of period ``T``.

    A cone barrier with ``h >= 0`` at a control instant ``t_k`` says that the straight relative motion
    ``p_k + v_k s`` (``s >= 0``) never enters the inflated circle of radius ``r'``.  Over the hold the
    true relative position (obstacles at constant velocity) is
    ``p(t_k + s) = p_k + v_k s - int_0^s (dp_v/dt - v_v) - int_0^s int_0^sigma dv_v/dt``, so with the
    model's bounds ``w >= |dp_v/dt - v_v|``, ``a >= |dv_v/dt|`` (:meth:`~c3bf.models.base.Model.hold_bounds`,
    from the input box and the speeds the limits allow)

    .. math:: |p(t_k + s)| \\ge r' - (w s + a s^2 / 2) \\ge r' - (w T + a T^2 / 2), \\quad 0 \\le s \\le T.

    Inflating every radius by ``delta >= w T + a T^2 / 2`` therefore keeps the true shapes apart over
    every hold that starts with ``h >= 0``; the factor ``kappa`` = :data:`SAMPLED_MARGIN_FACTOR` leaves
    the same amount again for the part the continuous-time argument does not cover: ``h`` itself can
    dip (micrometres) below zero between two instants, and another robot seen as an obstacle
    accelerates too (docs/validity.md, "Sampled-data safety").

    Parameters
    ----------
    model : Model
    period : float
        Control period ``T`` of the zero-order hold, s (> 0).
    u_min, u_max : array_like, optional
        The input box (default: the model's).
    limits : dict, optional
        The limit values bounding the speeds (default: the model's :meth:`limit_defaults`).

    Returns
    -------
    float
        ``delta`` in m (``inf`` when the model cannot bound its motion, e.g. an unbounded input).
    """
    T = positive(period, "sampled_margin period", unit="s")
    w, a = model.hold_bounds(u_min, u_max, limits if limits else None)
    return float(SAMPLED_MARGIN_FACTOR * (w * T + 0.5 * a * T * T))

#: the least-violation fallbacks selectable with ``fallback=...``: name -> solver
#: (``"exact"``: compiled when numba is installed, else the numpy two-stage method)
FALLBACKS: dict[str, Callable[..., Any]] = {
    "penalty": solve_least_violation,
    "exact": solve_least_violation_auto,
}
#: the fallback used when none is given
DEFAULT_FALLBACK = "exact"


@dataclass(frozen=True, eq=False)
class FilterConfig:
    """Validated options of a safety filter (build it with :meth:`from_args`).

    Attributes
    ----------
    model : Model
    barrier : Barrier
    gamma : float
        Gain of ``kappa(h) = gamma h``, 1/s.
    W : ndarray, shape (m, m)
        Symmetric positive-definite tracking weight.
    w_diag : ndarray, shape (m,), or None
        The diagonal of ``W`` when ``W`` is diagonal (closed form allowed), else None.
    u_min, u_max : ndarray, shape (m,)
        Input bounds as given (``+-inf`` entries: no bound).
    lo, hi : ndarray, shape (m,), or None
        The bounds as the QP solvers take them (``+-inf`` replaced by ``+-INF``),
        or None when no bound is finite.
    robot_radius : float
        Vehicle enclosing radius ``w/2``, m.
    margin : float
        Margin added to every enclosing radius, m: the ``margin`` option plus the
        sampled-data margin (:attr:`sampled_margin`).
    slack_penalty : float or None
        ``rho`` of the relaxed QP; None: hard constraints.
    fallback : str
        Name of the least-violation fallback (a key of :data:`FALLBACKS`).
    relative_degree : int
        Relative degree of the barrier for the model (1 or 2).
    limits : dict of str to float, or None
        The model's speed/state limit values (:meth:`~c3bf.models.base.Model.limit_values`)
        whose CBF rows the filter adds to the QP as hard constraints; None: no limits.
    sample_period : float or None
        Control period ``T`` of the zero-order hold the sampled-data margin is derived for, s;
        None: no sampled-data margin (the paper's continuous-time setting).
    sampled_margin : float
        The sampled-data margin :func:`sampled_margin` for ``sample_period``, m (0 without one);
        :attr:`margin` includes it.
    user_margin : float
        The ``margin`` option as given, m (:attr:`margin` minus the sampled-data margin).
    tie_break : TieBreak or None
        The tie-breaker for symmetric deadlocks (:mod:`c3bf.filter.tie_break`), single filter only; None: off.
    """

    model: Model
    barrier: Barrier
    gamma: float
    W: np.ndarray
    w_diag: np.ndarray | None
    u_min: np.ndarray
    u_max: np.ndarray
    lo: np.ndarray | None
    hi: np.ndarray | None
    robot_radius: float
    margin: float
    slack_penalty: float | None
    fallback: str
    relative_degree: int
    limits: dict[str, float] | None = None
    sample_period: float | None = None
    sampled_margin: float = 0.0
    user_margin: float | None = None
    tie_break: TieBreak | None = None

    @property
    def m(self) -> int:
        """Input dimension."""
        return self.model.m

    @property
    def least_violation(self) -> Callable[..., Any]:
        """The least-violation solver selected by :attr:`fallback` (NumPy arrays in, QPResult out)."""
        return FALLBACKS[self.fallback]

    def options(self) -> dict[str, Any]:
        """The keyword options that rebuild this config with :meth:`from_args`."""
        return dict(
            model=self.model, barrier=self.barrier, gamma=self.gamma,
            weights=self.W if self.w_diag is None else self.w_diag, u_min=self.u_min, u_max=self.u_max,
            robot_radius=self.robot_radius, margin=self.margin if self.user_margin is None else self.user_margin,
            slack_penalty=self.slack_penalty, fallback=self.fallback,
            limits=False if self.limits is None else dict(self.limits), sample_period=self.sample_period,
            tie_break=False if self.tie_break is None else self.tie_break.options(),
        )

    def replace(self, owner: str = "SafetyFilter", **changes: Any) -> "FilterConfig":
        """A new config with some options changed (keyword names of :meth:`from_args`), validated again."""
        unknown = sorted(set(changes) - set(self.options()))
        if unknown:
            raise TypeError(f"{owner}: unknown option(s) {unknown}; expected some of {sorted(self.options())}")
        return FilterConfig.from_args(**{**self.options(), **changes}, owner=owner, warn=False)

    @classmethod
    def from_args(
        cls,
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
        *,
        owner: str = "SafetyFilter",
        warn: bool = True,
    ) -> "FilterConfig":
        """Validate the filter options and build the config.

        Parameters
        ----------
        model, barrier, gamma, weights, u_min, u_max, robot_radius, margin, slack_penalty, fallback, \
limits, sample_period, tie_break
            The options of :class:`~c3bf.filter.SafetyFilter`, documented there (the default of
            ``fallback`` is :data:`DEFAULT_FALLBACK`).
        owner : str
            Name used in error messages (the class being built).
        warn : bool
            Warn when the barrier has relative degree > 1 for the model.

        Raises
        ------
        C3BFInputError
            Naming the option, what was expected and what arrived.
        """
        if not isinstance(model, Model):
            raise C3BFInputError(f"{owner}: expected a c3bf Model, got {type(model).__name__}")
        bar = make_barrier(barrier) if isinstance(barrier, str) else barrier
        if not isinstance(bar, Barrier):
            raise C3BFInputError(f"{owner}: expected a Barrier or a barrier name, got {barrier!r}")
        if model.dim not in bar.workspace_dims:
            raise C3BFInputError(
                f"{owner}: barrier {bar.name!r} expected a model with a "
                f"{' or '.join(f'{d}D' for d in bar.workspace_dims)} workspace, got {model.name!r} ({model.dim}D)"
                + ("; it projects cylinders along their axis, which planar scenes do not have: use 'c3bf'"
                   if "cylinder" in bar.project_kinds else "")
            )
        g = positive(gamma, f"{owner} gamma", unit="1/s")
        m = model.m
        W, w_diag = _weights(weights, m, owner)
        lo = np.array(model.u_min, dtype=float) if u_min is None else _bound(u_min, m, "u_min", owner)
        hi = np.array(model.u_max, dtype=float) if u_max is None else _bound(u_max, m, "u_max", owner)
        if np.any(lo > hi):
            raise C3BFInputError(f"{owner}: expected u_min <= u_max, got u_min={lo.tolist()} u_max={hi.tolist()}")
        has_box = bool(np.any(np.isfinite(lo)) or np.any(np.isfinite(hi)))
        rr = model.default_radius if robot_radius is None else non_negative_length(robot_radius, f"{owner} robot_radius")
        mg = non_negative_length(margin, f"{owner} margin")
        if slack_penalty is not None:
            rho = number(slack_penalty, f"{owner} slack_penalty", expected="a number > 0 or None")
            if rho <= 0:
                raise fail(f"{owner} slack_penalty", "a number > 0 or None", slack_penalty)
            slack_penalty = rho
        fallback = DEFAULT_FALLBACK if fallback is None else fallback
        if not isinstance(fallback, str) or fallback not in FALLBACKS:
            raise fail(f"{owner} fallback", f"one of {sorted(FALLBACKS)}", fallback)
        if limits is True or limits is None:
            limit_values = model.limit_values() or None
        elif limits is False:
            limit_values = None
        elif isinstance(limits, dict):
            limit_values = model.limit_values(limits) or None
        else:
            raise fail(f"{owner} limits", "True, False or a dict of limit values", limits)
        if sample_period is None:
            period, delta = None, 0.0
        else:
            period = positive(sample_period, f"{owner} sample_period", unit="s")
            delta = sampled_margin(model, period, lo, hi, limit_values)
            if not math.isfinite(delta):
                raise C3BFInputError(
                    f"{owner} sample_period: the {model.name} model cannot bound its motion over a hold with "
                    f"these input bounds (u_min={lo.tolist()}, u_max={hi.tolist()}): expected finite input "
                    "bounds, or sample_period=None"
                )
        tie = make_tie_break(tie_break, model, owner)
        degree = bar.relative_degree(model)
        if warn and degree > 1:
            warnings.warn(
                f"barrier {bar.name!r} has relative degree {degree} for model {model.name!r}: L_g h = 0, so the "
                "filter cannot act on it and reports 'infeasible' whenever L_f h + gamma h < 0 (it is not a "
                "valid CBF for this model, paper Table I)",
                stacklevel=3,
            )
        return cls(
            model=model,
            barrier=bar,
            gamma=g,
            W=W,
            w_diag=w_diag,
            u_min=lo,
            u_max=hi,
            lo=np.where(np.isfinite(lo), lo, -INF) if has_box else None,
            hi=np.where(np.isfinite(hi), hi, INF) if has_box else None,
            robot_radius=float(rr),
            margin=mg + delta,
            slack_penalty=slack_penalty,
            fallback=fallback,
            relative_degree=degree,
            limits=limit_values,
            sample_period=period,
            sampled_margin=delta,
            user_margin=mg,
            tie_break=tie,
        )


def _weights(weights: Any, m: int, owner: str) -> tuple[np.ndarray, np.ndarray | None]:
    """``W`` and its diagonal (None unless ``W`` is diagonal) from (m,) or (m, m) weights."""
    if weights is None:
        return np.eye(m), np.ones(m)
    W = real_array(weights, f"{owner} weights", expected=f"{m} numbers or an ({m}, {m}) matrix")
    if W.shape == (m,):
        if not np.all(np.isfinite(W)) or np.any(W <= 0):
            raise C3BFInputError(f"{owner} weights: expected {m} finite values > 0, got {W.tolist()}")
        return np.diag(W), W.copy()
    if W.shape != (m, m):
        raise C3BFInputError(f"{owner} weights: expected shape ({m},) or ({m}, {m}), got {W.shape}")
    if not np.all(np.isfinite(W)) or not np.allclose(W, W.T):
        raise C3BFInputError(f"{owner} weights: expected a finite symmetric matrix, got {W.tolist()}")
    if np.linalg.eigvalsh(W).min() <= 0:
        raise C3BFInputError(f"{owner} weights: expected a positive-definite matrix, got {W.tolist()}")
    W = W.copy()
    diag = np.diag(W).copy() if np.count_nonzero(W - np.diag(np.diag(W))) == 0 else None
    return W, diag


def _bound(value: Any, m: int, what: str, owner: str) -> np.ndarray:
    """An input bound: ``m`` numbers (a scalar broadcasts), ``+-inf`` allowed, no NaN."""
    arr = np.array(real_array(value, f"{owner} {what}", expected=f"{m} numbers (inf allowed)"))
    if arr.shape == ():
        arr = np.full(m, float(arr))
    if arr.shape != (m,):
        raise C3BFInputError(f"{owner} {what}: expected shape ({m},), got {arr.shape}")
    if np.any(np.isnan(arr)):
        raise C3BFInputError(f"{owner} {what}: expected numbers (inf allowed), got NaN in {arr.tolist()}")
    return arr
