"""Higher-order baselines: the second-order HOCBF and the paper's ``ho-sqrt`` form.

``hocbf`` (Xiao & Belta style, relative degree 2, linear class-K gains): with
``b = |p|^2 - r^2``,

.. math::

    \\psi_1 = \\dot b + k_1 b = 2\\langle p, v\\rangle + k_1 (\\|p\\|^2 - r^2),
    \\qquad \\text{constraint: } \\dot\\psi_1 + k_2 \\psi_1 \\ge 0,

where ``k_2`` is the filter's ``gamma``.  ``lie.h`` is ``psi_1``.  For the
small-slip bicycle, ``b_dot`` also carries ``beta``; ``psi_1`` is built from the
drift part (``v`` from the heading velocity), as the paper's ``v_rel``.

``ho-sqrt`` (paper eq. 25): ``h = <p, v> + k sqrt(|p|^2 - r^2)``, a first-order
CBF; C3BF with ``|v|`` replaced by the constant ``k`` (m/s), which
over-estimates the cone at high relative speed.
"""

from __future__ import annotations

import numpy as np

from c3bf._checks import positive
from c3bf.barriers.base import Barrier, register_barrier, rowdot
from c3bf.barriers.cone import cone_terms, cone_terms_scalar


@register_barrier("hocbf")
class HOCBF(Barrier):
    """Second-order HOCBF; ``k1`` (1/s) is the gain of the first class-K function."""

    def __init__(self, k1: float = 1.0) -> None:
        self.k1 = positive(k1, "hocbf k1")

    def value_and_grad(self, p, v, r, axes):
        pv, s, ds, vv, flags = cone_terms(p, v, r)
        pp = rowdot(p, p)
        k1 = self.k1
        h = 2.0 * pv + k1 * (pp - r * r)
        hp = 2.0 * v + 2.0 * k1 * p
        hv = 2.0 * p
        return h, hp, hv, flags & ~np.int64(1)  # low speed is harmless here

    def scalar_value_and_grad(self, p, v, r, axes):
        pv, s, ds, vv, pp, flags = cone_terms_scalar(p, v, r)
        k1 = self.k1
        k2 = 2.0 * k1
        h = 2.0 * pv + k1 * (pp - r * r)
        return h, [2.0 * a + k2 * b for a, b in zip(v, p)], [2.0 * b for b in p], flags & ~1


@register_barrier("ho-sqrt")
class HOSqrtCBF(Barrier):
    """``h = <p, v> + k sqrt(|p|^2 - r^2)``; ``k`` (m/s) is the paper's constant ``gamma``."""

    def __init__(self, k: float = 1.0) -> None:
        self.k = positive(k, "ho-sqrt k")

    def value_and_grad(self, p, v, r, axes):
        pv, s, ds, vv, flags = cone_terms(p, v, r)
        h = pv + self.k * s
        hp = v + (2.0 * self.k * ds)[:, None] * p
        hv = p.copy()
        return h, hp, hv, flags & ~np.int64(1)

    def scalar_value_and_grad(self, p, v, r, axes):
        pv, s, ds, vv, _pp, flags = cone_terms_scalar(p, v, r)
        kp = 2.0 * self.k * ds
        return pv + self.k * s, [a + kp * b for a, b in zip(v, p)], list(p), flags & ~1
