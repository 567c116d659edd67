"""Collision-cone CBF (C3BF), paper eq. (11), and its projection variant, eq. (23).

.. math::

    h(p, v) = \\langle p, v\\rangle + \\|p\\|\\,\\|v\\|\\cos\\phi
            = \\langle p, v\\rangle + \\|v\\|\\sqrt{\\|p\\|^2 - r^2},

``h >= 0`` iff the relative velocity ``v`` does not point into the collision
cone of half-angle ``phi`` (``cos phi = sqrt(|p|^2 - r^2)/|p|``).  With
``s = sqrt(|p|^2 - r^2)`` (notes, section 1):

.. math::

    \\partial_p h = v + \\|v\\|\\, p / s, \\qquad \\partial_v h = p + s\\, v / \\|v\\| .

Singularities (documented treatment, flagged):

* ``|v| -> 0``: ``|v|`` is replaced by ``sqrt(|v|^2 + eps^2) - eps <= |v|``
  (``eps = 1e-4`` m/s), smooth, and never larger than the true ``h`` since ``s >= 0``;
  flag ``low_speed`` below 1 mm/s.
* ``|p| <= r`` and the thin band just outside: ``s`` from
  :func:`~c3bf.barriers.base.tangent_length` (never above the true ``s``,
  negative inside); flags ``boundary_band`` / ``inside``.
"""

from __future__ import annotations

import numpy as np

from c3bf.barriers.base import (
    FLAG_BOUNDARY_BAND,
    FLAG_INSIDE,
    FLAG_LOW_SPEED,
    LOW_SPEED,
    SPEED_EPS,
    BAND,
    Barrier,
    register_barrier,
    tangent_length,
)


def cone_terms(p: np.ndarray, v: np.ndarray, r: np.ndarray):
    """Shared pieces of the cone barriers: ``<p,v>``, ``s``, ``ds/dq``, |p|^2, |v|^2 and the flags."""
    pp = np.einsum("nd,nd->n", p, p)
    vv = np.einsum("nd,nd->n", v, v)
    pv = np.einsum("nd,nd->n", p, v)
    q = pp - r * r
    s, ds = tangent_length(q, r)
    delta = BAND * r
    flags = np.where(q <= 0.0, FLAG_INSIDE, np.where(q < delta * delta, FLAG_BOUNDARY_BAND, 0))
    flags = flags | np.where(vv < LOW_SPEED * LOW_SPEED, FLAG_LOW_SPEED, 0)
    return pv, s, ds, vv, flags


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
        root = np.sqrt(vv + SPEED_EPS * SPEED_EPS)
        speed = root - SPEED_EPS
        h = pv + speed * s
        hp = v + (2.0 * speed * ds)[:, None] * p
        hv = p + (s / root)[:, None] * v
        return h, hp, hv, flags


@register_barrier("c3bf-projection")
class ProjectionC3BF(CollisionConeCBF):
    """C3BF on the projection plane of long (cylindrical) obstacles, paper eq. (23).

    For a cylinder with unit axis ``n``, ``P = I - n n^T`` and
    ``h = h_c3bf(P p, P v)`` with ``r`` = cylinder radius + ``w/2`` + margin
    (its height is ignored: the cylinder is treated as unbounded). Other 3D
    obstacles in the same list get the ordinary 3D cone.
    """

    project_kinds = ("cylinder",)
