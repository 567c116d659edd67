"""How far the nominal model's one-period prediction is from a plant's (the model mismatch report)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from c3bf._checks import integer_at_least, positive
from c3bf.errors import C3BFInputError
from c3bf.models import make_model
from c3bf.models.base import Model
from c3bf.sim.integrate import hold
from c3bf.sim.plants.base import make_plant

__all__ = ["mismatch", "MismatchReport", "DEFAULT_PERIOD"]

#: control period of the built-in scenarios per model, s (the default of :func:`mismatch`)
DEFAULT_PERIOD = {"quadrotor": 0.01, "bicycle": 0.02, "bicycle-steer": 0.05}
_NOMINAL_STEP = 1e-3  # RK4 step of the nominal prediction, s (its own error is far below the mismatch)


@dataclass(frozen=True)
class MismatchReport:
    """Distributions of the one-period prediction error, see :func:`mismatch`.

    Attributes
    ----------
    model, plant : str
    period : float
        Control period ``T_c``, s.
    samples : int
    position, velocity : dict
        ``{"median", "p95", "max"}`` of ``|p_v^model - p_v^plant|`` (m) and
        ``|v_v^model - v_v^plant|`` (m/s) at ``t + T_c``.
    position_errors, velocity_errors : ndarray, shape (samples,)
        The raw errors.
    """

    model: str
    plant: str
    period: float
    samples: int
    position: dict
    velocity: dict
    position_errors: np.ndarray
    velocity_errors: np.ndarray

    def table(self) -> str:
        """The report as a small fixed-width table."""
        head = f"mismatch of the {self.model} model vs the {self.plant} plant, T_c = {self.period * 1e3:g} ms, " \
               f"{self.samples} samples"
        rows = [f"{'error':<16}{'median':>12}{'p95':>12}{'max':>12}"]
        for label, st, scale in (("position [mm]", self.position, 1e3), ("velocity [mm/s]", self.velocity, 1e3)):
            rows.append(f"{label:<16}" + "".join(f"{st[k] * scale:>12.4g}" for k in ("median", "p95", "max")))
        return "\n".join([head] + rows)

    def __str__(self) -> str:
        return self.table()


def _stats(e: np.ndarray) -> dict:
    return {"median": float(np.median(e)), "p95": float(np.percentile(e, 95)), "max": float(np.max(e))}


def _sample(model: Model, rng: np.random.Generator, samples: int) -> tuple[np.ndarray, np.ndarray]:
    """Random states and inputs in the range the built-in scenarios visit."""
    lo = np.where(np.isfinite(model.u_min), model.u_min, -1.0)
    hi = np.where(np.isfinite(model.u_max), model.u_max, 1.0)
    if model.name == "unicycle":
        p = model.params
        X = np.column_stack([
            rng.uniform(-1, 1, samples), rng.uniform(-1, 1, samples), rng.uniform(-np.pi, np.pi, samples),
            rng.uniform(0.0, p.v_max, samples), rng.uniform(-1.0, 1.0, samples),
        ])
        U = rng.uniform(lo, hi, (samples, model.m))
    elif model.name in ("bicycle", "bicycle-steer"):
        cols = [
            rng.uniform(-1, 1, samples), rng.uniform(-1, 1, samples), rng.uniform(-np.pi, np.pi, samples),
            rng.uniform(0.5, model.params.v_max, samples),
        ]
        if model.name == "bicycle-steer":
            cols.append(rng.uniform(-model.params.delta_max, model.params.delta_max, samples))
        X = np.column_stack(cols)
        U = rng.uniform(lo, hi, (samples, model.m))
    elif model.name == "quadrotor":
        X = np.zeros((samples, 12))
        X[:, 0:3] = rng.uniform(-1, 1, (samples, 3)) + (0.0, 0.0, 1.0)
        X[:, 3:6] = rng.uniform(-0.5, 0.5, (samples, 3))
        X[:, 6:8] = rng.uniform(-0.2, 0.2, (samples, 2))
        X[:, 8] = rng.uniform(-np.pi, np.pi, samples)
        X[:, 9:12] = rng.uniform(-0.5, 0.5, (samples, 3))
        U = model.hover_thrust * (1.0 + rng.uniform(-0.3, 0.3, (samples, 4)))
    else:
        X = 0.5 * rng.standard_normal((samples, model.n))
        U = rng.uniform(lo, hi, (samples, model.m))
    return X, U


def mismatch(model_name: str, plant: str = "mujoco", samples: int = 200, seed: int = 0, *,
             period: float | None = None, states: Any = None, inputs: Any = None, print_table: bool = True,
             model_params: dict | None = None, **plant_options: Any) -> MismatchReport:
    """One-period prediction error of the nominal model against a plant.

    For each sample state ``x`` and input ``u`` the plant is reset to ``x`` and
    steps one control period with ``u`` held; the nominal prediction is

    .. math:: \\hat x(t + T_c) = (\\Phi^{RK4}_{h, u})^{T_c / h}\\, x, \\qquad h \\approx 1\\,\\mathrm{ms},

    of ``model.plant().dynamics``; the errors are ``|p_v(\\hat x) - p_v(x_{plant})|`` and
    ``|v_v(\\hat x) - v_v(x_{plant})|`` of the reference point.

    Parameters
    ----------
    model_name : str
        Registry name of the filter model.
    plant : str
        Plant name (:func:`~c3bf.sim.plants.available_plants`).
    samples : int
        Number of random states/inputs (ignored when ``states`` is given).
    seed : int
        Seed of ``numpy.random.default_rng``.
    period : float, optional
        ``T_c``, s (default 0.05; 0.02 for the bicycle, 0.01 for the quadrotor, as in the built-in scenarios).
    states, inputs : array_like, optional
        Explicit states (S, n) and inputs (S, m) instead of random ones.
    print_table : bool
        Print :meth:`MismatchReport.table`.
    model_params : dict, optional
        Model parameter overrides.
    **plant_options
        Passed to :func:`~c3bf.sim.plants.make_plant`.

    Returns
    -------
    MismatchReport
    """
    model = make_model(model_name, **(model_params or {}))
    T = positive(DEFAULT_PERIOD.get(model_name, 0.05) if period is None else period, "mismatch period", unit="s")
    if states is None:
        S = integer_at_least(samples, 1, "mismatch samples")
        X, U = _sample(model, np.random.default_rng(seed), S)
        if inputs is not None:
            raise C3BFInputError("mismatch: give inputs together with states, not alone")
    else:
        X = model.check_states(states, "mismatch states")
        X = X.reshape(-1, model.n)
        if inputs is None:
            raise C3BFInputError("mismatch: expected inputs (S, m) with the states")
        U = np.asarray(inputs, dtype=float).reshape(-1, model.m) if np.size(inputs) else np.zeros((0, model.m))
        if U.shape[0] != X.shape[0] or not np.all(np.isfinite(U)):
            raise C3BFInputError(f"mismatch: expected {X.shape[0]} finite inputs of size {model.m}, "
                                 f"got shape {np.shape(inputs)}")
        S = X.shape[0]
        if S < 1:
            raise C3BFInputError("mismatch: expected at least one state")
    nominal_steps = max(1, int(round(T / _NOMINAL_STEP)))
    pred = hold(model.plant().dynamics, X, U, T, nominal_steps)
    pl = make_plant(plant, model, **plant_options)
    got = np.empty_like(pred)
    for i in range(S):
        pl.reset(X[i], [])
        pl.step(U[i], T)
        got[i] = pl.state()
    ep = np.linalg.norm(model.position(pred) - model.position(got), axis=-1)
    ev = np.linalg.norm(model.point_velocity(pred) - model.point_velocity(got), axis=-1)
    rep = MismatchReport(model=model_name, plant=pl.name, period=T, samples=S, position=_stats(ep),
                         velocity=_stats(ev), position_errors=ep, velocity_errors=ev)
    if print_table:
        print(rep.table())
    return rep
