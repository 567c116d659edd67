"""Obstacles: shapes, constant-velocity motion, enclosing radius and true clearance.

Shapes (semi-axes are aligned with the world axes):

=============  =====  ===========================================
kind           dim    given by
=============  =====  ===========================================
``circle``     2      ``radius``
``ellipse``    2      ``axes=[a, b]`` (semi-axes)
``sphere``     3      ``radius``
``ellipsoid``  3      ``axes=[a, b, c]``
``cylinder``   3      ``radius``, ``axis`` (unit after normalising), ``height``
=============  =====  ===========================================

The centre moves with constant velocity, ``c(t) = c_0 + c_dot t`` (``c_ddot = 0``).

The barriers see the obstacle through the paper's conservative enclosing
radius (Fig. 3, section IV-C):

.. math:: r = \\max_i a_i + \\tfrac{w}{2} + \\text{margin},

(for the projection barrier on a cylinder, ``r`` = cylinder radius + ``w/2`` +
margin).  Collision checks use :meth:`Obstacle.clearance`, the distance
between the true shape and the vehicle's disc/sphere, not the inflated one.

An :class:`Obstacle` is a value: its arrays (``center``, ``velocity``,
``axes``, ``axis``) are read-only, and assigning an attribute stores a
read-only copy of an array given.  The compiled filter therefore keeps each
obstacle's floats (its kernel row) once and reuses them on every call;
assigning any attribute drops them, and the next call reads the new values.
:meth:`Obstacle.at` and :meth:`Obstacle.moved_to` build new obstacles.
"""

from __future__ import annotations

import math
import struct
from typing import Any, Sequence

import numpy as np

from c3bf._checks import non_negative_length, point_coordinates, positive
from c3bf.errors import C3BFInputError

__all__ = ["Obstacle", "point_ellipsoid_distance"]

_KINDS_2D = ("circle", "ellipse")
_KINDS_3D = ("sphere", "ellipsoid", "cylinder")


def _vec(value: Any, what: str, size: int | None = None) -> np.ndarray:
    return point_coordinates(value, f"Obstacle {what}", size)


def _positive(value: Any, what: str) -> float:
    return positive(value, f"Obstacle {what}", unit="m")


class Obstacle:
    """An obstacle moving with constant velocity.

    Parameters
    ----------
    center : array_like, shape (2,) or (3,)
        Centre position ``c`` at the time it is given, m.
    velocity : array_like, optional
        ``c_dot``, m/s (default zero).
    radius : float, optional
        Circle / sphere / cylinder radius, m.
    axes : array_like, optional
        Semi-axes of an ellipse (2) or ellipsoid (3), m.
    axis : array_like, shape (3,), optional
        Cylinder axis direction (normalised here).
    height : float, optional
        Cylinder height, m (``inf`` for an unbounded one).
    name : str, optional

    Notes
    -----
    The arrays are read-only (an in-place write raises ``ValueError``); to change an obstacle, assign
    the attribute (``ob.center = [1.0, 2.0]``: a read-only copy of an array is stored) or build a new one
    (:meth:`at`, :meth:`moved_to`).  Each assignment drops the floats the compiled filter cached for this
    obstacle (``_row``, ``_prow``), so the next filter call sees the new value.  Re-enabling writes on an
    obstacle's array (``setflags(write=True)``) is not supported: the cached floats would go stale.
    """

    __slots__ = ("center", "velocity", "kind", "radius", "axes", "axis", "height", "name", "_row", "_prow")

    def __init__(
        self,
        center: Sequence[float],
        velocity: Sequence[float] | None = None,
        radius: float | None = None,
        axes: Sequence[float] | None = None,
        axis: Sequence[float] | None = None,
        height: float | None = None,
        name: str | None = None,
    ) -> None:
        c = _vec(center, "center")
        d = c.size
        v = np.zeros(d) if velocity is None else _vec(velocity, "velocity", d)
        _store(self, "_row", None)  # the cached kernel rows (see the class notes), built by the first filter call
        _store(self, "_prow", None)
        _store(self, "center", _frozen(c))
        _store(self, "velocity", _frozen(v))
        _store(self, "name", name)
        _store(self, "axis", None)
        _store(self, "height", None)
        if axis is not None or height is not None:
            if d != 3:
                raise C3BFInputError(f"Obstacle: a cylinder needs a 3D center, got {d} values")
            if radius is None or axes is not None:
                raise C3BFInputError("Obstacle: a cylinder is given by radius, axis and height (not axes)")
            n = _vec(axis if axis is not None else [0.0, 0.0, 1.0], "axis", 3)
            norm = float(np.linalg.norm(n))
            if norm < 1e-12:
                raise C3BFInputError(f"Obstacle axis: expected a non-zero vector, got {n.tolist()}")
            _store(self, "axis", _frozen(n / norm))
            _store(self, "height",
                   math.inf if height is None else positive(height, "Obstacle height", unit="m", allow_inf=True))
            r = _positive(radius, "radius")
            _store(self, "radius", r)
            _store(self, "axes", _frozen(np.full(3, r)))
            _store(self, "kind", "cylinder")
        elif radius is not None and axes is not None:
            raise C3BFInputError("Obstacle: give radius or axes, not both")
        elif radius is not None:
            r = _positive(radius, "radius")
            _store(self, "radius", r)
            _store(self, "axes", _frozen(np.full(d, r)))
            _store(self, "kind", "circle" if d == 2 else "sphere")
        elif axes is not None:
            ax = _vec(axes, "axes", d)
            for a in ax:
                _positive(a, "axes")
            _store(self, "axes", _frozen(ax))
            _store(self, "radius", float(ax.max()))
            _store(self, "kind", "ellipse" if d == 2 else "ellipsoid")
        else:
            raise C3BFInputError("Obstacle: expected radius=..., axes=[...], or radius+axis+height (cylinder)")

    # ------------------------------------------------------------ value type
    def __setattr__(self, name: str, value: Any) -> None:
        """Store ``value`` (a read-only copy of an array) and drop the cached kernel rows."""
        if type(value) is np.ndarray or isinstance(value, np.ndarray):
            value = _frozen(value.copy())  # the caller's array stays theirs (and writable)
        _store(self, name, value)
        if name != "_row" and name != "_prow":
            _store(self, "_row", None)
            _store(self, "_prow", None)

    def __delattr__(self, name: str) -> None:
        object.__delattr__(self, name)
        _store(self, "_row", None)
        _store(self, "_prow", None)

    def __getstate__(self) -> dict[str, Any]:
        """The public attributes (pickle, :mod:`copy`); the cached kernel rows are rebuilt on use."""
        return {slot: getattr(self, slot) for slot in _PUBLIC_SLOTS if hasattr(self, slot)}

    def __setstate__(self, state: Any) -> None:
        if isinstance(state, tuple):  # ``(None, slots)``: the default state of a slotted class
            state = state[1] or {}
        _store(self, "_row", None)
        _store(self, "_prow", None)
        for slot, value in state.items():
            if slot in _PUBLIC_SLOTS:
                setattr(self, slot, value)  # arrays come back as read-only copies

    def _kernel_row(self) -> bytes:
        """``(c_1..c_d, c_dot_1..c_dot_d, r)`` as packed native doubles: the obstacle's row of the compiled
        filter's block (:func:`c3bf._numba.single.filter_one`, barriers without semi-axes or projection).

        Cached in ``_row`` (dropped by any attribute assignment).  A cylinder has no such row (the filter
        sees it through an enclosing sphere on another path): ``TypeError``; an attribute that is not an
        array of numbers raises what reading or packing it raises (the filter then defers to its checking
        paths).
        """
        if self.kind == "cylinder":
            raise TypeError("enclosed cylinder")  # the float path flags 'enclosed' and warns
        row = self.center.tolist() + self.velocity.tolist()
        row.append(self.radius)
        packed = _pack_doubles(row)
        if type(self) is Obstacle:  # a subclass may compute its attributes: no cache
            _store(self, "_row", packed)
        return packed

    def _kernel_row_axis(self, no_axis: list) -> bytes:
        """:meth:`_kernel_row` followed by the cylinder's unit axis (``no_axis``, zeros of the filter's
        dimension, for every other shape): the row of a filter projecting cylinders.  Cached in ``_prow``
        when the obstacle's dimension is ``len(no_axis)``."""
        row = self.center.tolist() + self.velocity.tolist()
        row.append(self.radius)
        axis = self.axis
        row += no_axis if axis is None else axis.tolist()
        packed = _pack_doubles(row)
        if type(self) is Obstacle and len(self.center) == len(no_axis):
            _store(self, "_prow", packed)
        return packed

    # ------------------------------------------------------------------ info
    @property
    def dim(self) -> int:
        """Workspace dimension, 2 or 3."""
        return int(self.center.size)

    @property
    def is_static(self) -> bool:
        return not np.any(self.velocity)

    def __repr__(self) -> str:
        extra = {
            "circle": f"radius={self.radius}",
            "sphere": f"radius={self.radius}",
            "ellipse": f"axes={self.axes.tolist()}",
            "ellipsoid": f"axes={self.axes.tolist()}",
            "cylinder": f"radius={self.radius}, axis={self.axis.tolist() if self.axis is not None else None}, "
            f"height={self.height}",
        }[self.kind]
        return f"Obstacle({self.kind}, center={self.center.tolist()}, velocity={self.velocity.tolist()}, {extra})"

    # ---------------------------------------------------------------- motion
    def at(self, t: float) -> "Obstacle":
        """The obstacle ``t`` seconds later (constant velocity)."""
        new = object.__new__(Obstacle)
        for slot in _PUBLIC_SLOTS:
            _store(new, slot, getattr(self, slot))  # read-only arrays: shared
        _store(new, "center", _frozen(self.center + self.velocity * float(t)))
        _store(new, "_row", None)
        _store(new, "_prow", None)
        return new

    def moved_to(self, center: Sequence[float], velocity: Sequence[float] | None = None) -> "Obstacle":
        """A copy with a new centre (and velocity), e.g. from a perception update."""
        new = self.at(0.0)
        _store(new, "center", _frozen(_vec(center, "center", self.dim)))
        if velocity is not None:
            _store(new, "velocity", _frozen(_vec(velocity, "velocity", self.dim)))
        return new

    # ------------------------------------------------------------- geometry
    def enclosing_radius(self, robot_radius: float = 0.0, margin: float = 0.0, projected: bool = False) -> float:
        """The radius ``r`` the barriers use (paper, Fig. 3 and section IV-C).

        ``r = max semi-axis + w/2 + margin``. For a cylinder, ``projected=True``
        gives the radius in the plane normal to its axis (projection C3BF);
        otherwise the radius of the sphere enclosing the finite cylinder,
        ``sqrt(R^2 + (H/2)^2)``.
        """
        robot_radius = non_negative_length(robot_radius, "enclosing_radius robot_radius")
        margin = non_negative_length(margin, "enclosing_radius margin")
        if self.kind == "cylinder" and not projected:
            base = math.hypot(self.radius, 0.5 * self.height) if math.isfinite(self.height) else math.inf
        else:
            base = self.radius
        return base + robot_radius + margin

    def clearance(self, point: Sequence[float], robot_radius: float = 0.0) -> float:
        """Signed distance between the true shape and a disc/sphere at ``point``, m.

        Negative means overlap. Exact for circle, sphere and cylinder; for the
        ellipse/ellipsoid the distance to the surface is solved to machine
        precision (outside); inside, a negative lower bound of the penetration
        is returned (its sign is exact).
        """
        q = np.asarray(point, dtype=float).reshape(-1)
        if q.size != self.dim:
            raise C3BFInputError(f"clearance: expected a {self.dim}D point, got {q.size} values")
        q = q - self.center
        if self.kind in ("circle", "sphere"):
            d = float(np.linalg.norm(q)) - self.radius
        elif self.kind == "cylinder":
            along = float(q @ self.axis)
            radial = float(np.linalg.norm(q - along * self.axis)) - self.radius
            axial = abs(along) - 0.5 * self.height
            if radial <= 0 and axial <= 0:
                d = max(radial, axial)
            else:
                d = math.hypot(max(radial, 0.0), max(axial, 0.0))
        else:
            d = point_ellipsoid_distance(q, self.axes)
        return d - robot_radius


def _pack_doubles(values: list) -> bytes:
    """``values`` as packed native doubles (what ``struct`` writes into a float64 buffer)."""
    return struct.pack(f"{len(values)}d", *values)


_store = object.__setattr__  # a slot write without Obstacle.__setattr__'s copy and cache reset
_PUBLIC_SLOTS = Obstacle.__slots__[:8]  # the attributes; "_row" and "_prow" are the cached kernel rows


def _frozen(arr: np.ndarray) -> np.ndarray:
    """``arr`` made read-only (an array no one else holds: Obstacle's own copies)."""
    arr.flags.writeable = False
    return arr


def point_ellipsoid_distance(q: np.ndarray, axes: np.ndarray) -> float:
    """Signed distance from ``q`` (relative to the centre) to an axis-aligned ellipse/ellipsoid.

    Outside: the Euclidean distance to the surface, from the root ``t > 0`` of
    ``sum_i (a_i q_i / (t + a_i^2))^2 = 1`` (the Lagrange condition of the
    nearest-point problem), found by bracketed Newton/bisection. Inside: the
    negative value ``(sqrt(sum (q_i/a_i)^2) - 1) min_i a_i``, whose magnitude
    does not exceed the penetration depth.
    """
    q = np.abs(np.asarray(q, dtype=float))
    a = np.asarray(axes, dtype=float)
    k = float(np.sqrt(np.sum((q / a) ** 2)))
    if k <= 1.0:
        return (k - 1.0) * float(a.min())
    a2 = a * a

    def F(t: float) -> float:
        return float(np.sum((a * q / (t + a2)) ** 2)) - 1.0

    lo, hi = 0.0, float(np.max(a * q))  # F(0) > 0 outside; F(hi) <= 0
    hi = max(hi, 1e-12)
    while F(hi) > 0:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if F(mid) > 0:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-15 * max(1.0, hi):
            break
    t = 0.5 * (lo + hi)
    nearest = a2 * q / (t + a2)
    return float(np.linalg.norm(q - nearest))
