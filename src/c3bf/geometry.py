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


def _coords(value: Any, what: str, size: int | None = None) -> list:
    """:func:`_vec` as a list of floats; a list, tuple or float64 array of 2 or 3 finite Python floats or
    ints (not bools) is taken without the array checks, anything else goes through them (and their errors)."""
    if type(value) is list or type(value) is tuple:
        k = len(value)
        if (k == 2 or k == 3) and (size is None or k == size):
            out = []
            for e in value:
                t = type(e)
                if t is float:
                    out.append(e)
                elif t is int and -_INT_EXACT <= e <= _INT_EXACT:
                    out.append(float(e))
                else:
                    break
            else:
                if sum(out) * 0.0 == 0.0:  # all finite (an overflowing sum takes the checks)
                    return out
    elif type(value) is np.ndarray and value.dtype is _F64 and value.ndim == 1:
        k = value.shape[0]
        if (k == 2 or k == 3) and (size is None or k == size):
            out = value.tolist()
            if sum(out) * 0.0 == 0.0:
                return out
    return _vec(value, what, size).tolist()


def _positive(value: Any, what: str) -> float:
    if type(value) is float and 0.0 < value < math.inf:  # what positive() returns for it
        return value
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
    An obstacle is a value.  Its arrays are immutable: ``center``, ``velocity`` (and a cylinder's
    ``axis``) are views of one packed ``bytes`` buffer of its floats, ``axes`` of another, so an in-place
    write raises ``ValueError`` and writes cannot be re-enabled.  To change an obstacle, assign the
    attribute (``ob.center = [1.0, 2.0]``; an array given is stored as a read-only copy) or build a new
    one (:meth:`at`, :meth:`moved_to`).  The packed buffer doubles as the obstacle's row of the compiled
    filter's block (``_row``; ``_prow`` with the projection axis), so the filter copies it instead of
    reading every float; an assignment drops both (the next filter call rebuilds them from the new values).
    """

    __slots__ = ("center", "velocity", "kind", "radius", "axes", "axis", "height", "name", "_buf", "_row", "_prow")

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
        c = _coords(center, "center")
        d = len(c)
        v = [0.0] * d if velocity is None else _coords(velocity, "velocity", d)
        _store(self, "name", name)
        _store(self, "axis", None)
        _store(self, "height", None)
        n = None
        if axis is not None or height is not None:
            if d != 3:
                raise C3BFInputError(f"Obstacle: a cylinder needs a 3D center, got {d} values")
            if radius is None or axes is not None:
                raise C3BFInputError("Obstacle: a cylinder is given by radius, axis and height (not axes)")
            n = _vec(axis if axis is not None else [0.0, 0.0, 1.0], "axis", 3)
            norm = float(np.linalg.norm(n))
            if norm < 1e-12:
                raise C3BFInputError(f"Obstacle axis: expected a non-zero vector, got {n.tolist()}")
            n = n / norm
            _store(self, "height",
                   math.inf if height is None else positive(height, "Obstacle height", unit="m", allow_inf=True))
            r = _positive(radius, "radius")
            _store(self, "radius", r)
            _store(self, "axes", _immutable([r, r, r]))
            _store(self, "kind", "cylinder")
        elif radius is not None and axes is not None:
            raise C3BFInputError("Obstacle: give radius or axes, not both")
        elif radius is not None:
            r = _positive(radius, "radius")
            _store(self, "radius", r)
            _store(self, "axes", _immutable([r] * d))
            _store(self, "kind", "circle" if d == 2 else "sphere")
        elif axes is not None:
            ax = _vec(axes, "axes", d)
            for e in ax:
                _positive(e, "axes")
            _store(self, "axes", _immutable(ax.tolist()))
            _store(self, "radius", float(ax.max()))
            _store(self, "kind", "ellipse" if d == 2 else "ellipsoid")
        else:
            raise C3BFInputError("Obstacle: expected radius=..., axes=[...], or radius+axis+height (cylinder)")
        self._pack(c, v, None if n is None else n.tolist())
        _store(self, "velocity", _frombuffer(self._buf, _F64, d, 8 * d))
        if n is not None:
            _store(self, "axis", _frombuffer(self._buf, _F64, 3, 56))

    def _pack(self, c: list, v: list, axis: list | None) -> None:
        """Set the packed buffer ``_buf`` = ``(c, c_dot, r[, axis or zeros when 3D])``, ``center`` (a view
        of it) and the compiled filter's rows ``_row`` (``(c, c_dot, r)``, not for a cylinder: the plain
        barriers see it through an enclosing sphere on another path) and ``_prow`` (3D: with the axis)."""
        d = len(c)
        vals = c + v
        vals.append(self.radius)
        if d == 3:
            vals += _ZEROS3 if axis is None else axis
        buf = _PACKERS[len(vals)](*vals)
        _store(self, "_buf", buf)
        _store(self, "center", _frombuffer(buf, _F64, d))
        if type(self) is not Obstacle:  # a subclass may compute its attributes: no cached rows
            _store(self, "_row", None)
            _store(self, "_prow", None)
        elif d == 2:
            _store(self, "_row", None if self.kind == "cylinder" else buf)
            _store(self, "_prow", None)
        else:
            _store(self, "_row", None if self.kind == "cylinder" else buf[:56])
            _store(self, "_prow", buf)

    # ------------------------------------------------------------ value type
    def __setattr__(self, name: str, value: Any) -> None:
        """Store ``value`` (an array as a read-only copy) and drop the packed buffer and rows."""
        if isinstance(value, np.ndarray):
            value = _readonly_copy(value)  # the caller's array stays theirs (and writable)
        _store(self, name, value)
        if name != "_buf" and name != "_row" and name != "_prow":
            _store(self, "_buf", None)
            _store(self, "_row", None)
            _store(self, "_prow", None)

    def __delattr__(self, name: str) -> None:
        object.__delattr__(self, name)
        _store(self, "_buf", None)
        _store(self, "_row", None)
        _store(self, "_prow", None)

    def __copy__(self) -> "Obstacle":
        """A copy sharing the immutable arrays and packed rows (assigned arrays are read-only copies too)."""
        new = _new_object(type(self))
        for slot in Obstacle.__slots__:
            if hasattr(self, slot):
                _store(new, slot, getattr(self, slot))
        return new

    def __getstate__(self) -> dict[str, Any]:
        """The public attributes (pickle, :mod:`copy`); the packed rows are rebuilt on use."""
        return {slot: getattr(self, slot) for slot in _PUBLIC_SLOTS if hasattr(self, slot)}

    def __setstate__(self, state: Any) -> None:
        if isinstance(state, tuple):  # ``(None, slots)``: the default state of a slotted class
            state = state[1] or {}
        _store(self, "_buf", None)
        _store(self, "_row", None)
        _store(self, "_prow", None)
        for slot, value in state.items():
            if slot in _PUBLIC_SLOTS:  # as __setattr__ stores them: arrays as read-only copies
                _store(self, slot, _readonly_copy(value) if isinstance(value, np.ndarray) else value)
        try:  # the state of an obstacle as built (float arrays of its dimension): its packed buffer again
            c, v, axis, kind = self.center, self.velocity, self.axis, self.kind
            d = c.shape[0]
            if not (c.dtype == _F64 and c.shape == v.shape == (d,) and v.dtype == _F64 and (d == 2 or d == 3)
                    and type(self.radius) is float and (axis is None or (axis.dtype == _F64 and axis.shape == (3,)))
                    and (kind == "cylinder") == (axis is not None) and type(self) is Obstacle):
                return
        except AttributeError:
            return
        self._pack(c.tolist(), v.tolist(), None if axis is None else axis.tolist())
        _store(self, "velocity", _frombuffer(self._buf, _F64, d, 8 * d))
        if axis is not None:
            _store(self, "axis", _frombuffer(self._buf, _F64, 3, 56))

    def _kernel_row(self) -> bytes:
        """``(c_1..c_d, c_dot_1..c_dot_d, r)`` as packed native doubles: the obstacle's row of the compiled
        filter's block (:func:`c3bf._numba.single.filter_one`, barriers without semi-axes or projection),
        built from the attributes and cached in ``_row`` (after an assignment dropped it).

        A cylinder has no such row (the filter sees it through an enclosing sphere on another path):
        ``TypeError``; an attribute that is not an array of numbers raises what reading or packing it
        raises (the filter then defers to its checking paths).
        """
        if self.kind == "cylinder":
            raise TypeError("enclosed cylinder")  # the float path flags 'enclosed' and warns
        row = self.center.tolist() + self.velocity.tolist()
        row.append(self.radius)
        packed = _pack_doubles(row)
        if type(self) is Obstacle:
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
        """The obstacle ``t`` seconds later (constant velocity): centre ``c + c_dot t``."""
        t = float(t)
        new = _new_object(Obstacle)
        _store(new, "kind", self.kind)  # immutable arrays and plain values: shared
        _store(new, "radius", self.radius)
        _store(new, "axes", self.axes)
        _store(new, "axis", self.axis)
        _store(new, "height", self.height)
        _store(new, "name", self.name)
        _store(new, "velocity", self.velocity)
        buf = self._buf
        if buf is None or type(self) is not Obstacle:
            # attributes assigned since construction (or a subclass): the array expression, rows built on use
            _store(new, "center", _readonly_copy(self.center + self.velocity * t))
            _store(new, "_buf", None)
            _store(new, "_row", None)
            _store(new, "_prow", None)
            return new
        # c + c_dot t in floats (the same two roundings per entry as the array expression); the rest of the
        # packed buffer (velocity, radius, axis) is the same
        c, v = self.center.tolist(), self.velocity.tolist()
        if len(c) == 2:
            buf = _PACK2(c[0] + v[0] * t, c[1] + v[1] * t) + buf[16:]
            _store(new, "_buf", buf)
            _store(new, "center", _frombuffer(buf, _F64, 2))
            _store(new, "_row", None if self.kind == "cylinder" else buf)
            _store(new, "_prow", None)
        else:
            buf = _PACK3(c[0] + v[0] * t, c[1] + v[1] * t, c[2] + v[2] * t) + buf[24:]
            _store(new, "_buf", buf)
            _store(new, "center", _frombuffer(buf, _F64, 3))
            _store(new, "_row", None if self.kind == "cylinder" else buf[:56])
            _store(new, "_prow", buf)
        return new

    def moved_to(self, center: Sequence[float], velocity: Sequence[float] | None = None) -> "Obstacle":
        """A copy with a new centre (and velocity), e.g. from a perception update."""
        new = self.at(0.0)
        c = _coords(center, "center", self.dim)
        if velocity is not None:
            _store(new, "velocity", _immutable(_coords(velocity, "velocity", self.dim)))
        if new._buf is None:
            _store(new, "center", _immutable(c))
        else:
            new._pack(c, new.velocity.tolist(), None if new.axis is None else new.axis.tolist())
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
    pack = _PACKERS.get(len(values))
    return struct.pack(f"{len(values)}d", *values) if pack is None else pack(*values)


_store = object.__setattr__  # a slot write without Obstacle.__setattr__'s copy and cache reset
_new_object = object.__new__
_frombuffer = np.frombuffer
_F64 = np.dtype(np.float64)
_ZEROS3 = [0.0, 0.0, 0.0]
_INT_EXACT = 2 ** 53  # ints up to this size are exact floats
_PUBLIC_SLOTS = Obstacle.__slots__[:8]  # the attributes; "_buf", "_row" and "_prow" are the packed floats
_PACKERS = {k: struct.Struct(f"{k}d").pack for k in (2, 3, 5, 7, 10)}  # the buffers' sizes
_PACK2, _PACK3 = _PACKERS[2], _PACKERS[3]


def _immutable(values: list) -> np.ndarray:
    """``values`` as a float64 array on an immutable ``bytes`` buffer (no write can reach it)."""
    return _frombuffer(_pack_doubles(values), _F64)


def _readonly_copy(arr: np.ndarray) -> np.ndarray:
    """A copy of ``arr`` that cannot be written: on an immutable buffer for a plain numeric array, else a
    copy with its write flag off."""
    if type(arr) is np.ndarray and arr.dtype.kind in "biufc":
        return _frombuffer(arr.tobytes(), arr.dtype).reshape(arr.shape)
    out = arr.copy()
    out.flags.writeable = False
    return out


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
