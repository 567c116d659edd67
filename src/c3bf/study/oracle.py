"""Avoidability oracle: could *any* admissible input sequence have avoided the collision?

A barrier's crash on an encounter that no input could have avoided says nothing
against the barrier.  This module decides, for one encounter at a time, whether
some admissible input sequence keeps the robot clear of every obstacle over the
horizon, and gives a sound certificate for each definite answer.

Encounter
---------
A robot with state ``x_0`` (model ``M``: ``x_dot = F(x, u)``, the model's plant)
and ``K`` discs (spheres in 3D) with centres ``c_j(t) = c_j + c_dot_j t`` and true
radii ``r_j``; the robot's reference point ``p(x)`` (:meth:`Model.position`) with
radius ``R`` (``model.default_radius``) is clear of obstacle ``j`` when

.. math:: d_j(t) = \\lVert p(x(t)) - c_j(t) \\rVert - (r_j + R) > 0,

the clearance of :meth:`c3bf.geometry.Obstacle.clearance` used by the study.

Admissible inputs
-----------------
Piecewise constant at the control period ``T_c`` (a zero-order hold, as the
filter acts), inside the model's input box ``u_min <= u <= u_max`` and, when
``limits`` is set, keeping the model's state limits (:meth:`Model.limit_values`:
``-v_rev <= v <= v_max`` and ``|omega| <= omega_max`` for the unicycle,
``v_min <= v <= v_max`` for the car, ``|v| <= v_max`` for a point mass).  The
limited states of these models are integrators of an input (``v_dot = a``), so a
*governor* applied at each control instant, ``a <- clip(a, (v_lo - v)/T_c,
(v_hi - v)/T_c)`` (for a point mass the velocity ``v + a T_c`` projected onto
the ball ``|v| <= v_max``), keeps the state inside its limits over the whole
period (``v`` is affine in ``t`` within a period and the limit sets are convex).

Verdicts and their soundness
----------------------------
Quadrotor
---------
Its inputs are the four rotor thrusts in ``[0, f_max]`` (N); with ``limits`` an
admissible sequence also keeps ``|p_dot| <= v_max``, ``|phi|, |theta| <= tilt_max``
and ``|omega_z| <= yaw_rate_max`` (:meth:`Quadrotor.limit_defaults`).  The open
loop is unstable in attitude, so the search is over *velocity commands* ``c``
(piecewise constant, ``|c| <= 0.85 v_max`` with limits, 3 m/s without) fed to a
cascaded controller (:class:`_QuadWitness`, the gains of
:class:`c3bf.control.QuadrotorPD`, roll and pitch set points clipped to
``0.8 tilt_max``); the witness is the thrust sequence it applied, piecewise
constant at ``T_c = 0.02`` s, and is an admissible input sequence in its own
right.  Its limits are checked on the sampled states with the margins of
:data:`_QUAD_LIMIT_MARGINS` (the limited states are not integrators of an input,
so the governor argument below does not apply; the clearance is certified as for
every model).

``avoidable`` (sound up to RK4's integration error): a *witness* input sequence
found by search, re-simulated with the project's RK4
(:func:`c3bf.sim.integrate.rk4_step`) at ``T_c / substeps``, whose sampled
clearance stays above the Lipschitz bound of the gap between samples:
``min_k d(t_k) > L dt / 2`` with ``L`` the largest relative speed along the
witness (``|d_dot| <= |p_dot| + |c_dot_j|``), and whose states keep the limits.

``unavoidable`` (sound): a reachability certificate.  At some time ``t`` every
position the robot can reach lies inside one obstacle:

* point masses (input box ``|a_i| <= a_i^max``, independent axes): the reachable
  positions lie in the box ``p_0 + v_0 t +- a^max t^2 / 2``; a box is inside a
  ball iff its ``2^d`` corners are;
* quadrotor: ``p_ddot = -g e_3 + a`` with ``|a| <= a_T = 4 f_max / m``, so the
  centre of mass lies in the ball about ``p_0 + p_dot_0 t - g e_3 t^2 / 2`` of
  radius ``a_T t^2 / 2``, and (``|p_ddot| <= g + a_T``, with limits
  ``|p_dot| <= max(v_max, |p_dot_0|)``) in the ball about ``p_0`` of radius
  ``int_0^t s``; the reference point ``p + l R e_3`` adds ``2 l`` to both radii;
* unicycle and car: ``|p_dot| <= s(t)`` with ``s(t)`` the largest speed of the
  reference point reachable at ``t`` (``|v| + l |omega|`` for the unicycle's
  offset point, ``|v|`` for the car, each bounded by ``|v_0| + a^max t`` and,
  with limits, by the limit), so ``p(t)`` lies in the disc of radius
  ``rho(t) = int_0^t s`` about ``p_0``.

* planar models, tighter: the support values ``h_i(t)`` of the reachable positions
  in 32 directions (:func:`reachable_support`): the disc's, the point masses'
  box's and, for the unicycle, a bound that uses the heading (``theta`` can
  only have turned by ``int omega``, and the axle moves along it at a speed in
  ``[v_lo(t), v_hi(t)]``): early on the unicycle's reachable set is a thin
  sliver along its heading, not a disc; the polygon of the support lines is
  inside an obstacle when its vertices are.

The test ``||centre(t) - c_j(t)|| + rho(t) <= r_j + R`` (a ball), the corners'
(a box) and the vertices' (the polygon) are checked on a grid of ``t``; one hit
proves that every admissible sequence collides.  An encounter that starts in
overlap is unavoidable at ``t = 0``.

*Sweep* (planar models; run only when the candidates found no witness): a crowd
can be unavoidable although no one obstacle ever holds the reachable set.
:func:`sweep_certificate` propagates, on a grid of cells, an outer bound of the
positions of the trajectories that have not collided yet (dilated by the speed
bound, cut by the support polygon, minus the cells wholly inside an obstacle);
when it empties, every admissible sequence has collided.

``unknown``: neither a witness nor a certificate was found.

Search
------
1. *Candidates*, simulated together in one vectorised batch: every constant input
   from ``{u_min, 0, u_max}^m``; two-phase sequences (one of those for
   ``t_s in {0.5, 1, 2, 4}`` s, then another); and random piecewise-constant
   sequences on segments of ``segment_s`` (inputs at the bounds or uniform in
   the box).  Any candidate whose certified clearance is positive is a witness.
   The groups run cheapest first and the search stops at the first witness.
   Candidates that can no longer be witnesses (a sampled clearance <= 0, a
   limit broken) stop being simulated.
2. *Sweep* certificate (above), planar models.
3. *Refinement* of the best ``n_refine`` candidates (largest minimum clearance):
   L-BFGS-B (``scipy.optimize``) on the inputs of at most 16 segments (of
   ``max(segment_s, T / 16)``), inside the input box,
   maximising the soft minimum of the sampled clearances
   ``-1/beta log sum_k,j exp(-beta d_j(t_k))``, with gradients by forward
   differences computed as one batched simulation.

Everything is seeded: encounter ``i`` uses child ``i`` of ``SeedSequence(seed)``,
so results do not depend on chunking or workers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Iterable, Sequence

import numpy as np

from c3bf._checks import boolean, finite_vector, integer_at_least, positive
from c3bf.errors import C3BFInputError
from c3bf.models.base import Model, make_model
from c3bf.sim.integrate import rk4_step

__all__ = [
    "Encounter",
    "OracleVerdict",
    "OracleResult",
    "VERDICTS",
    "SUPPORTED_MODELS",
    "avoidable",
    "decide",
    "reachability_certificate",
    "sweep_certificate",
    "reachable_sets",
    "reachable_balls",
    "reachable_support",
    "known_answer_encounters",
    "oracle_error_rate",
]

#: the three answers of the oracle
VERDICTS = ("avoidable", "unavoidable", "unknown")
#: models the oracle knows the limits and reachable sets of
SUPPORTED_MODELS = ("point2d", "point3d", "unicycle", "bicycle", "quadrotor")
#: control period and RK4 steps per period of the study (c3bf.study.compare)
CONTROL_DT = 0.05
SUBSTEPS = 2
#: models whose default control period and RK4 steps differ (the quadrotor's 50 Hz attitude loop)
_TIMING = {"quadrotor": (0.02, 1)}
#: the quadrotor witness keeps its sampled states this far inside the limits: speed (m/s), tilt (rad),
#: yaw rate (rad/s) (its limits are not integrators of an input, so no governor makes them exact)
_QUAD_LIMIT_MARGINS = (0.02, 0.02, 0.1)
#: softmin sharpness of the refinement objective, 1/m
_BETA = 60.0
#: two-phase switch times of the candidate set, s
_SWITCH_TIMES = (0.5, 1.0, 2.0, 4.0)
#: survivor cells after which the sweep leaves its fine grid for the next, coarser one
_SWEEP_FINE_CELLS = 20_000
#: most segments of the refinement's inputs (longer segments over long horizons)
_MAX_REFINE_SEGMENTS = 16


@dataclass(frozen=True)
class Encounter:
    """One encounter: start state, constant-velocity obstacles and horizon.

    Attributes
    ----------
    x0 : ndarray, shape (n,)
        Initial state of the robot.
    centers, velocities : ndarray, shape (K, d)
        Obstacle centres at ``t = 0`` (m) and constant velocities (m/s).
    radii : ndarray, shape (K,)
        True obstacle radii (m); the robot's radius is added by the oracle.
    horizon_s : float
        Time over which a collision counts, s.
    """

    x0: np.ndarray
    centers: np.ndarray
    velocities: np.ndarray
    radii: np.ndarray
    horizon_s: float

    @classmethod
    def of(cls, item: Any, model: Model) -> "Encounter":
        """An :class:`Encounter` from itself or any object with the same attributes (a study ``Sample``)."""
        if isinstance(item, Encounter):
            enc = item
        else:
            try:
                enc = cls(item.x0, item.centers, item.velocities, item.radii, item.horizon_s)
            except AttributeError as exc:
                raise C3BFInputError(
                    "avoidable: expected encounters with x0, centers, velocities, radii and horizon_s "
                    f"(an Encounter or a study Sample), got {type(item).__name__}"
                ) from exc
        d = model.dim
        x0 = finite_vector(enc.x0, "encounter x0", model.n)
        C = np.asarray(enc.centers, dtype=float).reshape(-1, d) if np.size(enc.centers) else np.zeros((0, d))
        V = np.asarray(enc.velocities, dtype=float).reshape(-1, d) if np.size(enc.velocities) else np.zeros((0, d))
        R = np.asarray(enc.radii, dtype=float).reshape(-1)
        if not (C.shape == V.shape and C.shape[0] == R.shape[0]):
            raise C3BFInputError(
                f"encounter: expected centers and velocities (K, {d}) and radii (K,), "
                f"got {np.shape(enc.centers)}, {np.shape(enc.velocities)}, {np.shape(enc.radii)}"
            )
        if not (np.isfinite(C).all() and np.isfinite(V).all() and np.isfinite(R).all()) or (R < 0).any():
            raise C3BFInputError("encounter: expected finite centres and velocities and finite radii >= 0")
        T = positive(enc.horizon_s, "encounter horizon_s")
        return cls(x0, C, V, R, float(T))


@dataclass
class OracleVerdict:
    """The oracle's answer for one encounter.

    Attributes
    ----------
    verdict : str
        ``"avoidable"``, ``"unavoidable"`` or ``"unknown"``.
    reason : str
        How it was decided (``"candidate"``, ``"refined"``, ``"reachability"``,
        ``"start overlap"``, or why it is unknown).
    clearance : float
        Certified minimum clearance of the witness (avoidable), else the best
        sampled clearance found by the search, m.
    witness : ndarray or None, shape (N, m)
        The witness input of every control period (after the governor).
    certificate_time : float or None
        The time of the reachability certificate (unavoidable), s.
    evaluations : int
        Trajectories simulated.
    """

    verdict: str
    reason: str
    clearance: float
    witness: np.ndarray | None = None
    certificate_time: float | None = None
    evaluations: int = 0


@dataclass
class OracleResult:
    """Verdicts for a list of encounters (in order)."""

    verdicts: list[OracleVerdict] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.verdicts)

    def __getitem__(self, i: int) -> OracleVerdict:
        return self.verdicts[i]

    @property
    def labels(self) -> np.ndarray:
        """The verdict strings, shape (N,)."""
        return np.array([v.verdict for v in self.verdicts], dtype=object)

    @property
    def avoidable(self) -> np.ndarray:
        """Boolean mask of the encounters proven avoidable, shape (N,)."""
        return np.array([v.verdict == "avoidable" for v in self.verdicts], dtype=bool)

    @property
    def unavoidable(self) -> np.ndarray:
        """Boolean mask of the encounters proven unavoidable, shape (N,)."""
        return np.array([v.verdict == "unavoidable" for v in self.verdicts], dtype=bool)

    def counts(self) -> dict[str, int]:
        """Number of encounters per verdict."""
        labels = list(self.labels)
        return {v: labels.count(v) for v in VERDICTS}


# --------------------------------------------------------------------------- model facts


def _check_model(model: str | Model) -> Model:
    mdl = make_model(model) if isinstance(model, str) else model
    if not isinstance(mdl, Model):
        raise C3BFInputError(f"avoidable: expected a model name or Model, got {type(model).__name__}")
    if mdl.name not in SUPPORTED_MODELS:
        raise C3BFInputError(f"avoidable: expected a model among {SUPPORTED_MODELS}, got {mdl.name!r}")
    return mdl


def _timing(model: Model, control_dt: float | None, substeps: int | None) -> tuple[float, int]:
    """Control period and RK4 steps per period: the given ones, else the model's default (:data:`_TIMING`)."""
    dt0, sub0 = _TIMING.get(model.name, (CONTROL_DT, SUBSTEPS))
    dt = dt0 if control_dt is None else positive(control_dt, "avoidable control_dt")
    sub = sub0 if substeps is None else integer_at_least(substeps, 1, "avoidable substeps")
    return float(dt), int(sub)


def _limit_intervals(model: Model, limits: bool) -> list[tuple[int, int, float, float]]:
    """``(state index, input index, lo, hi)`` of every limited integrator state ``x_i_dot = u_j``."""
    if not limits:
        return []
    q = model.limit_values()
    if model.name == "unicycle":
        return [(3, 0, -q["v_rev"], q["v_max"]), (4, 1, -q["omega_max"], q["omega_max"])]
    if model.name == "bicycle":
        return [(3, 0, q["v_min"], q["v_max"])]
    return []


def _govern(model: Model, x: np.ndarray, u: np.ndarray, period: float, limits: bool) -> np.ndarray:
    """The input actually applied over one period: ``u`` clipped so the state limits hold (module docstring).

    ``x`` (B, n), ``u`` (B, m); returns (B, m) inside the input box.
    """
    lo_u, hi_u = model.u_min, model.u_max
    u = np.clip(u, lo_u, hi_u)
    if not limits:
        return u
    if model.name in ("point2d", "point3d"):
        d = model.dim
        vmax = model.limit_values()["v_max"]
        v = x[:, d:]
        v_next = v + period * u
        nrm = np.linalg.norm(v_next, axis=1, keepdims=True)
        scale = np.where(nrm > vmax, vmax / np.maximum(nrm, 1e-300), 1.0)
        return np.clip((v_next * scale - v) / period, lo_u, hi_u)
    u = u.copy()
    for i, j, lo, hi in _limit_intervals(model, limits):
        u[:, j] = np.clip(np.clip(u[:, j], (lo - x[:, i]) / period, (hi - x[:, i]) / period), lo_u[j], hi_u[j])
    return u


def _limits_ok(model: Model, x: np.ndarray, x0: np.ndarray, limits: bool, tol: float = 1e-9) -> np.ndarray:
    """Per row of ``x`` (B, n): within the limits (those the start ``x0`` was inside; a start above may only come down).

    The quadrotor's limits are checked with the margins :data:`_QUAD_LIMIT_MARGINS` (module docstring).
    """
    ok = np.ones(x.shape[0], dtype=bool)
    if not limits:
        return ok
    q = model.limit_values()
    if model.name in ("point2d", "point3d"):
        sp = np.linalg.norm(x[:, model.dim:], axis=1)
        bound = max(q["v_max"], float(np.linalg.norm(x0[model.dim:])))
        return sp <= bound * (1 + tol) + tol
    if model.name == "quadrotor":
        m_v, m_t, m_w = _QUAD_LIMIT_MARGINS
        sp = np.linalg.norm(x[:, 3:6], axis=1)
        ok &= sp <= max(q["v_max"] - m_v, float(np.linalg.norm(x0[3:6])) * (1 + tol) + tol)
        tilt = max(q["tilt_max"] - m_t, abs(float(x0[6])) + tol, abs(float(x0[7])) + tol)
        ok &= (np.abs(x[:, 6]) <= tilt) & (np.abs(x[:, 7]) <= tilt)
        return ok & (np.abs(x[:, 11]) <= max(q["yaw_rate_max"] - m_w, abs(float(x0[11])) + tol))
    for i, _j, lo, hi in _limit_intervals(model, limits):
        s = x[:, i]
        ok &= (s <= max(hi, float(x0[i])) + tol) & (s >= min(lo, float(x0[i])) - tol)
    return ok


class _QuadWitness:
    """Velocity-command controller of the quadrotor's witness search (module docstring, "Quadrotor").

    A command ``c`` (3,) in the box ``[-v_c, v_c]^3`` is scaled into the ball ``|c| <= v_c``; the outer loop
    ``a_d = k_v (c - p_dot)`` (horizontal part saturated at ``a_h``, vertical clipped to ``[-a_z, a_z]``) gives
    the force ``F = m (a_d + g e_3)`` and the attitude set point (:meth:`QuadrotorPD.attitude_command`, roll
    and pitch clipped to ``+-tilt_c``); the yaw is held at its start; the rotor thrusts come from
    :meth:`QuadrotorPD.attitude_thrusts` (clipped to the thrust box).
    """

    def __init__(self, model: Model, x0: np.ndarray, limits: bool) -> None:
        from c3bf.control import QuadrotorPD

        self.model = model
        self.pd = QuadrotorPD(model, x0, kind="velocity", velocity=np.zeros(3))
        q = model.limit_values()
        if limits:
            self.v_c, self.a_h, self.tilt_c = 0.85 * q["v_max"], 4.5, 0.8 * q["tilt_max"]
        else:
            self.v_c, self.a_h, self.tilt_c = 3.0, 8.0, 1.0
        self.a_z = 6.0
        self.psi0 = float(x0[8])

    def __call__(self, x: np.ndarray, cmd: np.ndarray) -> np.ndarray:
        from c3bf._math import wrap_angle

        n = np.linalg.norm(cmd, axis=1, keepdims=True)
        vc = cmd * np.minimum(1.0, self.v_c / np.maximum(n, 1e-300))
        a = self.pd.k_vel * (vc - x[:, 3:6])
        ah = np.hypot(a[:, 0], a[:, 1])
        a[:, :2] *= np.minimum(1.0, self.a_h / np.maximum(ah, 1e-300))[:, None]
        a[:, 2] = np.clip(a[:, 2], -self.a_z, self.a_z)
        F, phi_d, th_d = self.pd.attitude_command(a, x[:, 8])
        phi_d = np.clip(phi_d, -self.tilt_c, self.tilt_c)
        th_d = np.clip(th_d, -self.tilt_c, self.tilt_c)
        R = self.model.rotation(x)
        T = np.maximum(np.einsum("bi,bi->b", F, R[:, :, 2]), 0.0)
        yaw_acc = self.pd.k_yaw * wrap_angle(self.psi0 - x[:, 8]) - self.pd.k_yaw_rate * x[:, 11]
        return self.pd.attitude_thrusts(x, T, phi_d, th_d, yaw_acc)


# --------------------------------------------------------------------------- certificates


def _quad_accel(model: Model) -> tuple[float, float]:
    """Quadrotor: largest thrust acceleration ``a_T = 4 f_max / m`` and largest ``|p_ddot| <= g + a_T``, m/s^2."""
    p = model.params
    a_t = float(np.sum(model.u_max)) / p.mass
    return a_t, p.g + a_t


def reachable_sets(
    model: str | Model, x0: Any, t: Any, *, limits: bool = True
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Sound outer bounds of the positions reachable at times ``t`` from ``x0``.

    Every admissible input sequence (module docstring) keeps the reference point
    ``p(t)`` inside the disc (ball) of radius ``rho(t)`` about ``p(0)`` and, for
    the point masses, inside the box ``mid(t) +- half(t)``:

    * speed bound ``s(t)`` of ``|p_dot|``: ``|v_0| + a t`` capped, with limits, by
      ``max(v_lim, |v_0|)`` (``a`` the largest acceleration norm; for the
      unicycle ``s = s_v + l s_omega`` with each part bounded so);
      ``rho(t) = int_0^t s`` (a right Riemann sum of the nondecreasing ``s``,
      an upper bound);
    * quadrotor: the same for the centre of mass, ``|p_ddot| <= g + a_T``
      (``a_T = 4 f_max / m``) and, with limits, ``|p_dot| <= max(v_max, |p_dot(0)|)``;
      the reference point ``p + l R e_3`` adds at most ``2 l``:
      ``rho = int_0^t s + 2 l``;
    * point masses: ``p(t) = p_0 + v_0 t + int_0^t (t - tau) a(tau) dtau`` with
      every ``a_i`` in ``[a_i^min, a_i^max]``, so
      ``mid = p_0 + v_0 t + (a^max + a^min) t^2 / 4`` and ``half = (a^max - a^min) t^2 / 4``.

    Parameters
    ----------
    model : str or Model
    x0 : array_like, shape (n,)
    t : array_like, shape (T,)
        Increasing times from 0, s.
    limits : bool

    Returns
    -------
    rho : ndarray, shape (T,)
    mid, half : ndarray, shape (T, d), or None (models other than the point masses)
    """
    mdl = _check_model(model)
    x0 = finite_vector(x0, "reachable_sets x0", mdl.n)
    t = np.asarray(t, dtype=float).reshape(-1)
    amax = np.maximum(np.abs(mdl.u_min), np.abs(mdl.u_max))
    mid = half = None
    extra = 0.0
    if mdl.name in ("point2d", "point3d"):
        d = mdl.dim
        v0 = x0[d:]
        sp0 = float(np.linalg.norm(v0))
        s = sp0 + float(np.linalg.norm(amax)) * t
        if limits:
            s = np.minimum(s, max(mdl.limit_values()["v_max"], sp0))
        t2 = 0.25 * t[:, None] ** 2
        p0 = x0[:d]
        mid = p0[None] + t[:, None] * v0[None] + t2 * (mdl.u_max + mdl.u_min)[None]
        half = t2 * (mdl.u_max - mdl.u_min)[None]
    elif mdl.name == "quadrotor":
        sp0 = float(np.linalg.norm(x0[3:6]))
        s = sp0 + _quad_accel(mdl)[1] * t
        if limits:
            s = np.minimum(s, max(mdl.limit_values()["v_max"], sp0))
        extra = 2.0 * mdl.params.l
    else:
        v_abs = abs(float(x0[3]))
        s = v_abs + amax[0] * t
        if limits:
            q = mdl.limit_values()
            lim = max(q.get("v_max", 0.0), q.get("v_rev", 0.0), -q.get("v_min", 0.0))
            s = np.minimum(s, max(lim, v_abs))
        if mdl.name == "unicycle":
            w_abs = abs(float(x0[4]))
            s_w = w_abs + amax[1] * t
            if limits:
                s_w = np.minimum(s_w, max(mdl.limit_values()["omega_max"], w_abs))
            s = s + mdl.params.l * s_w
    rho = np.concatenate([[0.0], np.cumsum(np.diff(t) * s[1:])]) if t.size else t
    if extra and t.size:
        rho = rho + np.where(t > 0, extra, 0.0)
    return rho, mid, half


def reachable_balls(model: str | Model, x0: Any, t: Any, *, limits: bool = True) -> list[tuple[np.ndarray, np.ndarray]]:
    """Balls ``(centre (T, d), radius (T,))`` each holding every position reachable at the times ``t``.

    Always the ball ``|p - p(0)| <= rho(t)`` of :func:`reachable_sets`; for the
    quadrotor also the ball of the thrust bound: with ``p_ddot = -g e_3 + a``,
    ``|a| <= a_T``,

    .. math:: p(t) = p_0 + \\dot p_0 t - g e_3 t^2 / 2 + \\int_0^t (t - \\tau) a(\\tau) d\\tau,
              \\quad \\Big|\\int_0^t (t - \\tau) a\\, d\\tau\\Big| \\le a_T t^2 / 2,

    so the reference point lies in the ball about ``p_v(0) + p_dot(0) t - g e_3 t^2 / 2``
    of radius ``a_T t^2 / 2 + 2 l``.
    """
    mdl = _check_model(model)
    x0 = finite_vector(x0, "reachable_balls x0", mdl.n)
    t = np.asarray(t, dtype=float).reshape(-1)
    rho, _, _ = reachable_sets(mdl, x0, t, limits=limits)
    p0 = np.asarray(mdl.position(x0), dtype=float)
    balls = [(np.repeat(p0[None], t.size, axis=0), rho)]
    if mdl.name == "quadrotor":
        a_t = _quad_accel(mdl)[0]
        ctr = p0[None] + t[:, None] * x0[None, 3:6]
        ctr[:, 2] -= 0.5 * mdl.params.g * t**2
        balls.append((ctr, 0.5 * a_t * t**2 + np.where(t > 0, 2.0 * mdl.params.l, 0.0)))
    return balls


def _cos_range(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Largest and smallest ``cos`` over the angle intervals ``[a, b]`` (elementwise, ``a <= b``)."""
    two_pi = 2.0 * math.pi
    cmax = np.where(np.ceil(a / two_pi) <= np.floor(b / two_pi), 1.0, np.maximum(np.cos(a), np.cos(b)))
    cmin = np.where(np.ceil((a - math.pi) / two_pi) <= np.floor((b - math.pi) / two_pi), -1.0,
                    np.minimum(np.cos(a), np.cos(b)))
    wide = (b - a) >= two_pi
    return np.where(wide, 1.0, cmax), np.where(wide, -1.0, cmin)


def _rate_bounds(x0: float, rate: float, lo: float, hi: float, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of an integrator state ``s_dot = u``, ``|u| <= rate``, kept in ``[lo, hi]`` (or where it started)."""
    return (np.maximum(x0 - rate * t, min(lo, x0)), np.minimum(x0 + rate * t, max(hi, x0)))


def reachable_support(
    model: str | Model, x0: Any, t: Any, *, limits: bool = True, n_dirs: int = 32
) -> tuple[np.ndarray, np.ndarray]:
    """Support values of an outer bound of the reachable positions of a planar model (2D models only).

    For the unit directions ``n_i = (cos phi_i, sin phi_i)``, ``phi_i = 2 pi i / M``,
    returns ``h[k, i] >= sup n_i . (p(t_k) - p(0))`` over every admissible input
    sequence: the smallest of

    * ``rho(t)`` of :func:`reachable_sets` (its disc);
    * point masses: the box's support ``n . (mid - p_0) + |n| . half``;
    * unicycle (heading and speed limits used): with ``v`` in
      ``[v_lo(t), v_hi(t)]`` (``|v_dot| <= a^max``, kept in ``[-v_rev, v_max]``),
      ``omega`` in ``[w_lo(t), w_hi(t)]`` likewise and
      ``theta - theta_0 in [int w_lo, int w_hi]``, the axle ``c`` obeys
      ``n . c_dot = v cos(theta - phi)``, so on each grid interval
      ``[t_k, t_{k+1}]``

      .. math:: n \\cdot (c(t_{k+1}) - c(t_k)) \\le (t_{k+1} - t_k)
                \\max_{v \\in V_k,\\ \\theta \\in \\Theta_k} v \\cos(\\theta - \\phi),

      with ``V_k = [v_lo(t_{k+1}), v_hi(t_{k+1})]`` (``v_lo`` falls, ``v_hi`` rises) and
      ``Theta_k`` the hull of the heading bounds at both ends (``int w_lo`` is
      concave and ``int w_hi`` convex, so their extremes over the interval are at
      its ends; the integrals are bounded by right Riemann sums, below and above).
      The maximum of a bilinear ``v cos`` over the box ``V_k x cos(Theta_k)`` is at
      a corner.  The reference point ``p = c + l (cos theta, sin theta)`` adds
      ``l (max_{theta in Theta(t)} cos(theta - phi) - cos(theta_0 - phi))``.

    A convex set with support values ``h_i`` lies in the polygon of the vertices
    ``v_i`` where the lines ``n_i . v = h_i`` and ``n_{i+1} . v = h_{i+1}`` meet
    (for ``M >= 3``), so ``|p - o| <= max_i |p_0 + v_i - o|`` for every reachable ``p``
    (used by :func:`reachability_certificate`).

    Returns
    -------
    normals : ndarray, shape (M, 2)
    h : ndarray, shape (T, M)
    """
    mdl = _check_model(model)
    if mdl.dim != 2:
        raise C3BFInputError(f"reachable_support: expected a planar model, got {mdl.name!r} (dimension {mdl.dim})")
    x0 = finite_vector(x0, "reachable_support x0", mdl.n)
    t = np.asarray(t, dtype=float).reshape(-1)
    M = integer_at_least(n_dirs, 3, "reachable_support n_dirs")
    phi = 2.0 * math.pi * np.arange(M) / M
    nrm = np.stack([np.cos(phi), np.sin(phi)], axis=1)
    rho, mid, half = reachable_sets(mdl, x0, t, limits=limits)
    h = np.repeat(rho[:, None], M, axis=1)
    if mid is not None:
        p0 = x0[:2]
        h = np.minimum(h, (mid - p0[None]) @ nrm.T + half @ np.abs(nrm).T)
    if mdl.name == "unicycle" and t.size > 1:
        q = mdl.limit_values()
        big = math.inf
        v_lim = (-q["v_rev"], q["v_max"]) if limits else (-big, big)
        w_lim = (-q["omega_max"], q["omega_max"]) if limits else (-big, big)
        a_max = float(max(abs(mdl.u_min[0]), abs(mdl.u_max[0])))
        al_max = float(max(abs(mdl.u_min[1]), abs(mdl.u_max[1])))
        v_lo, v_hi = _rate_bounds(float(x0[3]), a_max, *v_lim, t)
        w_lo, w_hi = _rate_bounds(float(x0[4]), al_max, *w_lim, t)
        dt = np.diff(t)
        th_lo = np.concatenate([[0.0], np.cumsum(dt * w_lo[1:])])  # <= int w_lo (w_lo non-increasing)
        th_hi = np.concatenate([[0.0], np.cumsum(dt * w_hi[1:])])  # >= int w_hi (w_hi non-decreasing)
        rel = float(x0[2]) - phi  # theta_0 - phi_i, (M,)
        a_k = rel[None] + np.minimum(th_lo[:-1], th_lo[1:])[:, None]
        b_k = rel[None] + np.maximum(th_hi[:-1], th_hi[1:])[:, None]
        cmax, cmin = _cos_range(a_k, b_k)  # (T-1, M)
        vl, vh = v_lo[1:, None], v_hi[1:, None]
        rate = np.maximum(np.maximum(vh * cmax, vl * cmax), np.maximum(vh * cmin, vl * cmin))
        h_axle = np.concatenate([np.zeros((1, M)), np.cumsum(dt[:, None] * rate, axis=0)])
        cmax_t, _ = _cos_range(rel[None] + th_lo[:, None], rel[None] + th_hi[:, None])
        l = mdl.params.l
        h = np.minimum(h, h_axle + l * (cmax_t - np.cos(rel)[None]))
    return nrm, h


def _polygon_vertices(nrm: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Vertices (T, M, 2) where the lines ``n_i . v = h_i`` and ``n_{i+1} . v = h_{i+1}`` meet."""
    n1, n2 = nrm, np.roll(nrm, -1, axis=0)
    h1, h2 = h, np.roll(h, -1, axis=1)
    det = n1[:, 0] * n2[:, 1] - n1[:, 1] * n2[:, 0]  # sin of the angle step, > 0
    vx = (h1 * n2[None, :, 1] - h2 * n1[None, :, 1]) / det[None]
    vy = (n1[None, :, 0] * h2 - n2[None, :, 0] * h1) / det[None]
    return np.stack([vx, vy], axis=-1)


def reachability_certificate(
    model: str | Model, encounter: Any, *, limits: bool = True, n_times: int = 400
) -> float | None:
    """The first time at which every reachable position lies inside one obstacle, or None.

    Uses :func:`reachable_balls` and :func:`reachable_sets`: at a time ``t`` of a
    grid over the horizon, a ball ``|p - m(t)| <= rho(t)`` lies inside obstacle
    ``j`` when ``|m(t) - c_j(t)| + rho(t) <= r_j + R``; the point masses' box
    does when its ``2^d`` corners do (a ball is convex).  A returned time proves
    that every admissible input sequence collides.
    """
    mdl = _check_model(model)
    enc = Encounter.of(encounter, mdl)
    if enc.radii.shape[0] == 0:
        return None
    rt = enc.radii + mdl.default_radius
    t = np.linspace(0.0, enc.horizon_s, integer_at_least(n_times, 2, "reachability n_times"))
    ctr = enc.centers[None] + t[:, None, None] * enc.velocities[None]  # (T, K, d)
    inside = np.zeros(t.size, dtype=bool)
    for m_t, rho in reachable_balls(mdl, enc.x0, t, limits=limits):
        dist = np.linalg.norm(ctr - m_t[:, None, :], axis=-1)  # (T, K)
        inside |= ((dist + rho[:, None]) <= rt[None]).any(axis=1)
    _, mid, half = reachable_sets(mdl, enc.x0, t, limits=limits)
    if mid is not None:
        d = mdl.dim
        signs = np.array(np.meshgrid(*([[-1.0, 1.0]] * d), indexing="ij")).reshape(d, -1).T  # (2^d, d)
        corners = mid[:, None, :] + signs[None] * half[:, None, :]  # (T, 2^d, d)
        cd = np.linalg.norm(corners[:, :, None, :] - ctr[:, None, :, :], axis=-1)  # (T, 2^d, K)
        inside |= (cd <= rt[None, None, :]).all(axis=1).any(axis=1)
    if mdl.dim == 2:
        nrm, h = reachable_support(mdl, enc.x0, t, limits=limits)
        verts = np.asarray(mdl.position(enc.x0), dtype=float)[None, None] + _polygon_vertices(nrm, h)  # (T, M, 2)
        vd = np.linalg.norm(verts[:, :, None, :] - ctr[:, None, :, :], axis=-1)  # (T, M, K)
        inside |= (vd.max(axis=1) <= rt[None]).any(axis=1)
    hit = np.flatnonzero(inside)
    return float(t[hit[0]]) if hit.size else None


def _has_free_cell(rel: np.ndarray, dist: np.ndarray, ctr: np.ndarray, rt: np.ndarray, grow: np.ndarray,
                   margin: float, n_try: int = 8) -> bool:
    """Whether one of the ``n_try`` cells farthest from the obstacles (centres ``rel`` (n, 2), distances ``dist``
    (n, K)) keeps its reach disc (radius ``grow`` (T,) + ``margin``) clear of every obstacle at the future times
    (centres ``ctr`` (T, K, 2) relative to the same origin): then that cell's survivors are never all removed."""
    if rel.shape[0] == 0 or ctr.shape[0] == 0:
        return False
    score = (dist - rt[None]).min(axis=1)
    pick = np.argsort(-score)[:n_try]
    d = np.linalg.norm(rel[pick][:, None, None, :] - ctr[None], axis=-1) - rt[None, None]  # (n_try, T, K)
    return bool(((d.min(axis=2) - grow[None] - margin) > 0.0).all(axis=1).any())


def sweep_certificate(
    model: str | Model, encounter: Any, *, limits: bool = True, cell: float | None = None,
    window: Sequence[float] = (3.0, 8.0),
) -> float | None:
    """A time by which every admissible input sequence has collided with *some* obstacle, or None (2D models).

    Propagates an outer bound of the positions of the trajectories that have not
    collided yet, on a grid of cells of side ``cell`` (half-diagonal ``delta``)
    centred on ``p_0``, at times ``t_k``:

    * ``S_0`` is the cell of ``p_0``;
    * over ``[t_k, t_{k+1}]`` the reference point moves at most
      ``rho(t_{k+1}) - rho(t_k)`` (:func:`reachable_sets`, ``s`` non-decreasing), so a
      survivor at ``t_{k+1}`` lies in a cell whose centre is within
      ``rho(t_{k+1}) - rho(t_k) + 2 delta`` of a centre of ``S_k`` (a point is within
      ``delta`` of its cell's centre);
    * it also lies in the polygon of :func:`reachable_support` at ``t_{k+1}``, so its
      cell's centre satisfies every ``n_i . (c - p_0) <= h_i + delta``;
    * a cell whose centre lies ``delta`` or more inside an obstacle at ``t_{k+1}``
      is wholly inside it: no survivor is there.

    ``S_{k+1}`` keeps the cells passing all three tests.  If it is empty, every
    admissible sequence has collided by ``t_{k+1}``.  The propagation gives up
    (None) when ``S_k`` reaches the edge of the window, after the last time an
    obstacle is within the window, when a cell of ``S_k`` can no longer be
    reached by any obstacle, or at the horizon.  The grid is tried for each
    half-width of ``window`` (m) in turn, the next only when the last reached its
    edge or (all but the last) held more than 20 000 cells: the first with cells of ``min(0.02, min_j (r_j + R) / 8)`` m (or
    ``cell``), each further one with at most 401 x 401 cells; a time step moves
    the reference point at most six cells, and it and any obstacle together at most
    half the smallest ``r_j + R``.
    """
    mdl = _check_model(model)
    if mdl.dim != 2:
        raise C3BFInputError(f"sweep_certificate: expected a planar model, got {mdl.name!r}")
    enc = Encounter.of(encounter, mdl)
    if enc.radii.shape[0] == 0:
        return None
    rt = enc.radii + mdl.default_radius
    dc = positive(cell, "sweep_certificate cell") if cell is not None else min(0.02, float(rt.min()) / 8.0)
    for i, w in enumerate(window):
        w = positive(w, "sweep_certificate window")
        last = i == len(window) - 1
        t_hit, edge = _sweep(mdl, enc, limits, dc if i == 0 else max(dc, w / 200.0), w, None,
                             max_cells=None if last else _SWEEP_FINE_CELLS)
        if t_hit is not None or not edge:
            return t_hit
    return None


def _sweep(mdl: Model, enc: Encounter, limits: bool, dc: float, window: float,
           trace: list | None, max_cells: int | None = None) -> tuple[float | None, bool]:
    """:func:`sweep_certificate`'s propagation on one grid: (time or None, whether it gave up at the window's edge
    or at ``max_cells`` survivor cells, when a coarser grid may still decide).

    ``trace`` (a list) receives ``(t_k, cell centres (n, 2), delta)`` of every step.
    """
    from scipy.ndimage import distance_transform_edt

    rt = enc.radii + mdl.default_radius
    delta = dc / math.sqrt(2.0)
    p0 = np.asarray(mdl.position(enc.x0), dtype=float)
    # time grid: at most six cells of motion per step at the largest speed, and the robot and an obstacle
    # together move at most half the thinnest obstacle's radius (else survivors tunnel through it)
    T = enc.horizon_s
    fine = np.linspace(0.0, T, 4001)
    rho_f = reachable_sets(mdl, enc.x0, fine, limits=limits)[0]
    s_max = max(float(np.max(np.diff(rho_f) / np.diff(fine))), 1e-6)
    v_obs = float(np.linalg.norm(enc.velocities, axis=1).max())
    step = min(6.0 * dc / s_max, 0.5 * float(rt.min()) / (s_max + v_obs))
    n_steps = int(min(4000, max(8, math.ceil(T / step))))
    t = np.linspace(0.0, T, n_steps + 1)
    rho = reachable_sets(mdl, enc.x0, t, limits=limits)[0]
    nrm, h = reachable_support(mdl, enc.x0, t, limits=limits)
    W = int(math.ceil(min(window, float(rho[-1]) + 2 * dc) / dc))
    n = 2 * W + 1
    # last time any obstacle comes within the window (plus its radius), on the grid
    ctr = enc.centers[None] + t[:, None, None] * enc.velocities[None]  # (T, K, 2)
    near = (np.abs(ctr - p0[None, None]).max(axis=-1) <= (W + 1) * dc + rt[None]).any(axis=1)
    if not near.any():
        return None, False
    k_last = int(np.flatnonzero(near)[-1])
    S = np.zeros((n, n), dtype=bool)
    S[W, W] = True
    lo_i, hi_i, lo_j, hi_j = W, W, W, W  # bounding box of S (inclusive)
    for k in range(min(k_last, n_steps)):
        r = (rho[k + 1] - rho[k] + 2.0 * delta) / dc  # dilation radius, cells
        g = int(math.ceil(r)) + 1
        a0, a1, b0, b1 = lo_i - g, hi_i + g, lo_j - g, hi_j + g
        if a0 < 0 or b0 < 0 or a1 >= n or b1 >= n:
            return None, True
        sub = S[a0:a1 + 1, b0:b1 + 1]
        ci, cj = np.nonzero(distance_transform_edt(~sub) <= r)  # the dilation's cells
        rel = np.stack([(ci + a0 - W) * dc, (cj + b0 - W) * dc], axis=1)  # their centres - p0, (n_c, 2)
        keep = (rel @ nrm.T <= h[k + 1][None] + delta).all(axis=1)
        ci, cj, rel = ci[keep], cj[keep], rel[keep]
        dist = np.linalg.norm(rel[:, None, :] + (p0 - ctr[k + 1])[None], axis=-1)  # (n_c, K)
        keep = ~(dist <= (rt - delta)[None]).any(axis=1)
        ci, cj, rel, dist = ci[keep], cj[keep], rel[keep], dist[keep]
        sub[:] = False
        sub[ci, cj] = True
        if trace is not None:
            trace.append((float(t[k + 1]), p0[None] + rel, delta))
        if ci.size == 0:
            return float(t[k + 1]), False
        if max_cells is not None and ci.size > max_cells:
            return None, True
        lo_i, hi_i = int(ci.min()) + a0, int(ci.max()) + a0
        lo_j, hi_j = int(cj.min()) + b0, int(cj.max()) + b0
        if k % 5 == 4 and _has_free_cell(rel, dist, ctr[k + 1:] - p0[None, None], rt, rho[k + 1:] - rho[k + 1],
                                         delta + 0.5 * (s_max + v_obs) * (t[1] - t[0])):
            return None, False  # a survivor cell no obstacle can reach again: S never empties
        # cells of S outside the sub-window are unchanged (they were empty: the sub-window holds S's box)
    return None, False


# --------------------------------------------------------------------------- simulation


class _Problem:
    """One encounter prepared for batched simulation of command sequences.

    The search variables are *commands* in the box ``cmd_lo <= c <= cmd_hi``: the
    model's inputs (governed, :func:`_govern`) for the planar models and point
    masses, the velocity commands of :class:`_QuadWitness` for the quadrotor.
    """

    def __init__(self, model: Model, enc: Encounter, limits: bool, control_dt: float, substeps: int) -> None:
        self.model, self.enc, self.limits = model, enc, limits
        self.dt, self.substeps = control_dt, substeps
        self.N = max(1, int(math.ceil(enc.horizon_s / control_dt - 1e-9)))
        self.dyn = model.plant().dynamics
        self.rt = enc.radii + model.default_radius
        self.vmax_obs = float(np.linalg.norm(enc.velocities, axis=1).max()) if enc.radii.size else 0.0
        if model.name == "quadrotor":
            self.quad: _QuadWitness | None = _QuadWitness(model, enc.x0, limits)
            self.cmd_lo, self.cmd_hi = -self.quad.v_c * np.ones(3), self.quad.v_c * np.ones(3)
        else:
            self.quad = None
            self.cmd_lo, self.cmd_hi = model.u_min.astype(float), model.u_max.astype(float)
        self.mc = self.cmd_lo.size

    def apply(self, x: np.ndarray, cmd: np.ndarray) -> np.ndarray:
        """The model input (B, m) applied over the next period at states ``x`` (B, n) for commands (B, mc)."""
        if self.quad is not None:
            return self.quad(x, np.clip(cmd, self.cmd_lo, self.cmd_hi))
        return _govern(self.model, x, cmd, self.dt, self.limits)

    def rollout(self, U: np.ndarray, prune: bool = False) -> tuple[np.ndarray, np.ndarray | None, np.ndarray,
                                                                  np.ndarray, np.ndarray]:
        """Simulate command sequences ``U`` (B, N, mc).

        Returns ``(cmin, clear, applied, speed, ok)``: the smallest sampled
        clearance (B,) (min over obstacles and samples), the sampled clearances
        (B, N*substeps + 1) (None when ``prune``), the applied inputs (B, N, m),
        the largest reference-point speed (B,) and whether every sampled state
        kept the limits (B,).  With ``prune`` a trajectory stops being simulated
        once it cannot be a witness (a sampled clearance <= 0 or a limit broken):
        its ``cmin`` is then the smallest clearance up to that time.
        """
        B = U.shape[0]
        m, enc = self.model, self.enc
        x = np.repeat(enc.x0[None], B, axis=0)
        h = self.dt / self.substeps
        cmin = self._clearance(x, 0.0)
        clear = None
        if not prune:
            clear = np.empty((B, self.N * self.substeps + 1))
            clear[:, 0] = cmin
        applied = np.zeros((B, self.N, m.m))
        speed = np.zeros(B)
        ok = np.ones(B, dtype=bool)
        alive = np.arange(B)
        k = 1
        for i in range(self.N):
            u = self.apply(x, U[alive, i])
            applied[alive, i] = u
            for _ in range(self.substeps):
                x = rk4_step(self.dyn, x, u, h)
                pk = m.point(x)
                c = self._clearance_at(pk.position, k * h)
                cmin[alive] = np.minimum(cmin[alive], c)
                if clear is not None:
                    clear[:, k] = c
                speed[alive] = np.maximum(speed[alive], np.linalg.norm(pk.velocity, axis=-1))
                if self.limits:
                    ok[alive] &= _limits_ok(m, x, enc.x0, True)
                k += 1
            if prune:
                keep = (cmin[alive] > 0.0) & ok[alive]
                if not keep.all():
                    alive, x = alive[keep], x[keep]
                    if alive.size == 0:
                        break
        return cmin, clear, applied, speed, ok

    def _clearance(self, x: np.ndarray, t: float) -> np.ndarray:
        return self._clearance_at(self.model.position(x), t)

    def _clearance_at(self, p: np.ndarray, t: float) -> np.ndarray:
        """Smallest clearance over the obstacles of reference points ``p`` (B, d) at time ``t``, shape (B,)."""
        if self.rt.size == 0:
            return np.full(p.shape[0], math.inf)
        c = self.enc.centers + t * self.enc.velocities  # (K, d)
        dist = np.linalg.norm(p[:, None, :] - c[None], axis=-1) - self.rt[None]
        return dist.min(axis=1)

    def certified(self, cmin: np.ndarray, speed: np.ndarray, ok: np.ndarray) -> np.ndarray:
        """Per trajectory: the certified clearance ``min_k d(t_k) - L dt / 2`` (-inf if a limit is broken)."""
        L = speed + self.vmax_obs
        cert = cmin - 0.5 * L * (self.dt / self.substeps)
        return np.where(ok, cert, -math.inf)


def _segments(N: int, dt: float, segment_s: float) -> np.ndarray:
    """Index of the segment of every control period, shape (N,)."""
    per = max(1, int(round(segment_s / dt)))
    return np.arange(N) // per


def _candidate_groups(
    prob: _Problem, segment_s: float, n_random: int, rng: np.random.Generator
) -> Iterable[np.ndarray]:
    """The candidate command sequences of the search, in groups of shape (B, N, mc), cheapest first.

    Constant commands from ``{lo, 0, hi}^mc``; then the two-phase sequences
    (of the constants when there are at most 9, else of the ``2 mc + 1`` commands
    with at most one nonzero component); then ``n_random`` random
    piecewise-constant ones (module docstring).  The random group is drawn only
    when it is reached, so the stream is the same for the same encounter and seed.
    """
    lo, hi, m, N, dt = prob.cmd_lo, prob.cmd_hi, prob.mc, prob.N, prob.dt
    levels = np.stack([lo, np.zeros(m), hi])  # (3, m)
    combos = np.array(np.meshgrid(*([np.arange(3)] * m), indexing="ij")).reshape(m, -1).T  # (3^m, m)
    consts = levels[combos, np.arange(m)]  # (3^m, m)
    yield np.repeat(consts[:, None, :], N, axis=1)
    base = consts if consts.shape[0] <= 9 else consts[(combos != 1).sum(axis=1) <= 1]
    t = (np.arange(N) + 0.5) * dt
    phases = []
    for ts in _SWITCH_TIMES:
        if ts >= N * dt:
            continue
        first = t < ts
        a = np.repeat(base[:, None, :], base.shape[0], axis=0)  # first phase
        b = np.tile(base[:, None, :], (base.shape[0], 1, 1))  # second phase
        phases.append(np.where(first[None, :, None], a, b))
    if phases:
        yield np.concatenate(phases, axis=0)
    if n_random > 0:
        seg = _segments(N, dt, segment_s)
        S = int(seg[-1]) + 1
        half = n_random // 2
        ext = np.where(rng.random((half, S, m)) < 0.5, lo, hi)
        uni = lo + (hi - lo) * rng.random((n_random - half, S, m))
        yield np.concatenate([ext, uni])[:, seg, :]


def _refine(prob: _Problem, U0: np.ndarray, segment_s: float, max_iter: int) -> tuple[np.ndarray, int]:
    """L-BFGS-B on the segment commands from ``U0`` (N, mc); returns the best sequence found and the evaluations."""
    from scipy.optimize import minimize

    N = prob.N
    seg = _segments(N, prob.dt, segment_s)
    S, m = int(seg[-1]) + 1, prob.mc
    # segment values of U0: its value at each segment's first period
    first = np.searchsorted(seg, np.arange(S))
    z0 = U0[first].reshape(-1)
    scale = (prob.cmd_hi - prob.cmd_lo).astype(float)
    lo = np.tile(prob.cmd_lo, S)
    hi = np.tile(prob.cmd_hi, S)
    eps = 1e-4 * np.tile(scale, S)
    evals = 0

    def softmin_neg(clear: np.ndarray) -> np.ndarray:
        c = np.maximum(clear, -1e3)
        a = -_BETA * c
        amax = a.max(axis=1, keepdims=True)
        return (amax[:, 0] + np.log(np.exp(a - amax).sum(axis=1))) / _BETA  # = -softmin

    def fun(z: np.ndarray) -> tuple[float, np.ndarray]:
        nonlocal evals
        Z = np.repeat(z[None], z.size + 1, axis=0)
        step = np.where(z + eps <= hi, eps, -eps)
        Z[1:] += np.diag(step)
        U = Z.reshape(-1, S, m)[:, seg, :]
        _, clear, _, _, _ = prob.rollout(U)
        evals += U.shape[0]
        f = softmin_neg(clear)
        return float(f[0]), (f[1:] - f[0]) / step

    res = minimize(fun, z0, jac=True, method="L-BFGS-B", bounds=list(zip(lo, hi)),
                   options={"maxiter": int(max_iter), "ftol": 1e-10, "gtol": 1e-9})
    return res.x.reshape(S, m)[seg], evals


def decide(
    model: str | Model,
    encounter: Any,
    *,
    limits: bool = True,
    n_random: int = 128,
    segment_s: float = 0.5,
    n_refine: int = 2,
    max_iter: int = 30,
    control_dt: float | None = None,
    substeps: int | None = None,
    rng: np.random.Generator | None = None,
) -> OracleVerdict:
    """Decide one encounter (see :func:`avoidable` for the parameters)."""
    mdl = _check_model(model)
    enc = Encounter.of(encounter, mdl)
    control_dt, substeps = _timing(mdl, control_dt, substeps)
    rng = np.random.default_rng(0) if rng is None else rng
    prob = _Problem(mdl, enc, limits, control_dt, substeps)
    start = prob._clearance(enc.x0[None], 0.0)[0]
    if start <= 0.0:
        return OracleVerdict("unavoidable", "start overlap", float(start), certificate_time=0.0)
    t_cert = reachability_certificate(mdl, enc, limits=limits)
    if t_cert is not None:
        return OracleVerdict("unavoidable", "reachability", float(start), certificate_time=t_cert)

    evals = 0
    pool_u, pool_c = [], []
    for U in _candidate_groups(prob, segment_s, n_random, rng):
        cmin, _, applied, speed, ok = prob.rollout(U, prune=True)
        evals += U.shape[0]
        cert = prob.certified(cmin, speed, ok)
        best = int(np.argmax(cert))
        if cert[best] > 0.0:
            return OracleVerdict("avoidable", "candidate", float(cert[best]), witness=applied[best], evaluations=evals)
        pool_u.append(U)
        pool_c.append(cmin)
    U = np.concatenate(pool_u)
    sampled = np.concatenate(pool_c)
    best_sampled = float(sampled.max())
    if mdl.dim == 2:
        t_sweep = sweep_certificate(mdl, enc, limits=limits)
        if t_sweep is not None:
            return OracleVerdict("unavoidable", "sweep", best_sampled, certificate_time=t_sweep, evaluations=evals)
    refine_s = max(segment_s, enc.horizon_s / _MAX_REFINE_SEGMENTS)
    for i in np.argsort(-sampled, kind="stable")[: max(0, int(n_refine))]:
        Ur, n_ev = _refine(prob, U[i], refine_s, max_iter)
        evals += n_ev
        c, _, a, s, okr = prob.rollout(Ur[None])
        evals += 1
        cr = prob.certified(c, s, okr)[0]
        best_sampled = max(best_sampled, float(c[0]))
        if cr > 0.0:
            return OracleVerdict("avoidable", "refined", float(cr), witness=a[0], evaluations=evals)
    return OracleVerdict("unknown", "no witness and no certificate found", best_sampled, evaluations=evals)


def _decide_indexed(args: tuple) -> OracleVerdict:
    model, enc, seed, index, options = args
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(int(index),)))
    return decide(model, enc, rng=rng, **options)


def avoidable(
    model: str | Model,
    encounters: Iterable[Any],
    *,
    limits: bool = True,
    n_random: int = 128,
    segment_s: float = 0.5,
    n_refine: int = 2,
    max_iter: int = 30,
    control_dt: float | None = None,
    substeps: int | None = None,
    seed: int = 0,
    n_jobs: int = 1,
) -> OracleResult:
    """Decide for each encounter whether some admissible input sequence avoids every obstacle.

    Parameters
    ----------
    model : str or Model
        One of :data:`SUPPORTED_MODELS`.
    encounters : iterable
        :class:`Encounter` objects or anything with the same attributes (the
        study's :class:`~c3bf.study.generators.Sample`).
    limits : bool
        Admissible sequences keep the model's state limits (module docstring).
    n_random : int
        Random piecewise-constant candidates per encounter.
    segment_s : float
        Segment length of the random candidates and of the refinement, s
        (rounded to whole control periods).
    n_refine, max_iter : int
        Candidates refined by L-BFGS-B when none is a witness, and its iterations.
    control_dt, substeps : float, int, optional
        Control period ``T_c`` (s) and RK4 steps per period; by default
        :data:`CONTROL_DT` and :data:`SUBSTEPS` (0.02 s and 1 for the quadrotor).
    seed : int
        Encounter ``i`` draws its candidates from child ``i`` of ``SeedSequence(seed)``.
    n_jobs : int
        Worker processes (joblib); the result does not depend on it.

    Returns
    -------
    OracleResult
        One :class:`OracleVerdict` per encounter, in order.
    """
    mdl = _check_model(model)
    encs = [Encounter.of(e, mdl) for e in encounters]
    seed = integer_at_least(seed, 0, "avoidable seed")
    n_jobs = integer_at_least(n_jobs, 1, "avoidable n_jobs")
    options = dict(
        limits=boolean(limits, "avoidable limits"),
        n_random=integer_at_least(n_random, 0, "avoidable n_random"),
        segment_s=positive(segment_s, "avoidable segment_s"),
        n_refine=integer_at_least(n_refine, 0, "avoidable n_refine"),
        max_iter=integer_at_least(max_iter, 1, "avoidable max_iter"),
        control_dt=None if control_dt is None else positive(control_dt, "avoidable control_dt"),
        substeps=None if substeps is None else integer_at_least(substeps, 1, "avoidable substeps"),
    )
    jobs = [(mdl, e, seed, i, options) for i, e in enumerate(encs)]
    if n_jobs == 1 or len(jobs) <= 1:
        return OracleResult([_decide_indexed(j) for j in jobs])
    from joblib import Parallel, delayed

    out = Parallel(n_jobs=n_jobs)(delayed(_decide_indexed)(j) for j in jobs)
    return OracleResult(list(out))


# --------------------------------------------------------------------------- known answers


@dataclass(frozen=True)
class KnownEncounter:
    """An encounter whose answer is known by analysis (see :func:`known_answer_encounters`)."""

    model: str
    encounter: Encounter
    truth: str
    name: str
    limits: bool


def _state(model: Model, p: Sequence[float], heading: float = 0.0, speed: float = 0.0) -> np.ndarray:
    """The study's start state (:func:`c3bf.study.generators.initial_state`); point3d moves in its x-y plane."""
    if model.name == "point3d":
        return np.array([p[0], p[1], 0.0, speed * math.cos(heading), speed * math.sin(heading), 0.0])
    from c3bf.study.generators import initial_state

    return initial_state(model, np.asarray(p, dtype=float), heading, speed)


def known_answer_encounters(models: Sequence[str] = SUPPORTED_MODELS) -> list[KnownEncounter]:
    """Encounters whose answer follows from analysis, for the oracle's error rate.

    * ``far static`` (avoidable): a static obstacle 2 m beside a robot at rest;
      the zero input keeps the clearance constant.
    * ``passing`` (avoidable): an obstacle crossing 3 m ahead of a robot at rest.
    * ``engulf`` (unavoidable): a robot at rest and an obstacle of radius 1.5 m
      driven through its position at 6 m/s from 4 m away.  When the centre
      passes the start (``t = 2/3`` s) the reachable positions lie within
      ``a^max t^2 / 2 <= 0.45`` m per axis for the point masses and
      ``int_0^t s <= 1.12`` m for the unicycle (``(a + l alpha^max) t^2 / 2``) and
      the car (``a^max t^2 / 2``), all inside the obstacle's ``1.5 m + R``.
    * ``brake for a crossing`` (avoidable): driving at the speed limit toward the
      line of an obstacle crossing 1.5 m ahead; braking stops within 0.4 m.
    * ``turn away`` (unicycle, avoidable): at rest facing an obstacle closing
      head-on at 0.5 m/s from 3 m; turning and driving sideways escapes.
    * ``wall at gap f b`` (point masses, no limits): speed ``v_0 = 1`` m/s toward a
      static obstacle of radius 1000 m (a wall to within ``y^2 / 2000`` m over
      the lateral reach) at a gap of ``f`` times the braking distance
      ``b = v_0^2 / (2 a^max)``.  Over the braking time ``v_0 / a^max = 0.5`` s
      the lateral reach is ``a^max t^2 / 2 = 0.25`` m, so the curvature gives at
      most ``0.25^2 / 2000 = 3e-5`` m: ``f <= 0.9`` is unavoidable and ``f >= 1.1``
      avoidable (braking at ``-a^max`` stops short).
    * ``chasing wall`` (point masses): the same wall 1 m behind a robot at rest,
      moving toward it at 1.5 m/s for 10 s.  With the speed limit
      ``|v| <= 1`` m/s the robot is within ``t`` of its start while the wall's
      face advances ``1.5 t - 1``: unavoidable (caught by ``t = 2`` s at the
      latest).  Without limits, full acceleration away keeps the gap at
      ``1 + a^max t^2 / 2 - 1.5 t >= 1 - 1.5^2 / (2 a^max) = 0.44`` m: avoidable.
    * ``wall of discs`` (planar models, limits): discs of radius 0.4 m, centres
      0.4 m apart on a line across the robot's path (out to ``|y| <= Y``), sweep
      over it from 3 m behind at ``w = 1.5 s + 0.2`` m/s, ``s`` the largest speed
      of the reference point under the limits.  Their union holds the strip
      ``|x - x_w(t)| <= sqrt((0.4 + R)^2 - 0.2^2)`` for ``|y| <= Y``; the robot's
      ``x - x_w`` falls at ``w - s`` or faster from ``3 + r + R`` m, so it is
      inside the strip by ``t_c = (3 + 2 (r + R)) / (w - s)``, where
      ``|y| <= s t_c < Y``: unavoidable, while no one disc ever holds the
      reachable set (the sweep certificate decides it).  With the discs within
      1.1 m of the robot's line removed (``with a gap``), the robot at rest stays
      0.7 m clear: avoidable.
    * quadrotor (hovering level at 1 m height unless said): ``far static``,
      ``passing`` and ``brake for a crossing`` (cruising at ``v_max``: a
      horizontal deceleration of 4.5 m/s^2, a tilt of 0.43 rad, stops within
      0.25 m, 0.1 s of attitude lag included, of a line 1.1 m away) avoidable;
      ``dodge a head-on obstacle`` (0.3 m sphere closing at 0.5 m/s from 3 m:
      climbing 0.5 m at 0.5 m/s takes 1 s of its 5 s) avoidable; ``engulf, speed
      limit`` (a 1.5 m sphere at 6 m/s through the start from 4 m: at ``t = 2/3`` s
      ``|p - p_0| <= v_max t + 2 l = 0.77`` m) and ``engulf at 30 m/s`` (from 3 m, no
      limits: at ``t = 0.1`` s the reach is ``(g + a_T) t^2 / 2 + 2 l = 0.26`` m)
      unavoidable; ``wall 3 cm ahead at 3 m/s`` (no limits: the thrust gives at most
      ``a_T = 22`` m/s^2 of deceleration, so the centre of mass advances
      ``v^2 / (2 a_T) = 0.20`` m, the reference point at least 0.15 m) unavoidable;
      ``chasing wall`` (the point masses' wall at 1.5 m/s from 1 m behind):
      unavoidable with ``|p_dot| <= 1`` m/s, avoidable without (tilting 0.6 rad
      takes under 0.1 s at the rotors' 300 rad/s^2 and then ``g tan 0.6 = 6.7`` m/s^2
      reaches 1.5 m/s within 0.25 s: the wall gains at most 0.5 m of its 1 m).
    """
    out: list[KnownEncounter] = []
    for name in models:
        mdl = _check_model(name)
        if mdl.name == "quadrotor":
            out.extend(_quadrotor_known(mdl))
            continue
        d = mdl.dim
        z = np.zeros(d)

        def vec(*xy: float) -> np.ndarray:
            v = z.copy()
            v[: len(xy)] = xy
            return v

        x0 = _state(mdl, [0.0, 0.0])
        out.append(KnownEncounter(name, Encounter(x0, vec(0.0, 2.0)[None], z[None], np.array([0.4]), 10.0),
                                  "avoidable", "far static", True))
        out.append(KnownEncounter(name, Encounter(x0, vec(3.0, -6.0)[None], vec(0.0, 1.0)[None], np.array([0.3]),
                                                  12.0), "avoidable", "passing", True))
        out.append(KnownEncounter(name, Encounter(x0, vec(-4.0, 0.0)[None], vec(6.0, 0.0)[None], np.array([1.5]),
                                                  3.0), "unavoidable", "engulf", False))
        # driving at the speed limit toward an obstacle crossing 1 m ahead: braking stops within
        # v^2 / (2 a^max) <= 0.4 m (the car), so the crossing obstacle (0.3 m) passes clear
        vlim = mdl.limit_values()["v_max"]
        xd = _state(mdl, [0.0, 0.0], 0.0, vlim)
        out.append(KnownEncounter(name, Encounter(xd, vec(1.5, -4.0)[None], vec(0.0, 1.0)[None], np.array([0.3]),
                                                  12.0), "avoidable", "brake for a crossing", True))
        if name == "unicycle":
            # at rest facing an obstacle closing head-on at 0.5 m/s (above the reverse limit 0.22): turning
            # 90 degrees (under 1 s at alpha_max) then driving 0.45 m sideways at 0.22 m/s (2.3 s) beats its
            # arrival after (3 - 0.41) / 0.5 = 5.2 s
            out.append(KnownEncounter(name, Encounter(x0, vec(3.0, 0.0)[None], vec(-0.5, 0.0)[None],
                                                      np.array([0.3]), 10.0), "avoidable", "turn away", True))
        if d == 2:
            out.extend(_wall_of_discs(mdl, x0))
        if name in ("point2d", "point3d"):
            a = float(mdl.u_max[0])
            v0 = 1.0
            b = v0**2 / (2 * a)
            R = mdl.default_radius
            big = 1000.0
            xv = _state(mdl, [0.0, 0.0], 0.0, v0)
            for f in (0.3, 0.6, 0.9, 1.1, 1.5, 2.5):
                gap = f * b
                ctr = vec(gap + R + big, 0.0)[None]
                truth = "unavoidable" if f < 1.0 else "avoidable"
                out.append(KnownEncounter(name, Encounter(xv, ctr, z[None], np.array([big]), 3.0), truth,
                                          f"wall at gap {f} b", False))
            # a wall chasing a robot at rest at 1.5 m/s from 1 m behind
            x_rest = _state(mdl, [0.0, 0.0])
            chase = Encounter(x_rest, vec(-(big + R + 1.0), 0.0)[None], vec(1.5, 0.0)[None], np.array([big]), 10.0)
            out.append(KnownEncounter(name, chase, "unavoidable", "chasing wall, speed limit", True))
            out.append(KnownEncounter(name, chase, "avoidable", "chasing wall, no limit", False))
    return out


def _wall_of_discs(mdl: Model, x0: np.ndarray) -> list[KnownEncounter]:
    """A planar robot at rest and a wall of 21 overlapping discs sweeping over it; and the same wall with a gap."""
    q = mdl.limit_values()
    s_cap = max(q.get("v_max", 0.0), q.get("v_rev", 0.0), -q.get("v_min", 0.0))
    if mdl.name == "unicycle":
        s_cap += mdl.params.l * q["omega_max"]
    w = 1.5 * s_cap + 0.2
    r, D = 0.4, 3.0
    rt = r + mdl.default_radius
    t_cross = (D + 2 * rt) / (w - s_cap)  # x - x_w has fallen past the strip by then
    half = 0.4 * math.ceil((s_cap * t_cross + 1.0) / 0.4)
    y = np.round(np.arange(-half, half + 1e-9, 0.4), 6)
    x_w = -(D + rt)
    T = t_cross + 1.0
    out = []
    for gap in (False, True):
        ys = y[np.abs(y) > 1.1] if gap else y
        C = np.stack([np.full(ys.size, x_w), ys], axis=1)
        V = np.tile([w, 0.0], (ys.size, 1))
        enc = Encounter(x0, C, V, np.full(ys.size, r), T)
        out.append(KnownEncounter(mdl.name, enc, "avoidable" if gap else "unavoidable",
                                  "wall of discs with a gap" if gap else "wall of discs", True))
    return out


def _quadrotor_known(mdl: Model) -> list[KnownEncounter]:
    """The quadrotor's known-answer encounters (:func:`known_answer_encounters`), at 1 m height, level, yaw 0."""
    name = mdl.name
    R, l = mdl.default_radius, mdl.params.l
    a_t = _quad_accel(mdl)[0]

    def state(v: float = 0.0) -> np.ndarray:
        x = np.zeros(12)
        x[2], x[3] = 1.0, v
        return x

    def one(c: Sequence[float], v: Sequence[float], r: float, T: float, x0: np.ndarray) -> Encounter:
        return Encounter(x0, np.array([c], dtype=float), np.array([v], dtype=float), np.array([r]), T)

    big = 1000.0
    v_fast = 3.0
    # wall at 0.03 m ahead of the reference point at 3 m/s, no limits: x_com(t) >= v t - a_T t^2 / 2 reaches
    # v^2 / (2 a_T) = 0.20 m at t = v / a_T, the reference point is within l of the centre of mass in x: past 0.03 m
    gap = 0.03
    wall = one([l + gap + R + big, 0.0, 1.0 + l], [0.0, 0.0, 0.0], big, 2.0, state(v_fast))
    assert v_fast**2 / (2 * a_t) - l > gap
    chase = one([-(big + R + 1.0), 0.0, 1.0], [1.5, 0.0, 0.0], big, 10.0, state())
    return [
        KnownEncounter(name, one([0.0, 2.0, 1.0], [0.0, 0.0, 0.0], 0.4, 10.0, state()), "avoidable", "far static",
                       True),
        KnownEncounter(name, one([3.0, -6.0, 1.0], [0.0, 1.0, 0.0], 0.3, 12.0, state()), "avoidable", "passing",
                       True),
        KnownEncounter(name, one([1.5, -4.0, 1.0], [0.0, 1.0, 0.0], 0.3, 12.0, state(mdl.params.v_max)), "avoidable",
                       "brake for a crossing", True),
        KnownEncounter(name, one([3.0, 0.0, 1.0], [-0.5, 0.0, 0.0], 0.3, 10.0, state()), "avoidable",
                       "dodge a head-on obstacle", True),
        KnownEncounter(name, one([-4.0, 0.0, 1.0], [6.0, 0.0, 0.0], 1.5, 3.0, state()), "unavoidable",
                       "engulf, speed limit", True),
        KnownEncounter(name, one([-3.0, 0.0, 1.0], [30.0, 0.0, 0.0], 1.5, 1.0, state()), "unavoidable",
                       "engulf at 30 m/s", False),
        KnownEncounter(name, wall, "unavoidable", "wall 3 cm ahead at 3 m/s", False),
        KnownEncounter(name, chase, "unavoidable", "chasing wall, speed limit", True),
        KnownEncounter(name, chase, "avoidable", "chasing wall, no limit", False),
    ]


def oracle_error_rate(
    models: Sequence[str] = SUPPORTED_MODELS, *, seed: int = 0, n_jobs: int = 1, **options: Any
) -> dict[str, Any]:
    """Run the oracle on :func:`known_answer_encounters` and tabulate its answers against the truth.

    Returns
    -------
    dict
        ``n``; ``confusion[truth][verdict]`` counts; ``errors`` (definite verdicts
        that contradict the truth) and ``error_rate = errors / n``; ``unknown`` and
        ``unknown_rate``; ``cases``: one row per encounter (model, name, truth,
        verdict, reason).
    """
    cases = known_answer_encounters(models)
    rows = []
    confusion = {t: {v: 0 for v in VERDICTS} for t in ("avoidable", "unavoidable")}
    for i, case in enumerate(cases):
        res = avoidable(case.model, [case.encounter], limits=case.limits, seed=seed + i, n_jobs=1, **options)
        v = res[0]
        confusion[case.truth][v.verdict] += 1
        rows.append({"model": case.model, "name": case.name, "truth": case.truth, "verdict": v.verdict,
                     "reason": v.reason})
    n = len(cases)
    errors = confusion["avoidable"]["unavoidable"] + confusion["unavoidable"]["avoidable"]
    unknown = confusion["avoidable"]["unknown"] + confusion["unavoidable"]["unknown"]
    return {"n": n, "confusion": confusion, "errors": errors, "error_rate": errors / n if n else 0.0,
            "unknown": unknown, "unknown_rate": unknown / n if n else 0.0, "cases": rows}
