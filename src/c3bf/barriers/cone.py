"""Collision-cone CBF (C3BF), paper eq. (11), and its projection variant, eq. (23).

.. math::

    h(p, v) = \\langle p, v\\rangle + \\|p\\|\\,\\|v\\|\\cos\\phi
            = \\langle p, v\\rangle + \\|v\\|\\sqrt{\\|p\\|^2 - r^2},

``h >= 0`` iff the relative velocity ``v`` does not point into the collision
cone of half-angle ``phi`` (``cos phi = sqrt(|p|^2 - r^2)/|p|``).  With
``s = sqrt(|p|^2 - r^2)`` (notes, section 1):

.. math::

    \\partial_p h = v + \\|v\\|\\, p / s, \\qquad \\partial_v h = p + s\\, v / \\|v\\| .

(regularised: ``partial_p h = v + 2 psi s' p + s psi_p``, ``partial_v h = p + s psi_v``.)

Singularities (documented treatment, flagged):

* ``|v| -> 0``: ``|v|`` is replaced by ``psi`` of :func:`~c3bf.barriers.base.speed_term`
  (``eps = 1e-4`` m/s): ``|v| - eps <= psi <= |v|``, C1, ``psi = |v| - eps`` exactly for
  ``|v| >= 21 eps``, and near rest tilted so that ``dh/dv ~ p + s e`` at ``v = 0`` is the normal of
  the cone's right tangent: a robot at rest may start in a direction outside the cone instead of
  being frozen (docs/validity.md, "Starting from rest"); never larger than the true ``h`` since
  ``s >= 0``; flag ``low_speed`` below 1 mm/s.
* ``|p| <= r`` and the thin band just outside: ``s`` from
  :func:`~c3bf.barriers.base.tangent_length` (never above the true ``s``,
  negative inside); flags ``boundary_band`` / ``inside``.
"""

from __future__ import annotations

import math

import numpy as np

from c3bf.barriers.base import (
    FLAG_BOUNDARY_BAND,
    FLAG_INSIDE,
    FLAG_LOW_SPEED,
    LOW_SPEED,
    REST_BLEND,
    SPEED_EPS,
    BAND,
    Barrier,
    register_barrier,
    rowdot,
    speed_term,
    speed_term_scalar,
    tangent_length,
    tangent_length_scalar,
)


def cone_terms(p: np.ndarray, v: np.ndarray, r: np.ndarray):
    """Shared pieces of the cone barriers: ``<p,v>``, ``s``, ``ds/dq``, |p|^2, |v|^2 and the flags."""
    pp = rowdot(p, p)
    vv = rowdot(v, v)
    pv = rowdot(p, v)
    q = pp - r * r
    s, ds = tangent_length(q, r)
    delta = BAND * r
    flags = (vv < LOW_SPEED * LOW_SPEED).astype(np.int64)  # FLAG_LOW_SPEED == 1
    near = q < delta * delta
    if near.any():
        flags[near] |= np.where(q[near] <= 0.0, FLAG_INSIDE, FLAG_BOUNDARY_BAND)
    return pv, s, ds, vv, flags


def cone_terms_scalar(p: list, v: list, r: float):
    """:func:`cone_terms` for one obstacle in Python floats: ``<p,v>``, ``s``, ``ds/dq``, |p|^2, |v|^2, flags."""
    if len(p) == 2:
        p0, p1 = p
        v0, v1 = v
        pp = p0 * p0 + p1 * p1
        vv = v0 * v0 + v1 * v1
        pv = p0 * v0 + p1 * v1
    else:
        p0, p1, p2 = p
        v0, v1, v2 = v
        pp = p0 * p0 + p1 * p1 + p2 * p2
        vv = v0 * v0 + v1 * v1 + v2 * v2
        pv = p0 * v0 + p1 * v1 + p2 * v2
    q = pp - r * r
    s, ds = tangent_length_scalar(q, r)
    delta = BAND * r
    flags = FLAG_INSIDE if q <= 0.0 else (FLAG_BOUNDARY_BAND if q < delta * delta else 0)
    if vv < LOW_SPEED * LOW_SPEED:
        flags |= FLAG_LOW_SPEED
    return pv, s, ds, vv, pp, flags


@register_barrier("c3bf")
class CollisionConeCBF(Barrier):
    """Collision-cone CBF (see module docstring).

    Planar for 2D models, the 3D cone for the quadrotor and ``point3d``;
    spheres, ellipsoids and finite cylinders are enclosed in a sphere of radius
    ``max semi-axis + w/2 + margin`` (paper's "3D CBF").
    """

    project_kinds = ()

    def value_and_grad(self, p, v, r, axes):
        pv, s, ds, vv, flags = cone_terms(p, v, r)
        speed, speed_p, speed_v = speed_term(p, v, r, s, ds, SPEED_EPS)
        h = pv + speed * s
        hp = v + ((2.0 * speed * ds)[:, None] * p + s[:, None] * speed_p)
        hv = p + s[:, None] * speed_v
        return h, hp, hv, flags

    def scalar_value_and_grad(self, p, v, r, axes):
        pv, s, ds, vv, _pp, flags = cone_terms_scalar(p, v, r)
        eps = SPEED_EPS
        t = math.sqrt(vv)
        if eps > 0.0 and t >= (1.0 + REST_BLEND) * eps:  # away from rest (hot path): psi = |v| - eps
            speed = t - eps
            kp = 2.0 * speed * ds
            if len(p) == 2:
                p0, p1 = p
                v0, v1 = v
                return (pv + speed * s, (v0 + kp * p0, v1 + kp * p1), (p0 + s * (v0 / t), p1 + s * (v1 / t)),
                        flags)
            p0, p1, p2 = p
            v0, v1, v2 = v
            return (
                pv + speed * s,
                (v0 + kp * p0, v1 + kp * p1, v2 + kp * p2),
                (p0 + s * (v0 / t), p1 + s * (v1 / t), p2 + s * (v2 / t)),
                flags,
            )
        speed, sp, sv = speed_term_scalar(p, v, r, s, ds, eps)
        kp = 2.0 * speed * ds
        return (
            pv + speed * s,
            tuple(b + (kp * a + s * c) for a, b, c in zip(p, v, sp)),
            tuple(a + s * c for a, c in zip(p, sv)),
            flags,
        )


@register_barrier("c3bf-projection")
class ProjectionC3BF(CollisionConeCBF):
    """C3BF on the projection plane of long (cylindrical) obstacles, paper eq. (23).

    For a cylinder with unit axis ``n``, ``P = I - n n^T`` and
    ``h = h_c3bf(P p, P v)`` with ``r`` = cylinder radius + ``w/2`` + margin
    (its height is ignored: the cylinder is treated as unbounded). Other 3D
    obstacles in the same list get the ordinary 3D cone.  A filter on a 2D
    model refuses this barrier at construction (use ``c3bf``).
    """

    project_kinds = ("cylinder",)
    #: only cylinders are projected, and they exist in 3D only: on a planar robot the barrier would be
    #: plain ``c3bf`` under another name, so a filter refuses it (issue 9 item 6)
    workspace_dims = (3,)
