"""Barrier functions of the relative state, and their exact Lie derivatives.

Every barrier here is a function ``h(p, v; r)`` of

* ``p = c - p_v``: obstacle centre minus vehicle reference point, and
* ``v = c_dot - v_v``: obstacle velocity minus the vehicle point's velocity,

with ``r`` the enclosing radius.  A barrier supplies ``h``, ``dh/dp`` and
``dh/dv``; the Lie derivatives along ``x_dot = f(x) + g(x) u`` *with the
obstacle moving* (``c_ddot = 0``) follow from the model's
:class:`~c3bf.models.base.PointKinematics`
(``dp_v/dt = v_v + B_p u``, ``dv_v/dt = a_0 + B_v u``):

.. math::

    \\dot p = v - B_p u, \\qquad \\dot v = -a_0 - B_v u,

    L_f h = \\langle \\partial_p h, v\\rangle - \\langle \\partial_v h, a_0\\rangle, \\qquad
    L_g h = -\\partial_p h^T B_p - \\partial_v h^T B_v .

The obstacle-motion term ``<dh/dc, c_dot>`` is inside ``<dh/dp, v>`` because
``v`` contains ``c_dot``; the bicycle's beta term is ``-dh/dp^T B_p``.

Cylinders are handled by projection onto the plane normal to their axis,
``P = I - n n^T``: ``h(P p, P v)`` with ``dh/dp = P dh/dp'`` (section IV-C-2);
the plain ``c3bf`` barrier instead encloses a finite cylinder in a sphere.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, ClassVar, Sequence

import numpy as np

from c3bf._checks import Registry, non_negative_length
from c3bf.errors import C3BFInputError, UnsupportedObstacleError
from c3bf.geometry import Obstacle
from c3bf.models.base import Model

__all__ = [
    "rowdot",
    "speed_term",
    "speed_term_scalar",
    "Barrier",
    "LieDerivative",
    "LieBatch",
    "FLAG_LOW_SPEED",
    "FLAG_INSIDE",
    "FLAG_BOUNDARY_BAND",
    "FLAG_NO_INPUT",
    "FLAG_ENCLOSED",
    "flag_names",
    "register_barrier",
    "make_barrier",
    "available_barriers",
    "stack_obstacles",
    "ObstacleArrays",
]

#: ``|v| < LOW_SPEED`` : the cone direction is ill-defined; ``|v|`` is regularised.
FLAG_LOW_SPEED = 1
#: ``|p| <= r`` : the reference point is inside the inflated obstacle.
FLAG_INSIDE = 2
#: ``0 <= |p|^2 - r^2 < delta^2`` : tangent length taken from its conservative extension.
FLAG_BOUNDARY_BAND = 4
#: ``L_g h = 0`` : the input does not enter (relative degree > 1).
FLAG_NO_INPUT = 8
#: the barrier sees the obstacle through an enclosing sphere much larger than its cross-section
#: (a finite cylinder under a barrier that does not project it: :meth:`Barrier.encloses`)
FLAG_ENCLOSED = 16

_FLAG_NAMES = {
    FLAG_LOW_SPEED: "low_speed",
    FLAG_INSIDE: "inside",
    FLAG_BOUNDARY_BAND: "boundary_band",
    FLAG_NO_INPUT: "no_input",
    FLAG_ENCLOSED: "enclosed",
}

#: speed below which ``FLAG_LOW_SPEED`` is raised, m/s
LOW_SPEED = 1e-3
#: regularisation of ``|v|`` (:func:`speed_term`): ``|v| - eps <= psi <= |v|``, and ``psi = |v| - eps``
#: exactly for ``|v| >= (1 + REST_BLEND) eps``, m/s
SPEED_EPS = 1e-4
#: smoothing of the rest-start tilt, ``delta = SPEED_SOFT * a`` (:func:`speed_term`; slope at rest ``0.99875 e``)
SPEED_SOFT = 0.05
#: width of the blend from the tilted speed to ``|v| - eps``, in units of ``eps``:
#: ``eps <= |v| <= (1 + REST_BLEND) eps``
#: (2.1 mm/s; a narrower blend, 4 or 10, let a TurtleBot braking to rest chatter at the blend's edge: docs/validity.md)
REST_BLEND = 20.0
#: relative width of the band where the tangent length is extended, ``delta = BAND * r``
BAND = 0.02
#: ``|L_g h|`` below this (relative to the scale of ``dh/dx``) counts as zero
NO_INPUT_TOL = 1e-12


def rowdot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise inner product of two (K, d) arrays (written out for d = 2, 3: faster than einsum)."""
    d = a.shape[-1]
    if d == 2:
        return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]
    if d == 3:
        return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]
    return np.einsum("...d,...d->...", a, b)


def flag_names(flags: int) -> tuple[str, ...]:
    """Names of the bits set in ``flags``."""
    return tuple(name for bit, name in _FLAG_NAMES.items() if flags & bit)


def tangent_length(q: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Regularised tangent length ``s(q) ~ sqrt(q)``, ``q = |p|^2 - r^2``, and ``ds/dq``.

    * ``q >= delta^2``: ``s = sqrt(q)`` (exact);
    * ``0 <= q < delta^2``: ``s = delta (1 + t/2 - t^2/2)``, ``t = (q - delta^2)/delta^2``,
      which matches ``sqrt`` in value and slope at ``q = delta^2`` and satisfies
      ``s <= sqrt(q)`` (since ``(w-1)^2 (w+2) >= 0``), so ``h`` is never over-estimated;
    * ``q < 0`` (inside): the C1 linear continuation ``s = 1.5 q / delta < 0``.

    ``delta = BAND * r``.
    """
    delta = np.maximum(BAND * r, 1e-9)
    d2 = delta * delta
    s = np.sqrt(np.maximum(q, d2))
    ds = 0.5 / s
    near = q < d2
    if near.any():  # the band and the inside (rare): same formulas, evaluated where they apply
        qn, dn = q[near], delta[near] if np.ndim(delta) else delta
        d2n = dn * dn
        t = (qn - d2n) / d2n
        band = qn >= 0.0
        s[near] = np.where(band, dn * (1.0 + 0.5 * t - 0.5 * t * t), 1.5 * qn / dn)
        ds[near] = np.where(band, (0.5 - t) / dn, 1.5 / dn)
    return s, ds


def speed_term(
    p: np.ndarray, v: np.ndarray, r: np.ndarray, s: np.ndarray, ds: np.ndarray, eps: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Regularised speed ``psi(p, v) ~ |v|`` of the cone barriers, and its gradients (docs/validity.md,
    "Starting from rest").

    .. math::

        \\psi = (1 - \\lambda)\\,\\psi_0 + \\lambda\\,(\\|v\\| - \\varepsilon), \\qquad
        \\psi_0 = N_\\delta(v + a e) - N_\\delta(a e), \\quad N_\\delta(z) = \\sqrt{\\|z\\|^2 + \\delta^2},

        e = \\frac{-s\\, p + r\\, K p}{\\|p\\|^2}, \\quad K p = (-p_1, p_0[, 0]), \\quad
        a = \\frac{\\varepsilon}{1 + \\sqrt{1 + \\sigma^2}}, \\quad \\delta = \\sigma a, \\quad
        \\lambda = S\\Big(\\frac{\\|v\\| - \\varepsilon}{\\beta \\varepsilon}\\Big),\\
        S(x) = 3x^2 - 2x^3 \\text{ on } [0, 1],

    ``sigma = SPEED_SOFT``, ``beta = REST_BLEND``, ``s`` the (regularised) tangent length.  Outside the
    obstacle ``e`` is the unit direction of the relative velocity along the cone's right edge
    (``<p, e> = -s``; ``|e| = 1`` in the plane, ``<= 1`` in space), so at rest
    ``dh/dv = p + s psi_v = p + (1 + sigma^2)^(-1/2) s e`` is (almost) the normal of the cone's right
    tangent: the linearised constraint of a robot at rest admits starting directions up to the cone's
    right edge, instead of none.  Properties (proved in docs/validity.md): ``|v| - eps <= psi <= |v|``,
    ``psi(0) = 0``, C1, ``|psi_v| <= 1``, and ``psi = |v| - eps`` *exactly* (isotropic: exact symmetries of
    a scene are kept) for ``|v| >= (1 + beta) eps``.

    Parameters
    ----------
    p, v : ndarray (K, d)
        Relative position ``c - p_v`` (m) and velocity ``c_dot - v_v`` (m/s), d = 2 or 3.
    r, s, ds : ndarray (K,)
        Enclosing radius (m), tangent length ``s`` (m) and ``ds/dq`` (1/m) of :func:`tangent_length`.
    eps : float
        ``eps >= 0`` (m/s); ``eps = 0`` gives the exact ``|v|`` (``v != 0``).

    Returns
    -------
    psi : ndarray (K,)
    psi_p : ndarray (K, d)
        ``(1 - lambda) a J_e^T (u_1 - u_2)``, ``u_1 = (v + a e)/N_delta(v + a e)``, ``u_2 = a e/N_delta(a e)``,
        ``J_e^T y = (r K^T y - s y - 2 (s' <p, y> + <e, y>) p) / |p|^2``, ``s' = ds/dq``.
    psi_v : ndarray (K, d)
        ``(1 - lambda) u_1 + lambda v/|v| + (|v| - eps - psi_0) lambda' v/|v|``.
    """
    vv = rowdot(v, v)
    t = np.sqrt(vv)
    if eps == 0.0:
        return t, np.zeros_like(p), v / t[:, None]
    psi = t - eps
    psi_p = np.zeros_like(p)
    with np.errstate(invalid="ignore", divide="ignore"):
        psi_v = v / t[:, None]
    near = t < (1.0 + REST_BLEND) * eps
    if near.any():
        a = eps / (1.0 + math.sqrt(1.0 + SPEED_SOFT * SPEED_SOFT))
        dl = SPEED_SOFT * a
        d2 = dl * dl
        pn, vn, rn, sn, dsn, tn = p[near], v[near], r[near], s[near], ds[near], t[near]
        n2 = rowdot(pn, pn)
        inv = np.divide(1.0, n2, out=np.zeros_like(n2), where=n2 > 0.0)
        e = (-sn * inv)[:, None] * pn
        e[:, 0] -= rn * inv * pn[:, 1]
        e[:, 1] += rn * inv * pn[:, 0]
        ae = a * e
        w = vn + ae
        nw = np.sqrt(rowdot(w, w) + d2)
        ne = np.sqrt(rowdot(ae, ae) + d2)
        psi0 = nw - ne
        u1 = w / nw[:, None]
        y = u1 - ae / ne[:, None]  # u_1 - u_2
        g = (-sn)[:, None] * y  # J_e^T y |p|^2 = r K^T y - s y - 2 (s' <p, y> + <e, y>) p
        g[:, 0] += rn * y[:, 1]
        g[:, 1] -= rn * y[:, 0]
        g -= (2.0 * (dsn * rowdot(pn, y) + rowdot(e, y)))[:, None] * pn
        x = np.clip((tn - eps) / (REST_BLEND * eps), 0.0, 1.0)
        lam = x * x * (3.0 - 2.0 * x)
        dlam = 6.0 * x * (1.0 - x) / (REST_BLEND * eps)
        far = tn - eps
        psi[near] = psi0 + lam * (far - psi0)
        psi_p[near] = ((1.0 - lam) * a * inv)[:, None] * g
        with np.errstate(invalid="ignore", divide="ignore"):
            unit = np.where((lam > 0.0)[:, None], vn / tn[:, None], 0.0)
        psi_v[near] = (1.0 - lam)[:, None] * u1 + (lam + (far - psi0) * dlam)[:, None] * unit
    return psi, psi_p, psi_v


def speed_term_scalar(
    p: Sequence[float], v: Sequence[float], r: float, s: float, ds: float, eps: float
) -> tuple[float, list, list]:
    """:func:`speed_term` for one obstacle in Python floats (same branches, same formulas)."""
    d = len(p)
    t = math.sqrt(sum(b * b for b in v))
    if eps == 0.0:
        return t, [0.0] * d, [b / t for b in v]
    if t >= (1.0 + REST_BLEND) * eps:
        return t - eps, [0.0] * d, [b / t for b in v]
    a = eps / (1.0 + math.sqrt(1.0 + SPEED_SOFT * SPEED_SOFT))
    dl = SPEED_SOFT * a
    d2 = dl * dl
    n2 = sum(c * c for c in p)
    inv = 1.0 / n2 if n2 > 0.0 else 0.0
    e = [-s * inv * c for c in p]
    e[0] -= r * inv * p[1]
    e[1] += r * inv * p[0]
    ae = [a * c for c in e]
    w = [b + c for b, c in zip(v, ae)]
    nw = math.sqrt(sum(c * c for c in w) + d2)
    ne = math.sqrt(sum(c * c for c in ae) + d2)
    psi0 = nw - ne
    u1 = [c / nw for c in w]
    y = [c - f / ne for c, f in zip(u1, ae)]
    k = 2.0 * (ds * sum(c * f for c, f in zip(p, y)) + sum(c * f for c, f in zip(e, y)))
    g = [-s * c for c in y]  # J_e^T y |p|^2, in the operation order of speed_term
    g[0] += r * y[1]
    g[1] -= r * y[0]
    g = [c - k * f for c, f in zip(g, p)]
    x = min(max((t - eps) / (REST_BLEND * eps), 0.0), 1.0)
    lam = x * x * (3.0 - 2.0 * x)
    dlam = 6.0 * x * (1.0 - x) / (REST_BLEND * eps)
    far = t - eps
    cp = (1.0 - lam) * a * inv
    cu = lam + (far - psi0) * dlam
    unit = [b / t for b in v] if lam > 0.0 else [0.0] * d
    return (psi0 + lam * (far - psi0), [cp * c for c in g],
            [(1.0 - lam) * c + cu * b for c, b in zip(u1, unit)])


def tangent_length_scalar(q: float, r: float) -> tuple[float, float]:
    """:func:`tangent_length` for one obstacle, in Python floats (same branches, same formulas)."""
    delta = BAND * r
    if delta < 1e-9:
        delta = 1e-9
    d2 = delta * delta
    if q >= d2:
        s = math.sqrt(q)
        return s, 0.5 / s
    if q >= 0.0:
        t = (q - d2) / d2
        return delta * (1.0 + 0.5 * t - 0.5 * t * t), (0.5 - t) / delta
    return 1.5 * q / delta, 1.5 / delta


def defining_class(cls: type, name: str) -> type | None:
    """The first class in ``cls``'s MRO whose own namespace defines ``name``."""
    for c in cls.__mro__:
        if name in c.__dict__:
            return c
    return None


def paired(cls: type, slow: str, fast: str) -> bool:
    """Whether ``cls``'s ``fast`` method was written for the ``slow`` method it actually uses.

    A fast twin is trusted only when it is defined by the class that defines
    the reference method, or by a subclass of it; a subclass that overrides
    the reference method alone falls back to the reference path.
    """
    owner_slow, owner_fast = defining_class(cls, slow), defining_class(cls, fast)
    return owner_slow is not None and owner_fast is not None and issubclass(owner_fast, owner_slow)


@dataclass(frozen=True)
class ObstacleArrays:
    """Obstacles stacked for vectorised evaluation (N obstacles, dimension d)."""

    center: np.ndarray  # (N, d)
    velocity: np.ndarray  # (N, d)
    radius: np.ndarray  # (N,) enclosing radius r used by the barrier
    axes: np.ndarray  # (N, d) inflated semi-axes (ellipse barrier)
    projector: np.ndarray | None  # (N, d, d) or None when no obstacle is projected
    obstacles: tuple[Obstacle, ...] = field(default=())
    enclosed: np.ndarray | None = None  # (N,) bool: Barrier.encloses(obstacle); None when none is

    @property
    def count(self) -> int:
        return int(self.center.shape[0])


def stack_obstacles(
    obstacles: Sequence[Obstacle],
    dim: int,
    robot_radius: float,
    margin: float,
    barrier: "Barrier",
) -> ObstacleArrays:
    """Validate and stack obstacles for ``barrier`` in a ``dim``-D workspace."""
    if isinstance(obstacles, Obstacle):
        obstacles = (obstacles,)
    n = len(obstacles)
    C = np.empty((n, dim))
    V = np.empty((n, dim))
    R = np.empty(n)
    A = np.empty((n, dim))
    proj = None
    enclosed = None
    for i, ob in enumerate(obstacles):
        if not isinstance(ob, Obstacle):
            raise C3BFInputError(f"obstacle {i}: expected a c3bf.Obstacle, got {type(ob).__name__}")
        if ob.dim != dim:
            raise UnsupportedObstacleError(
                f"barrier {barrier.name!r}: obstacle {i} is a {ob.dim}D {ob.kind}, expected a {dim}D obstacle "
                f"({'circle or ellipse' if dim == 2 else 'sphere, ellipsoid or cylinder'}) for this model"
            )
        if not (np.all(np.isfinite(ob.center)) and np.all(np.isfinite(ob.velocity))):
            raise C3BFInputError(
                f"obstacle {i}: expected a finite center and velocity, got center={np.asarray(ob.center).tolist()} "
                f"velocity={np.asarray(ob.velocity).tolist()}"
            )
        projected = barrier.projects(ob)
        C[i] = ob.center
        V[i] = ob.velocity
        R[i] = ob.enclosing_radius(robot_radius, margin, projected=projected)
        if not math.isfinite(R[i]):
            raise UnsupportedObstacleError(
                f"barrier {barrier.name!r}: obstacle {i} is a cylinder of unbounded height, which no sphere "
                "encloses; expected a finite height, or use barrier 'c3bf-projection'"
            )
        A[i] = ob.axes + robot_radius + margin
        if barrier.encloses(ob):
            if enclosed is None:
                enclosed = np.zeros(n, dtype=bool)
            enclosed[i] = True
        if projected:
            if proj is None:
                proj = np.broadcast_to(np.eye(dim), (n, dim, dim)).copy()
            proj[i] = np.eye(dim) - np.outer(ob.axis, ob.axis)
    return ObstacleArrays(C, V, R, A, proj, tuple(obstacles), enclosed)


@dataclass(frozen=True)
class LieBatch:
    """Barrier values and Lie derivatives for N obstacles at one state.

    Attributes
    ----------
    h, Lf_h : ndarray, shape (N,)
    Lg_h : ndarray, shape (N, m)
    flags : ndarray of int, shape (N,)
    dh_dp, dh_dv : ndarray, shape (N, d)
        Partial derivatives of ``h`` in ``p`` and ``v`` (after projection).
    p, v : ndarray, shape (N, d)
        Relative position and velocity (before projection).
    r : ndarray, shape (N,)
        Enclosing radius used.
    """

    h: np.ndarray
    Lf_h: np.ndarray
    Lg_h: np.ndarray
    flags: np.ndarray
    dh_dp: np.ndarray
    dh_dv: np.ndarray
    p: np.ndarray
    v: np.ndarray
    r: np.ndarray


@dataclass(frozen=True)
class LieDerivative:
    """``h``, ``L_f h`` and ``L_g h`` for one obstacle.

    ``d/dt h == Lf_h + Lg_h @ u`` along ``x_dot = f(x) + g(x) u`` with the
    obstacle moving at constant velocity.
    """

    h: float
    Lf_h: float
    Lg_h: np.ndarray
    flags: tuple[str, ...]
    dh_dp: np.ndarray
    dh_dv: np.ndarray
    p: np.ndarray
    v: np.ndarray
    r: float


class Barrier:
    """Base class. Subclasses implement :meth:`value_and_grad`.

    Parameters are keyword options of the concrete barrier.
    """

    name: ClassVar[str] = ""
    #: obstacles of these kinds are projected along their axis
    project_kinds: ClassVar[tuple[str, ...]] = ("cylinder",)
    #: workspace dimensions of the models the barrier is meant for (a filter refuses the others)
    workspace_dims: ClassVar[tuple[int, ...]] = (2, 3)
    #: uses the velocity (first-order cone barriers); False for the ellipse CBF
    uses_velocity: ClassVar[bool] = True

    def projects(self, obstacle: Obstacle) -> bool:
        """Whether ``obstacle`` is handled in the plane normal to its axis."""
        return obstacle.kind in self.project_kinds

    def encloses(self, obstacle: Obstacle) -> bool:
        """Whether the barrier sees ``obstacle`` only through a sphere enclosing a different shape.

        True for a cylinder the barrier does not project: it keeps the robot out of the sphere
        of radius ``sqrt(R^2 + (H/2)^2)`` (:meth:`~c3bf.geometry.Obstacle.enclosing_radius`),
        which for a long pole is far wider than the pole (issue 9 item 6).  Reported as the
        per-obstacle flag ``"enclosed"`` (:data:`FLAG_ENCLOSED`); ``c3bf-projection`` handles
        such obstacles exactly.
        """
        return obstacle.kind == "cylinder" and not self.projects(obstacle)

    def relative_degree(self, model: Model) -> int:
        """1 when the input enters ``dh/dt``; 2 for position-only barriers on acceleration models."""
        return 1 if (self.uses_velocity or model.input_in_velocity) else 2

    #: the scalar twin needs the inflated semi-axes (ellipse barrier)
    scalar_needs_axes: ClassVar[bool] = False

    def value_and_grad(
        self, p: np.ndarray, v: np.ndarray, r: np.ndarray, axes: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``h``, ``dh/dp``, ``dh/dv`` and flags for stacked ``p, v`` of shape (N, d)."""
        raise NotImplementedError

    def scalar_value_and_grad(
        self, p: list, v: list, r: float, axes: list | None
    ) -> tuple[float, list, list, int]:
        """:meth:`value_and_grad` for one obstacle in plain Python floats (fast path).

        ``p``, ``v`` (and ``axes``) are lists of ``d`` floats; returns ``h``,
        ``dh/dp``, ``dh/dv`` (lists) and the flag bits.  Optional: a barrier
        without it is evaluated through the vectorised reference path.
        """
        raise NotImplementedError

    def fast_kernel(self) -> Callable | None:
        """The bound :meth:`scalar_value_and_grad` if it may replace the reference path, else None.

        Requires the scalar twin to belong to the class (or a subclass of the
        class) defining :meth:`value_and_grad`, and :meth:`lie_batch` and
        :meth:`projects` not to be overridden.
        """
        cls = type(self)
        if defining_class(cls, "lie_batch") is not Barrier or defining_class(cls, "projects") is not Barrier:
            return None
        if defining_class(cls, "scalar_value_and_grad") is Barrier or not paired(
            cls, "value_and_grad", "scalar_value_and_grad"
        ):
            return None
        return self.scalar_value_and_grad

    # ------------------------------------------------------------------
    def lie_batch(
        self,
        model: Model,
        x: np.ndarray,
        obstacles: ObstacleArrays,
    ) -> LieBatch:
        """Vectorised ``h, L_f h, L_g h`` over stacked obstacles (see module docstring)."""
        pk = model.point(x)
        p = obstacles.center - pk.position
        v = obstacles.velocity - pk.velocity
        P = obstacles.projector
        if P is None:
            h, hp, hv, flags = self.value_and_grad(p, v, obstacles.radius, obstacles.axes)
        else:
            pp = np.einsum("nij,nj->ni", P, p)
            vp = np.einsum("nij,nj->ni", P, v)
            h, hp, hv, flags = self.value_and_grad(pp, vp, obstacles.radius, obstacles.axes)
            hp = np.einsum("nij,nj->ni", P, hp)  # P symmetric
            hv = np.einsum("nij,nj->ni", P, hv)
        Lf = np.einsum("nd,nd->n", hp, v) - hv @ pk.accel_drift
        Lg = -(hv @ pk.accel_input)
        if pk.vel_input is not None:
            Lg = Lg - hp @ pk.vel_input
        scale = np.abs(hp).sum(axis=1) + np.abs(hv).sum(axis=1) + 1e-300
        no_input = np.abs(Lg).max(axis=1) <= NO_INPUT_TOL * scale
        flags = flags | np.where(no_input, FLAG_NO_INPUT, 0)
        if obstacles.enclosed is not None:
            flags = flags | np.where(obstacles.enclosed, FLAG_ENCLOSED, 0)
        return LieBatch(h, Lf, Lg, flags, hp, hv, p, v, obstacles.radius)

    def lie(
        self,
        model: Model,
        x: Any,
        obstacle: Obstacle,
        robot_radius: float | None = None,
        margin: float = 0.0,
    ) -> LieDerivative:
        """``h``, ``L_f h`` and ``L_g h`` of this barrier for one obstacle.

        Parameters
        ----------
        model : Model
        x : array_like, shape (n,)
        obstacle : Obstacle
        robot_radius : float, optional
            Vehicle enclosing radius ``w/2`` (default: the model's).
        margin : float
            Extra safety margin added to the enclosing radius, m.
        """
        x = model.check_state(x)
        rr = model.default_radius if robot_radius is None else check_radius(robot_radius, "robot_radius")
        arr = stack_obstacles([obstacle], model.dim, rr, check_radius(margin, "margin"), self)
        b = self.lie_batch(model, x, arr)
        return LieDerivative(
            float(b.h[0]),
            float(b.Lf_h[0]),
            b.Lg_h[0].copy(),
            flag_names(int(b.flags[0])),
            b.dh_dp[0],
            b.dh_dv[0],
            b.p[0],
            b.v[0],
            float(b.r[0]),
        )

    def __repr__(self) -> str:
        opts = ", ".join(f"{k}={v!r}" for k, v in vars(self).items() if not k.startswith("_"))
        return f"{type(self).__name__}({opts})"


_BARRIERS: Registry = Registry("barrier")
#: class decorator adding a barrier to the registry of :func:`make_barrier`
register_barrier = _BARRIERS.register
#: the sorted names accepted by :func:`make_barrier`
available_barriers = _BARRIERS.names
#: a finite, non-negative length (m) or a clear error
check_radius = non_negative_length


def make_barrier(name: str, **options: Any) -> Barrier:
    """Build a barrier by name: ``c3bf``, ``c3bf-projection``, ``c3bf-horizon``, ``hocbf``, ``ho-sqrt``, ``ellipse``."""
    cls = _BARRIERS.get(name)
    try:
        return cls(**options)
    except TypeError as exc:
        raise TypeError(f"barrier {name!r}: {exc}") from None
