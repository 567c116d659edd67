"""The result type of the QP backends and the number they use for a missing bound."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["QPResult", "INF"]

#: stands for an infinite bound in the solvers' bound vectors (DAQP treats |bound| >= 1e30 as none)
INF = 1e30


@dataclass(frozen=True, slots=True)
class QPResult:
    """Solution of a CBF-QP.

    Attributes
    ----------
    u : ndarray, shape (m,)
    status : str
        ``"optimal"``, ``"infeasible"`` (no ``u`` in the box meets every
        constraint) or ``"error"``.
    slack : ndarray, shape (k,) or None
        Slack of relaxed constraints, ``A u + slack >= b``.
    """

    u: np.ndarray
    status: str
    slack: np.ndarray | None = None


def clip(u: np.ndarray, lo: np.ndarray | None, hi: np.ndarray | None) -> np.ndarray:
    """``u`` clipped to ``[lo, hi]`` (unchanged when there is no box)."""
    if lo is None:
        return u
    return np.minimum(np.maximum(u, lo), hi)
