"""Row scaling of the CBF-QP constraints before a solver sees them.

A constraint ``A_j u >= b_j`` is the same set after dividing by ``s_j > 0``.
DAQP reads bounds with ``|b| >= 1e30`` as absent (:data:`c3bf.qp.result.INF`)
and both QP solvers lose their tolerances on rows of that size, so a row with
``s_j = max(|b_j|, max_i |A_ji|) > ROW_SCALE_MAX`` is divided by ``s_j``
(a power of two, so the scaling itself is exact) before the solve.  The
filter verifies the answer against the unscaled rows.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

__all__ = ["ROW_SCALE_MAX", "rescale_rows", "rescale_row_arrays"]

#: rows larger than this (in ``|b_j|`` or an entry of ``A_j``) are scaled to size ~1 before a solve
ROW_SCALE_MAX = 1e20


def rescale_rows(A: Sequence[Sequence[float]], b: Sequence[float]) -> tuple[list, list]:
    """``(A', b')`` with every row larger than :data:`ROW_SCALE_MAX` divided by a power of two near its size.

    Rows of ordinary size are returned unchanged (the same objects).
    """
    A2, b2 = list(A), list(b)
    for j, (row, bj) in enumerate(zip(A, b)):
        s = max(abs(bj), max(map(abs, row)) if len(row) else 0.0)
        if s > ROW_SCALE_MAX and math.isfinite(s):
            f = math.ldexp(1.0, -math.frexp(s)[1])
            A2[j] = tuple([a * f for a in row])
            b2[j] = bj * f
    return A2, b2


def rescale_row_arrays(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`rescale_rows` over batch axes: ``A`` (..., k, m), ``b`` (..., k) (``-inf`` rows kept)."""
    with np.errstate(invalid="ignore"):
        s = np.maximum(np.where(np.isfinite(b), np.abs(b), 0.0), np.max(np.abs(A), axis=-1, initial=0.0))
    big = (s > ROW_SCALE_MAX) & np.isfinite(s)
    if not np.any(big):
        return A, b
    f = np.where(big, np.ldexp(1.0, -np.frexp(np.where(big, s, 1.0))[1]), 1.0)
    return A * f[..., None], b * f
