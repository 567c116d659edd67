"""Batched safety filtering and lockstep simulation of many scenarios (NumPy-vectorised, or compiled).

* :class:`BatchSafetyFilter`: B states filtered in one call, the same answers
  as :class:`c3bf.SafetyFilter` row by row (every model).
* :class:`BatchSimulator`: B scenarios run in lockstep (vectorised RK4, PD
  reference to a goal, constant-velocity obstacles, zero-order hold), with
  per-scenario metrics for Monte-Carlo studies.

Both take ``backend="auto" | "numba" | "numpy"``: with the optional extra
``fast`` (numba) installed, ``"auto"`` runs compiled kernels that perform the
same operations as the NumPy code (tests check u to 1e-9 and the diagnostics
to 1e-12; in practice the results are bit-identical);
without numba everything runs on NumPy.
"""

from c3bf.batch.filter import BatchInfo, BatchSafetyFilter, numba_available, obstacle_arrays
from c3bf.batch.sim import BatchResult, BatchSimulator, PDGains, pd_reference, plant_dynamics, random_scenarios, rk4_batch

__all__ = [
    "BatchSafetyFilter",
    "BatchInfo",
    "obstacle_arrays",
    "numba_available",
    "BatchSimulator",
    "BatchResult",
    "PDGains",
    "pd_reference",
    "plant_dynamics",
    "random_scenarios",
    "rk4_batch",
]
