"""Time integration of the plant: the classical RK4 step and the zero-order hold of the input.

Both work over leading batch axes: ``x`` (..., n) and ``u`` (..., m) are passed
unchanged to ``dynamics(x, u) -> x_dot`` (..., n), so a model's vectorised
:meth:`~c3bf.models.Model.dynamics` integrates a whole batch of robots at once
and row ``i`` of the result is the single-robot step from row ``i``.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from c3bf.errors import C3BFInputError

__all__ = ["rk4_step", "hold"]

Dynamics = Callable[[np.ndarray, Any], np.ndarray]


def rk4_step(dynamics: Dynamics, x: np.ndarray, u: Any, dt: float) -> np.ndarray:
    """One classical fourth-order Runge-Kutta step of ``x_dot = F(x, u)`` with ``u`` held.

    .. math::

        k_1 = F(x_k, u),\\quad k_2 = F(x_k + \\tfrac{dt}{2} k_1, u),\\quad
        k_3 = F(x_k + \\tfrac{dt}{2} k_2, u),\\quad k_4 = F(x_k + dt\\, k_3, u),

        x_{k+1} = x_k + \\tfrac{dt}{6}(k_1 + 2k_2 + 2k_3 + k_4).

    The local error is ``O(dt^5)``, the global error over a fixed horizon ``O(dt^4)``.

    Parameters
    ----------
    dynamics : callable
        ``F(x, u) -> x_dot`` of the same shape as ``x``.
    x : ndarray, shape (..., n)
        State(s) at the start of the step.
    u : array_like, shape (..., m), or anything ``dynamics`` accepts
        Input, constant over the step.
    dt : float
        Step, s (may be negative: a step backwards in time).

    Returns
    -------
    ndarray, shape (..., n)
        ``x_{k+1}``.
    """
    k1 = dynamics(x, u)
    k2 = dynamics(x + 0.5 * dt * k1, u)
    k3 = dynamics(x + 0.5 * dt * k2, u)
    k4 = dynamics(x + dt * k3, u)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def hold(
    dynamics: Dynamics,
    x: np.ndarray,
    u: Any,
    period: float,
    substeps: int,
    on_substep: Callable[[np.ndarray, int], Any] | None = None,
) -> np.ndarray:
    """Zero-order hold: integrate over one control period with the input held constant.

    The controller's output at ``t_j`` is applied unchanged over the period,
    ``u(t) = u(t_j)`` for ``t_j <= t < t_j + T_c``, and the plant is
    integrated with ``N = substeps`` RK4 steps (:func:`rk4_step`) of
    ``dt = T_c / N``:

    .. math:: x(t_j + T_c) \\approx (\\Phi^{RK4}_{dt, u(t_j)})^N\\, x(t_j).

    Parameters
    ----------
    dynamics : callable
        ``F(x, u) -> x_dot``.
    x : ndarray, shape (..., n)
        State(s) at ``t_j``.
    u : array_like, shape (..., m)
        The held input ``u(t_j)``.
    period : float
        Control period ``T_c``, s.
    substeps : int
        Number ``N >= 1`` of RK4 steps in the period.
    on_substep : callable, optional
        Called as ``on_substep(x, k)`` after RK4 step ``k = 0 .. N-1`` with the
        state at ``t_j + (k + 1) dt`` (e.g. to check the clearance between
        control instants); its return value is ignored.

    Returns
    -------
    ndarray, shape (..., n)
        The state at ``t_j + T_c``.
    """
    if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
        raise C3BFInputError(f"hold: expected an integer number of substeps >= 1, got {substeps!r}")
    substeps = int(substeps)
    dt = period / substeps
    for k in range(substeps):
        x = rk4_step(dynamics, x, u, dt)
        if on_substep is not None:
            on_substep(x, k)
    return x
