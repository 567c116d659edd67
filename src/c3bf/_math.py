"""Small numerical helpers shared by the layers (no c3bf imports).

Each helper takes a Python float (returns a float, via :mod:`math`, for the
single-state paths) or an ndarray of any shape (returns an ndarray of that
shape, via numpy, for the batched paths); both give the same value to the last
bit where :mod:`math` and numpy agree.
"""

from __future__ import annotations

import math
from typing import overload

import numpy as np

__all__ = ["wrap_angle", "matvec"]

_PI = math.pi


@overload
def wrap_angle(a: float) -> float: ...
@overload
def wrap_angle(a: np.ndarray) -> np.ndarray: ...


def wrap_angle(a):
    """Angle wrapped to ``(-pi, pi]``, rad.

    .. math:: \\operatorname{wrap}(a) = \\operatorname{atan2}(\\sin a, \\cos a),

    with the value ``-pi`` (reached when ``sin a`` rounds to ``-0`` or a tiny
    negative number) mapped to ``+pi`` so that the range is half-open.

    Parameters
    ----------
    a : float or ndarray
        Angle(s), rad. A Python or numpy scalar gives a float (computed with
        :mod:`math`); an ndarray (any shape, also 0-d) gives an ndarray of the
        same shape (computed with numpy).

    Returns
    -------
    float or ndarray
        The wrapped angle(s) in ``(-pi, pi]``.
    """
    if isinstance(a, np.ndarray):
        w = np.arctan2(np.sin(a), np.cos(a))
        return np.where(w == -_PI, _PI, w)
    w = math.atan2(math.sin(a), math.cos(a))
    return _PI if w == -_PI else w


def matvec(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Matrix-vector product over leading batch axes, ``(A v)_i = sum_j A_ij v_j``.

    Parameters
    ----------
    A : ndarray, shape (..., r, c)
    v : ndarray, shape (..., c)
        Batch axes broadcast against those of ``A``.

    Returns
    -------
    ndarray, shape (..., r)
        For a single matrix and vector this is exactly ``A @ v``.
    """
    if A.ndim == 2 and v.ndim == 1:
        return A @ v
    return np.matmul(A, v[..., None])[..., 0]
