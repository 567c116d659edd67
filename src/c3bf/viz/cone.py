"""Geometry of the drawn collision cone (numpy only, no plotting).

The collision cone of an obstacle inflated to a circle/sphere of radius ``r``
has its apex at the vehicle reference point ``p_v`` and is bounded by the
tangents from ``p_v`` to that circle.  With ``p = c - p_v``, the tangent length
is ``s = sqrt(|p|^2 - r^2)`` and the half-angle ``phi`` satisfies
``sin(phi) = r/|p|``, ``cos(phi) = s/|p|``.  The tangent points are

.. math:: T_\\pm = p_v + s\\,(\\cos\\phi\\,\\hat p \\pm \\sin\\phi\\,\\hat e),

with ``e`` a unit vector perpendicular to ``p`` in the drawing plane; each
satisfies ``|T - c| = r`` and ``(T - p_v) . (T - c) = 0``.  The C3BF
``h = <p, v> + |v| s`` (``v`` = obstacle minus vehicle velocity) is negative
exactly when the vehicle's velocity relative to the obstacle, ``-v``, points
inside this cone.  Pictures must use the radius the filter enforced
(``AgentTrace.r``), never a re-derived one.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from c3bf._checks import point_coordinates, positive

__all__ = ["cone_tangent_points", "in_cone"]


def _point(value: Any, what: str, size: int | None = None) -> np.ndarray:
    return point_coordinates(value, f"cone_tangent_points {what}", size)


def _perpendicular(p_hat: np.ndarray) -> np.ndarray:
    """Unit vector perpendicular to ``p_hat`` in the drawing plane.

    2D: ``p_hat`` rotated by +90 deg.  3D: the horizontal direction
    ``e_z x p_hat`` (so the top view of a horizontal cone is its silhouette);
    ``e_x`` projected if ``p_hat`` is vertical.
    """
    if p_hat.size == 2:
        return np.array([-p_hat[1], p_hat[0]])
    e = np.cross([0.0, 0.0, 1.0], p_hat)
    n = float(np.linalg.norm(e))
    if n < 1e-9:
        e = np.array([1.0, 0.0, 0.0]) - p_hat[0] * p_hat
        n = float(np.linalg.norm(e))
    return e / n


def cone_tangent_points(apex: Any, center: Any, r: float) -> tuple[np.ndarray, np.ndarray] | None:
    """Tangent points of the collision cone on the circle of radius ``r`` about ``center``.

    Parameters
    ----------
    apex : array_like, shape (d,)
        Vehicle reference point ``p_v``, m (d = 2 or 3).
    center : array_like, shape (d,)
        Obstacle centre ``c``, m.
    r : float
        Enforced (inflated) radius, m; pass ``AgentTrace.r`` here.

    Returns
    -------
    (T_plus, T_minus) : tuple of ndarray, shape (d,)
        ``T = p_v + s (cos(phi) p_hat +- sin(phi) e)`` with ``s = sqrt(|p|^2 - r^2)``,
        ``sin(phi) = r/|p|`` (module docstring).  In 3D the points lie in the plane
        spanned by ``p`` and the horizontal perpendicular to ``p``.
        ``None`` when ``|p| <= r`` (apex on or inside the inflated circle: no cone).

    Raises
    ------
    C3BFInputError
        For non-finite or mis-shaped points, or ``r`` not a finite number > 0.
    """
    a = _point(apex, "apex")
    c = _point(center, "center", a.size)
    rr = positive(r, "cone_tangent_points r", unit="m")
    p = c - a
    d = float(np.linalg.norm(p))
    if d <= rr:
        return None
    p_hat = p / d
    e = _perpendicular(p_hat)
    s = np.sqrt(d * d - rr * rr)
    cos_phi, sin_phi = s / d, rr / d
    t_plus = a + s * (cos_phi * p_hat + sin_phi * e)
    t_minus = a + s * (cos_phi * p_hat - sin_phi * e)
    return t_plus, t_minus


def in_cone(rel_p: Any, rel_v: Any, r: float) -> bool:
    """True when the vehicle's relative velocity ``-v`` points into the cone.

    Equivalent to ``h = <p, v> + |v| sqrt(|p|^2 - r^2) < 0`` for ``|p| > r``
    (and True for ``|p| <= r``).  Used to colour the drawn velocity arrow.
    """
    p = np.asarray(rel_p, dtype=float)
    v = np.asarray(rel_v, dtype=float)
    d2 = float(p @ p) - float(r) ** 2
    if d2 <= 0:
        return True
    return float(p @ v) + float(np.linalg.norm(v)) * np.sqrt(d2) < 0.0
