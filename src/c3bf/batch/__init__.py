"""Batched safety filtering of many states at once (NumPy-vectorised, or compiled).

* :class:`BatchSafetyFilter`: B states filtered in one call, the same answers
  as :class:`c3bf.SafetyFilter` row by row (every model);
  ``backend="auto" | "numba" | "numpy"``: with the optional extra ``fast``
  (numba) installed, ``"auto"`` runs compiled kernels that perform the same
  operations as the NumPy code; without numba everything runs on NumPy.
* :class:`BatchSimulator`, :class:`BatchResult`, :func:`random_scenarios` are
  re-exported from :mod:`c3bf.sim.batch` (the lockstep batch simulator) for
  compatibility.
"""

from typing import Any

from c3bf.batch.filter import BatchInfo, BatchSafetyFilter, numba_available, obstacle_arrays

__all__ = [
    "BatchSafetyFilter",
    "BatchInfo",
    "obstacle_arrays",
    "numba_available",
    "BatchSimulator",
    "BatchResult",
    "random_scenarios",
]

_FROM_SIM = ("BatchSimulator", "BatchResult", "random_scenarios")


def __getattr__(name: str) -> Any:
    # lazy: c3bf.sim.batch imports c3bf.batch.filter, so an eager import here would be circular
    if name in _FROM_SIM:
        from c3bf.sim import batch

        return getattr(batch, name)
    raise AttributeError(f"module 'c3bf.batch' has no attribute {name!r}")
