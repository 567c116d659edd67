"""Simulation: fixed-step RK4 plant integration with a zero-order-held controller and filter.

``x_{k+1} = x_k + dt/6 (k1 + 2 k2 + 2 k3 + k4)`` at ``dt``; the reference and
the filter run every ``1/control_rate`` s and their output is held in between
(see :mod:`c3bf.sim.engine`; the integrator is :mod:`c3bf.sim.integrate`).  Metrics: :mod:`c3bf.sim.metrics`.
"""

from c3bf.sim.engine import simulate
from c3bf.sim.integrate import hold, rk4_step
from c3bf.sim.result import AgentTrace, SimResult

__all__ = ["simulate", "rk4_step", "hold", "AgentTrace", "SimResult"]
