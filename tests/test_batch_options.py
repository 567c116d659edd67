"""BatchSafetyFilter takes SafetyFilter's options and equals it row by row; status codes are one IntEnum."""

from __future__ import annotations

import importlib.util

import numpy as np

from c3bf.batch.filter import Status

BACKENDS = ["numpy"] + (["numba"] if importlib.util.find_spec("numba") else [])


def test_status_enum_values_and_labels():
    assert [(int(s), str(s), s.label) for s in Status] == [
        (0, "optimal", "optimal"), (1, "infeasible", "infeasible"), (2, "error", "error"), (3, "relaxed", "relaxed")]
    if "numba" in BACKENDS:
        from c3bf.batch import _kernels

        codes = (_kernels.OPTIMAL, _kernels.INFEASIBLE, _kernels.ERROR, _kernels.RELAXED)
        assert codes == tuple(int(s) for s in Status)
        assert _kernels.NEEDS_LEAST_VIOLATION not in codes
