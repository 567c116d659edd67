"""First-order ellipse CBF, paper eq. (7) — a baseline that is *not* a valid CBF for acceleration models.

.. math:: h = \\sum_i \\left(\\frac{c_i - p_{v,i}}{A_i}\\right)^2 - 1,

with the semi-axes inflated, ``A_i = a_i + w/2 + margin``. ``dh/dv = 0``, so for
the unicycle, quadrotor and point masses ``L_g h = 0`` (relative degree 2):
the barrier reports it (flag ``no_input``, ``relative_degree(model) == 2``) and
the filter warns and reports an infeasible step whenever ``L_f h + gamma h < 0``.
For the small-slip bicycle ``beta`` enters through ``dp/dt`` (``L_g h != 0``).
"""

from __future__ import annotations

import numpy as np

from c3bf.barriers.base import FLAG_INSIDE, Barrier, register_barrier, rowdot


@register_barrier("ellipse")
class EllipseCBF(Barrier):
    """Ellipse / ellipsoid CBF (cylinders: the circle in their normal plane)."""

    uses_velocity = False

    def value_and_grad(self, p, v, r, axes):
        z = p / axes
        h = rowdot(z, z) - 1.0
        hp = 2.0 * z / axes
        hv = np.zeros_like(v)
        flags = np.where(h <= 0.0, FLAG_INSIDE, 0)
        return h, hp, hv, flags

    scalar_needs_axes = True

    def scalar_value_and_grad(self, p, v, r, axes):
        z = [a / b for a, b in zip(p, axes)]
        h = sum(e * e for e in z) - 1.0
        return h, [2.0 * e / b for e, b in zip(z, axes)], [0.0] * len(p), FLAG_INSIDE if h <= 0.0 else 0
