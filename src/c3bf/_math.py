"""Small numerical helpers shared by the layers (no c3bf imports).

They let an expression be written once for a single state and for a batch:
each takes Python/numpy floats (and then computes with :mod:`math` or on 1-D
arrays, exactly as the single-state code always has) or ndarrays with leading
batch axes (and then computes with numpy over those axes).  The two paths give
the same value to the last bit where :mod:`math` and numpy agree (``sin``,
``cos``; ``tan``, ``atan2`` may differ in the last bit).
"""

from __future__ import annotations

import math
from typing import Any, Callable, Union, overload

import numpy as np

#: a Python/numpy float (single-state path) or an ndarray (batched path)
FloatOrArray = Union[float, np.ndarray]

__all__ = [
    "wrap_angle",
    "matvec",
    "cos",
    "sin",
    "tan",
    "atan2",
    "asin",
    "select",
    "minimum",
    "maximum",
    "columns",
    "broadcast_shape",
    "cross",
    "norm_last",
    "dot_last",
    "stack_vector",
    "stack_matrix",
]

_PI = math.pi


@overload
def wrap_angle(a: float) -> float: ...
@overload
def wrap_angle(a: np.ndarray) -> np.ndarray: ...


def wrap_angle(a: FloatOrArray) -> FloatOrArray:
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


def _named(f: Callable[..., Any], name: str, doc: str) -> Callable[..., Any]:
    """``f`` under the public ``name`` and docstring ``doc`` (the functions the factories below build)."""
    f.__name__ = f.__qualname__ = name
    f.__doc__ = doc
    return f


def _float_or_array(name: str, scalar: Callable[[float], float], array: Callable[..., np.ndarray]
                    ) -> Callable[[FloatOrArray], FloatOrArray]:
    """The function ``name`` of one argument: ``scalar`` (:mod:`math`) for a float, ``array`` (numpy) otherwise."""

    def f(a: FloatOrArray) -> FloatOrArray:
        return scalar(a) if isinstance(a, float) else array(a)

    return _named(f, name, f"``{name} a``: :func:`math.{scalar.__name__}` for a float, "
                           f":func:`numpy.{array.__name__}` for an array.")


cos = _float_or_array("cos", math.cos, np.cos)
sin = _float_or_array("sin", math.sin, np.sin)
tan = _float_or_array("tan", math.tan, np.tan)
asin = _float_or_array("asin", math.asin, np.arcsin)


def atan2(y: FloatOrArray, x: FloatOrArray) -> FloatOrArray:
    """``atan2(y, x)``: :func:`math.atan2` for two floats, :func:`numpy.arctan2` otherwise."""
    if isinstance(y, float) and isinstance(x, float):
        return math.atan2(y, x)
    return np.arctan2(y, x)


def select(cond: Any, a: Any, b: Any) -> Any:
    """``a`` where ``cond`` else ``b``: a Python ``if`` for a scalar condition, :func:`numpy.where` otherwise."""
    if isinstance(cond, np.ndarray) and cond.ndim:
        return np.where(cond, a, b)
    return a if cond else b


def _scalar_or_elementwise(name: str, scalar: Callable[[Any, Any], Any], array: Callable[..., np.ndarray]
                           ) -> Callable[[FloatOrArray, FloatOrArray], FloatOrArray]:
    """The function ``name`` of two arguments: Python's ``scalar`` for two scalars, numpy's ``array`` otherwise."""

    def f(a: FloatOrArray, b: FloatOrArray) -> FloatOrArray:
        if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
            return array(a, b)
        return scalar(a, b)

    return _named(f, name, f"Elementwise ``{scalar.__name__}(a, b)``: Python :func:`{scalar.__name__}` for two "
                           f"scalars, :func:`numpy.{array.__name__}` otherwise.")


minimum = _scalar_or_elementwise("minimum", min, np.minimum)
maximum = _scalar_or_elementwise("maximum", max, np.maximum)


def columns(a: np.ndarray) -> list:
    """``[a[..., 0], a[..., 1], ...]``: Python floats for a 1-D array, arrays of shape ``a.shape[:-1]`` otherwise."""
    if a.ndim == 1:
        return a.tolist()
    return [a[..., i] for i in range(a.shape[-1])]


def broadcast_shape(*shapes: tuple[int, ...]) -> tuple[int, ...]:
    """:func:`numpy.broadcast_shapes`, short-cut when all shapes are equal (the common, cheap case)."""
    first = shapes[0]
    if all(s == first for s in shapes[1:]):
        return first
    return np.broadcast_shapes(*shapes)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis (length 3), batch axes broadcast.

    .. math:: a \\times b = (a_1 b_2 - a_2 b_1,\\ a_2 b_0 - a_0 b_2,\\ a_0 b_1 - a_1 b_0),

    the same operations as :func:`numpy.cross` (so the same values), on floats for two 1-D vectors.
    """
    a0, a1, a2 = columns(a)
    b0, b1, b2 = columns(b)
    shape = broadcast_shape(a.shape[:-1], b.shape[:-1])
    return stack_vector([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], shape)


def norm_last(v: np.ndarray) -> FloatOrArray:
    """Euclidean norm over the last axis, ``|v| = sqrt(sum_i v_i^2)``: a float for a 1-D ``v``."""
    if v.ndim == 1:
        return float(np.linalg.norm(v))
    return np.linalg.norm(v, axis=-1)


def dot_last(a: np.ndarray, b: np.ndarray) -> FloatOrArray:
    """``sum_i a_i b_i`` over the last axis (batch axes broadcast): ``a @ b`` for two 1-D arrays."""
    if a.ndim == 1 and b.ndim == 1:
        return float(a @ b)
    return np.sum(a * b, axis=-1)


def stack_vector(items: list, shape: tuple[int, ...]) -> np.ndarray:
    """Array of shape ``shape + (len(items),)`` with ``out[..., i] = items[i]`` (floats or arrays)."""
    if not shape:
        return np.array(items, dtype=float)
    out = np.empty(shape + (len(items),))
    for i, item in enumerate(items):
        out[..., i] = item
    return out


def stack_matrix(rows: list, shape: tuple[int, ...]) -> np.ndarray:
    """Array of shape ``shape + (len(rows), len(rows[0]))`` with ``out[..., i, j] = rows[i][j]``."""
    if not shape:
        return np.array(rows, dtype=float)
    out = np.empty(shape + (len(rows), len(rows[0])))
    for i, row in enumerate(rows):
        for j, item in enumerate(row):
            out[..., i, j] = item
    return out
