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
* unicycle and car: ``|p_dot| <= s(t)`` with ``s(t)`` the largest speed of the
  reference point reachable at ``t`` (``|v| + l |omega|`` for the unicycle's
  offset point, ``|v|`` for the car, each bounded by ``|v_0| + a^max t`` and,
  with limits, by the limit), so ``p(t)`` lies in the disc of radius
  ``rho(t) = int_0^t s`` about ``p_0``.

The test ``||centre(t) - c_j(t)|| + rho(t) <= r_j + R`` is checked on a grid of
``t``; one hit proves that every admissible sequence collides.  An encounter
that starts in overlap is unavoidable at ``t = 0``.

``unknown``: neither a witness nor a certificate was found.

Search
------
1. *Candidates*, simulated together in one vectorised batch: every constant input
   from ``{u_min, 0, u_max}^m``; two-phase sequences (one of those for
   ``t_s in {0.5, 1, 2, 4}`` s, then another); and random piecewise-constant
   sequences on segments of ``segment_s`` (inputs at the bounds or uniform in
   the box).  Any candidate whose certified clearance is positive is a witness.
   The groups run cheapest first and the search stops at the first witness.
2. *Refinement* of the best ``n_refine`` candidates (largest minimum clearance):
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
    "reachable_sets",
    "known_answer_encounters",
    "oracle_error_rate",
]

#: the three answers of the oracle
VERDICTS = ("avoidable", "unavoidable", "unknown")
#: models the oracle knows the limits and reachable sets of
SUPPORTED_MODELS = ("point2d", "point3d", "unicycle", "bicycle")
#: control period and RK4 steps per period of the study (c3bf.study.compare)
CONTROL_DT = 0.05
SUBSTEPS = 2
#: softmin sharpness of the refinement objective, 1/m
_BETA = 60.0
#: two-phase switch times of the candidate set, s
_SWITCH_TIMES = (0.5, 1.0, 2.0, 4.0)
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


def _limits_kept(model: Model, X: np.ndarray, limits: bool, tol: float = 1e-9) -> np.ndarray:
    """Per trajectory: every sampled state within the limits (those it started inside). ``X`` (T, B, n)."""
    ok = np.ones(X.shape[1], dtype=bool)
    if not limits:
        return ok
    if model.name in ("point2d", "point3d"):
        vmax = model.limit_values()["v_max"]
        sp = np.linalg.norm(X[..., model.dim:], axis=-1)
        bound = np.maximum(vmax, sp[0])  # a start above the limit may only come down
        return ok & (sp <= bound[None] * (1 + tol) + tol).all(axis=0)
    for i, _j, lo, hi in _limit_intervals(model, limits):
        s = X[..., i]
        ok &= (s <= np.maximum(hi, s[0]) + tol).all(axis=0) & (s >= np.minimum(lo, s[0]) - tol).all(axis=0)
    return ok


# --------------------------------------------------------------------------- certificates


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
    return rho, mid, half


def reachability_certificate(
    model: str | Model, encounter: Any, *, limits: bool = True, n_times: int = 400
) -> float | None:
    """The first time at which every reachable position lies inside one obstacle, or None.

    Uses :func:`reachable_sets`: at a time ``t`` of a grid over the horizon, the
    disc ``|p - p_0| <= rho(t)`` lies inside obstacle ``j`` when
    ``|p_0 - c_j(t)| + rho(t) <= r_j + R``; the point masses' box does when its
    ``2^d`` corners do (a ball is convex).  A returned time proves that every
    admissible input sequence collides.
    """
    mdl = _check_model(model)
    enc = Encounter.of(encounter, mdl)
    if enc.radii.shape[0] == 0:
        return None
    rt = enc.radii + mdl.default_radius
    t = np.linspace(0.0, enc.horizon_s, integer_at_least(n_times, 2, "reachability n_times"))
    ctr = enc.centers[None] + t[:, None, None] * enc.velocities[None]  # (T, K, d)
    p0 = np.asarray(mdl.position(enc.x0), dtype=float)
    rho, mid, half = reachable_sets(mdl, enc.x0, t, limits=limits)
    dist = np.linalg.norm(ctr - p0[None, None, :], axis=-1)  # (T, K)
    inside = ((dist + rho[:, None]) <= rt[None]).any(axis=1)
    if mid is not None:
        d = mdl.dim
        signs = np.array(np.meshgrid(*([[-1.0, 1.0]] * d), indexing="ij")).reshape(d, -1).T  # (2^d, d)
        corners = mid[:, None, :] + signs[None] * half[:, None, :]  # (T, 2^d, d)
        cd = np.linalg.norm(corners[:, :, None, :] - ctr[:, None, :, :], axis=-1)  # (T, 2^d, K)
        inside |= (cd <= rt[None, None, :]).all(axis=1).any(axis=1)
    hit = np.flatnonzero(inside)
    return float(t[hit[0]]) if hit.size else None


# --------------------------------------------------------------------------- simulation


class _Problem:
    """One encounter prepared for batched simulation of input sequences."""

    def __init__(self, model: Model, enc: Encounter, limits: bool, control_dt: float, substeps: int) -> None:
        self.model, self.enc, self.limits = model, enc, limits
        self.dt, self.substeps = control_dt, substeps
        self.N = max(1, int(math.ceil(enc.horizon_s / control_dt - 1e-9)))
        self.dyn = model.plant().dynamics
        self.rt = enc.radii + model.default_radius
        self.vmax_obs = float(np.linalg.norm(enc.velocities, axis=1).max()) if enc.radii.size else 0.0

    def rollout(self, U: np.ndarray, keep: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray, Any]:
        """Simulate input sequences ``U`` (B, N, m).

        Returns the sampled clearances (B, N*substeps + 1) (min over obstacles),
        the applied inputs (B, N, m), the largest reference-point speed (B,), and
        the states (T, B, n) when ``keep`` else None.
        """
        B = U.shape[0]
        m, enc = self.model, self.enc
        x = np.repeat(enc.x0[None], B, axis=0)
        h = self.dt / self.substeps
        clear = np.empty((B, self.N * self.substeps + 1))
        applied = np.empty_like(U)
        speed = np.zeros(B)
        states = [x] if keep else None
        clear[:, 0] = self._clearance(x, 0.0)
        k = 1
        for i in range(self.N):
            u = _govern(m, x, U[:, i], self.dt, self.limits)
            applied[:, i] = u
            for _ in range(self.substeps):
                x = rk4_step(self.dyn, x, u, h)
                clear[:, k] = self._clearance(x, k * h)
                speed = np.maximum(speed, np.linalg.norm(m.point_velocity(x), axis=-1))
                k += 1
                if states is not None:
                    states.append(x)
        return clear, applied, speed, (np.stack(states) if states is not None else None)

    def _clearance(self, x: np.ndarray, t: float) -> np.ndarray:
        if self.rt.size == 0:
            return np.full(x.shape[0], math.inf)
        p = self.model.position(x)  # (B, d)
        c = self.enc.centers + t * self.enc.velocities  # (K, d)
        dist = np.linalg.norm(p[:, None, :] - c[None], axis=-1) - self.rt[None]
        return dist.min(axis=1)

    def certified(self, clear: np.ndarray, speed: np.ndarray, X: np.ndarray | None) -> np.ndarray:
        """Per trajectory: the certified clearance ``min_k d(t_k) - L dt / 2`` (-inf if a limit is broken)."""
        L = speed + self.vmax_obs
        cert = clear.min(axis=1) - 0.5 * L * (self.dt / self.substeps)
        if self.limits and X is not None:
            cert = np.where(_limits_kept(self.model, X, self.limits), cert, -math.inf)
        return cert


def _segments(N: int, dt: float, segment_s: float) -> np.ndarray:
    """Index of the segment of every control period, shape (N,)."""
    per = max(1, int(round(segment_s / dt)))
    return np.arange(N) // per


def _candidate_groups(
    model: Model, N: int, dt: float, segment_s: float, n_random: int, rng: np.random.Generator
) -> Iterable[np.ndarray]:
    """The candidate input sequences of the search, in groups of shape (B, N, m), cheapest first.

    Constant inputs from ``{u_min, 0, u_max}^m``; then the two-phase sequences;
    then ``n_random`` random piecewise-constant ones (module docstring).  The
    random group is drawn only when it is reached, so the stream is the same for
    the same encounter and seed.
    """
    lo, hi = model.u_min, model.u_max
    m = model.m
    levels = np.stack([lo, np.zeros(m), hi])  # (3, m)
    combos = np.array(np.meshgrid(*([np.arange(3)] * m), indexing="ij")).reshape(m, -1).T  # (3^m, m)
    consts = levels[combos, np.arange(m)]  # (3^m, m)
    yield np.repeat(consts[:, None, :], N, axis=1)
    t = (np.arange(N) + 0.5) * dt
    phases = []
    for ts in _SWITCH_TIMES:
        if ts >= N * dt:
            continue
        first = t < ts
        a = np.repeat(consts[:, None, :], consts.shape[0], axis=0)  # first phase
        b = np.tile(consts[:, None, :], (consts.shape[0], 1, 1))  # second phase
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
    """L-BFGS-B on the segment inputs from ``U0`` (N, m); returns the best sequence found and the evaluations."""
    from scipy.optimize import minimize

    model, N = prob.model, prob.N
    seg = _segments(N, prob.dt, segment_s)
    S, m = int(seg[-1]) + 1, model.m
    # segment values of U0: its value at each segment's first period
    first = np.searchsorted(seg, np.arange(S))
    z0 = U0[first].reshape(-1)
    scale = (model.u_max - model.u_min).astype(float)
    lo = np.tile(model.u_min, S)
    hi = np.tile(model.u_max, S)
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
        clear, _, _, _ = prob.rollout(U)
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
    control_dt: float = CONTROL_DT,
    substeps: int = SUBSTEPS,
    rng: np.random.Generator | None = None,
) -> OracleVerdict:
    """Decide one encounter (see :func:`avoidable` for the parameters)."""
    mdl = _check_model(model)
    enc = Encounter.of(encounter, mdl)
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
    for U in _candidate_groups(mdl, prob.N, control_dt, segment_s, n_random, rng):
        clear, applied, speed, X = prob.rollout(U, keep=limits)
        evals += U.shape[0]
        cert = prob.certified(clear, speed, X)
        best = int(np.argmax(cert))
        if cert[best] > 0.0:
            return OracleVerdict("avoidable", "candidate", float(cert[best]), witness=applied[best], evaluations=evals)
        pool_u.append(U)
        pool_c.append(clear.min(axis=1))
    U = np.concatenate(pool_u)
    sampled = np.concatenate(pool_c)
    best_sampled = float(sampled.max())
    refine_s = max(segment_s, enc.horizon_s / _MAX_REFINE_SEGMENTS)
    for i in np.argsort(-sampled, kind="stable")[: max(0, int(n_refine))]:
        Ur, n_ev = _refine(prob, U[i], refine_s, max_iter)
        evals += n_ev
        c, a, s, Xr = prob.rollout(Ur[None], keep=limits)
        evals += 1
        cr = prob.certified(c, s, Xr)[0]
        best_sampled = max(best_sampled, float(c.min()))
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
    control_dt: float = CONTROL_DT,
    substeps: int = SUBSTEPS,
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
    control_dt, substeps : float, int
        Control period ``T_c`` (s) and RK4 steps per period (the study's by default).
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
        control_dt=positive(control_dt, "avoidable control_dt"),
        substeps=integer_at_least(substeps, 1, "avoidable substeps"),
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
    """
    out: list[KnownEncounter] = []
    for name in models:
        mdl = _check_model(name)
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
