"""Lockstep simulation of B scenarios at once: the one batch simulator of the library.

Every scenario (row) ``b`` has a robot state ``x_b(0)``, a goal ``g_b`` of the
reference point, a horizon ``T_b`` and ``N`` obstacles moving with constant
velocity, ``c_{bj}(t) = c_{bj}(0) + \\dot c_{bj} t``, of which ``mask[b, j]``
says which are present (padding lets scenarios with different obstacle counts
share one batch).  All rows advance together, one control period
``T_c = control_dt`` at a time; at ``t_k = k T_c``, for every row still running:

1. reference input ``u_ref = pi(t_k, x)`` from the vectorised laws of
   :mod:`c3bf.control` (one law and one set of gains for the whole library);
2. the CBF-QP of :class:`c3bf.batch.BatchSafetyFilter`,
   ``min (u - u_ref)^T W (u - u_ref)`` s.t. ``L_f h_j + L_g h_j u + gamma h_j >= 0``
   for the present obstacles and ``u_min <= u <= u_max``; without a barrier
   ``u = clip(u_ref, u_min, u_max)``;
3. zero-order hold of ``u`` over ``T_c``: ``substeps`` classical RK4 steps of
   the plant ``model.plant().dynamics`` (the exact kinematic bicycle for the
   car), step ``h = T_c / substeps``,
   ``x <- x + h/6 (k_1 + 2 k_2 + 2 k_3 + k_4)``;
4. after every RK4 step the *true* clearance
   ``min_j |p_v - c_j(t)| - r_j - w/2`` over the present obstacles (robot disc
   of radius ``w/2`` around the reference point ``p_v``, true obstacle radius
   ``r_j``) and the path length of ``p_v`` are updated; both backends also
   check the clearance *between* two RK4 steps, at the minimum of the cubic
   Hermite interpolant of the relative motion (:mod:`c3bf.sim.clearance`; the
   compiled loop of the numba backend at the same points with the same numbers).

A row stops (its state and metrics freeze) at the end of the control period in
which its clearance fell below ``stop_clearance`` (a *crash*; any clearance
below zero counts as a *collision*), at the first control instant where
``|p_v - g| <= goal_tol`` (goal reached), or once ``t_k >= T_b``.  Every
quantity is computed row by row, so a row's result does not depend on its
batch-mates, and masked obstacles neither constrain nor collide.

Backends: ``"numpy"`` (vectorised), ``"numba"`` (optional extra ``fast``:
reference law, plant, hold and clearance compiled in :mod:`c3bf._numba.sim`,
the filter in BatchSafetyFilter's compiled backend; the same operations, so
the same results), ``"auto"`` (numba when importable and the model is covered).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from c3bf import _checks as checks
from c3bf.batch.filter import BatchSafetyFilter, numba_available
from c3bf.control import ReferenceController, make_reference
from c3bf.errors import C3BFInputError
from c3bf.models.base import Model, make_model
from c3bf.sim.clearance import point_rate, segment_min_distance
from c3bf.sim.integrate import hold

__all__ = ["BatchSimulator", "BatchResult", "random_scenarios", "goal_reference"]

BACKENDS = ("auto", "numba", "numpy")
#: a row whose horizon ends within this of a control instant does not take that step, s
_TIME_TOL = 1e-12


# ----------------------------------------------------------------- model adapters
def _point(model: Model, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reference point ``p_v`` (B, d) and its velocity ``v_v`` (B, d) of states X (B, n)."""
    pk = model.point(X)
    return pk.position, pk.velocity


def goal_reference(model: Model, x0: np.ndarray, goals: np.ndarray) -> ReferenceController:
    """The :mod:`c3bf.control` goal law of ``model`` for B rows: ``ref(t, X (B, n)) -> U_ref (B, m)``."""
    return make_reference(model, x0, {"type": "goal", "goal": goals})


# ------------------------------------------------------------------------ result
@dataclass
class BatchResult:
    """Per-scenario outcome of :meth:`BatchSimulator.run` (arrays of length B).

    Attributes
    ----------
    collided : ndarray of bool
        True clearance below zero after some RK4 step (or at the start).
    crashed : ndarray of bool
        True clearance below ``stop_clearance``: the run was stopped there.
    min_clearance : ndarray
        Smallest true clearance over the run and the present obstacles, m (``inf`` without any).
    reached_goal : ndarray of bool
        ``|p_v - g| <= goal_tol`` at a control instant (the run stops there).
    time_to_goal : ndarray
        That instant, s (NaN if never).
    path_length : ndarray
        Length of the path of ``p_v`` (sum over the RK4 steps), m.
    peak_speed : ndarray
        Largest ``|v_v|`` of the reference point at the control instants, m/s.
    infeasible_steps : ndarray of int
        Control steps whose filter status was not ``"optimal"``.
    modified_steps : ndarray of int
        Control steps where the applied input differs from the reference.
    steps : ndarray of int
        Control steps simulated per scenario.
    final_state : ndarray, shape (B, n)
        State when the scenario stopped.
    wall_time_s : float
    positions : ndarray, shape (S + 1, B, d) or None
        ``p_v`` at every control instant ``k = 0 .. S`` (``S = steps.max()``;
        frozen once a row stops) with ``record=True``.
    meta : dict
        Model, barrier, periods, backend.
    """

    collided: np.ndarray
    crashed: np.ndarray
    min_clearance: np.ndarray
    reached_goal: np.ndarray
    time_to_goal: np.ndarray
    path_length: np.ndarray
    peak_speed: np.ndarray
    infeasible_steps: np.ndarray
    modified_steps: np.ndarray
    steps: np.ndarray
    final_state: np.ndarray
    wall_time_s: float
    positions: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    @property
    def scenario_steps_per_second(self) -> float:
        """Throughput: control steps simulated over all scenarios / wall time."""
        return float(self.steps.sum()) / max(self.wall_time_s, 1e-12)

    def to_records(self) -> list[dict[str, Any]]:
        """One dict of plain Python numbers per scenario (JSON/CSV-ready)."""
        return [
            {
                "scenario": b,
                "collided": bool(self.collided[b]),
                "crashed": bool(self.crashed[b]),
                "min_clearance_m": float(self.min_clearance[b]),
                "reached_goal": bool(self.reached_goal[b]),
                "time_to_goal_s": float(self.time_to_goal[b]),
                "path_length_m": float(self.path_length[b]),
                "peak_speed_mps": float(self.peak_speed[b]),
                "infeasible_steps": int(self.infeasible_steps[b]),
                "modified_steps": int(self.modified_steps[b]),
                "steps": int(self.steps[b]),
            }
            for b in range(self.collided.size)
        ]


# --------------------------------------------------------------------- simulator
def _number(value: Any, what: str, low: float, strict: bool) -> float:
    """A finite real number ``> low`` (``strict``) or ``>= low`` (:func:`c3bf._checks.number`: no bools, no strings)."""
    expected = f"a finite number {'>' if strict else '>='} {low:g}"
    v = checks.number(value, f"BatchSimulator {what}", expected=expected)
    if not (v > low if strict else v >= low):
        raise checks.fail(f"BatchSimulator {what}", expected, value)
    return v


def _real_or_nan(value: Any) -> float:
    """``float(value)`` for a real number that is not a bool, else NaN."""
    return float(value) if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_)) else math.nan


def _array(value: Any, what: str) -> np.ndarray:
    """``value`` as a float array (a copy) of real numbers (:func:`c3bf._checks.real_array`)."""
    return np.array(checks.real_array(value, f"BatchSimulator {what}"))


class BatchSimulator:
    """Run B scenarios in lockstep (see the module docstring).

    Parameters
    ----------
    model : Model or str
        Any model whose plant, reference point and goal law take batch axes
        (all built-in ones) and, with a barrier, that
        :class:`~c3bf.batch.BatchSafetyFilter` accepts; the compiled loop
        covers ``"unicycle"``, ``"bicycle"`` and ``"point2d"``.
    barrier : str, Barrier or None
        Barrier of the filter; ``None`` or ``"none"`` runs unfiltered.
    gamma : float
        Class-K gain, ``kappa(h) = gamma h``, 1/s.
    margin : float
        Safety margin added to every enclosing radius, m (filter only; the
        clearance metrics use the true radii).
    weights : array_like, optional
        ``W`` of the QP (default identity).
    control_dt : float
        Control period ``T_c``, s.
    substeps : int
        RK4 steps per control period.
    stop_clearance : float
        A run stops once its true clearance is below this, m (<= 0; ``-inf``: never).
    goal_tol : float
        Goal radius, m.
    duration : float
        Default horizon when :meth:`run` gets none, s.
    u_min, u_max : array_like, optional
        Input bounds (default the model's), of the filter and of the unfiltered clip.
    robot_radius : float, optional
        ``w/2``, m (default the model's); used by the filter and the clearance.
    filter_options : dict, optional
        Further keyword options of :class:`~c3bf.batch.BatchSafetyFilter`.
    backend : {"auto", "numba", "numpy"}
    parallel : bool
        numba only: run the compiled filter on all cores.
    """

    def __init__(
        self,
        model: Model | str,
        barrier: Any = "c3bf",
        gamma: float = 1.0,
        margin: float = 0.0,
        weights: Any = None,
        control_dt: float = 0.05,
        substeps: int = 5,
        stop_clearance: float = -math.inf,
        goal_tol: float = 0.1,
        duration: float = 20.0,
        u_min: Any = None,
        u_max: Any = None,
        robot_radius: float | None = None,
        filter_options: dict | None = None,
        backend: str = "auto",
        parallel: bool = False,
    ) -> None:
        self.model = make_model(model) if isinstance(model, str) else model
        if not isinstance(self.model, Model):
            raise C3BFInputError(f"BatchSimulator model: expected a c3bf Model or a model name, got {model!r}")
        if backend not in BACKENDS:
            raise C3BFInputError(f"BatchSimulator backend: expected one of {BACKENDS}, got {backend!r}")
        self.control_dt = _number(control_dt, "control_dt", 0.0, True)
        self.substeps = checks.integer_at_least(substeps, 1, "BatchSimulator substeps")
        if _real_or_nan(stop_clearance) == -math.inf:
            self.stop_clearance = -math.inf  # never stop on clearance
        else:
            self.stop_clearance = checks.number(stop_clearance, "BatchSimulator stop_clearance",
                                                expected="a number <= 0 (m)")
            if not self.stop_clearance <= 0.0:
                raise checks.fail("BatchSimulator stop_clearance", "a number <= 0 (m)", stop_clearance)
        self.goal_tol = _number(goal_tol, "goal_tol", 0.0, True)
        self.duration = _number(duration, "duration", 0.0, True)
        if barrier is None or (isinstance(barrier, str) and barrier == "none"):
            self.filter: BatchSafetyFilter | None = None
            self.u_min = self.model.u_min if u_min is None else np.broadcast_to(_array(u_min, "u_min"), (self.model.m,))
            self.u_max = self.model.u_max if u_max is None else np.broadcast_to(_array(u_max, "u_max"), (self.model.m,))
            self.robot_radius = (self.model.default_radius if robot_radius is None
                                 else _number(robot_radius, "robot_radius", 0.0, False))
            self.gamma = checks.positive(gamma, "BatchSimulator gamma", unit="1/s")
            self.margin = checks.non_negative(margin, "BatchSimulator margin", unit="m")
        else:
            fb = "numba" if backend == "numba" else ("numpy" if backend == "numpy" else "auto")
            self.filter = BatchSafetyFilter(self.model, barrier, gamma, weights=weights, u_min=u_min, u_max=u_max,
                                            robot_radius=robot_radius, margin=margin, backend=fb,
                                            parallel=parallel, **dict(filter_options or {}))
            self.u_min, self.u_max = self.filter.u_min, self.filter.u_max
            self.robot_radius = self.filter.robot_radius
            self.gamma, self.margin = self.filter.gamma, self.filter.margin
        self.parallel = bool(parallel)
        self.backend = self._resolve_backend(backend)

    def _resolve_backend(self, backend: str) -> str:
        if backend == "numpy":
            return "numpy"
        if not numba_available():
            if backend == "auto":
                return "numpy"
            raise C3BFInputError("BatchSimulator backend='numba': numba is not installed (pip install 'c3bf[fast]')")
        from c3bf._numba.sim import covers

        covered = covers(self.model) and (self.filter is None or self.filter.backend == "numba")
        if backend == "auto":
            return "numba" if covered else "numpy"
        if not covered:
            raise C3BFInputError(
                f"BatchSimulator backend='numba': expected a built-in unicycle/bicycle/point2d model (and a barrier "
                f"the compiled filter covers), got {type(self.model).__name__}"
            )
        return "numba"

    # ------------------------------------------------------------------
    def _arrays(self, x0, goals, centers, velocities, radii, mask, horizon):
        model = self.model
        n, d = model.n, model.dim
        X = _array(x0, "x0")
        if X.ndim != 2 or X.shape[1] != n or not np.all(np.isfinite(X)):
            raise C3BFInputError(f"BatchSimulator x0: expected finite values of shape (B, {n}), got shape {X.shape}")
        B = X.shape[0]
        G = _array(goals, "goals")
        if G.shape not in ((d,), (B, d)) or not np.all(np.isfinite(G)):
            raise C3BFInputError(f"BatchSimulator goals: expected finite values of shape ({d},) or ({B}, {d}), "
                                 f"got shape {G.shape}")
        G = np.broadcast_to(G, (B, d)).copy()
        C0 = _array(centers, "centers")
        if C0.ndim == 2:
            C0 = np.broadcast_to(C0, (B,) + C0.shape)
        if C0.ndim != 3 or C0.shape[0] != B or C0.shape[2] != d:
            raise C3BFInputError(f"BatchSimulator centers: expected shape (N, {d}) or ({B}, N, {d}), "
                                 f"got shape {np.shape(centers)}")
        N = C0.shape[1]
        if velocities is None:
            V = np.zeros((B, N, d))
        else:
            V = _array(velocities, "velocities")
            if V.shape not in ((N, d), (B, N, d)):
                raise C3BFInputError(f"BatchSimulator velocities: expected shape ({N}, {d}) or ({B}, {N}, {d}), "
                                     f"got shape {V.shape}")
            V = np.broadcast_to(V, (B, N, d))
        if radii is None:
            if N:
                raise C3BFInputError(f"BatchSimulator radii: expected shape ({N},) or ({B}, {N}), got None")
            R = np.zeros((B, 0))
        else:
            R = _array(radii, "radii")
            if R.shape not in ((N,), (B, N)):
                raise C3BFInputError(f"BatchSimulator radii: expected shape ({N},) or ({B}, {N}), got shape {R.shape}")
            R = np.broadcast_to(R, (B, N))
        if mask is None:
            M = np.ones((B, N), dtype=bool)
        else:
            M = np.asarray(mask)
            if M.dtype != bool or M.shape not in ((N,), (B, N)):
                raise C3BFInputError(f"BatchSimulator mask: expected booleans of shape ({N},) or ({B}, {N}), "
                                     f"got {M.dtype} of shape {M.shape}")
            M = np.broadcast_to(M, (B, N))
        for what, arr in (("centers", C0), ("velocities", V), ("radii", R)):
            if not np.all(np.isfinite(arr[M])):
                raise C3BFInputError(f"BatchSimulator {what}: expected finite values (of the present obstacles)")
        if np.any(R[M] <= 0):
            raise C3BFInputError("BatchSimulator radii: expected values > 0 (of the present obstacles)")
        if horizon is None:
            T = np.full(B, self.duration)
        else:
            T = _array(horizon, "horizon")
            if T.shape not in ((), (B,)) or not np.all(np.isfinite(T)) or np.any(T <= 0):
                raise C3BFInputError(f"BatchSimulator horizon: expected finite values > 0 (s) of shape () or ({B},), "
                                     f"got {np.asarray(horizon).tolist()!r}")
            T = np.broadcast_to(T, (B,)).copy()
        # masked entries: neutral finite values (never read by the filter or the clearance)
        C0 = np.where(M[..., None], C0, 0.0)
        V = np.where(M[..., None], V, 0.0)
        R = np.where(M, R, 1.0)
        return np.ascontiguousarray(X), G, C0, V, R, np.ascontiguousarray(M), T

    def run(
        self,
        x0: Any,
        goals: Any,
        centers: Any,
        velocities: Any = None,
        radii: Any = None,
        mask: Any = None,
        horizon: Any = None,
        record: bool = False,
    ) -> BatchResult:
        """Simulate every scenario until it stops (module docstring).

        Parameters
        ----------
        x0 : array_like, shape (B, n)
            Initial states.
        goals : array_like, shape (B, d) or (d,)
            Goals of the reference point, m.
        centers : array_like, shape (B, N, d) or (N, d)
            Obstacle centres at t = 0, m.
        velocities : array_like, shape (B, N, d) or (N, d), optional
            Constant obstacle velocities, m/s (default static).
        radii : array_like, shape (B, N) or (N,)
            True obstacle radii, m (required when N > 0).
        mask : array_like of bool, shape (B, N) or (N,), optional
            True where the obstacle is present (default all); absent ones
            neither constrain the filter nor count in the clearance.
        horizon : float or array_like, shape (B,), optional
            Simulated time per scenario, s (default ``duration``).
        record : bool
            Keep ``p_v`` at every control instant (:attr:`BatchResult.positions`).
        """
        t_start = time.perf_counter()
        X, G, C0, V, R, M, T = self._arrays(x0, goals, centers, velocities, radii, mask, horizon)
        B, N = C0.shape[0], C0.shape[1]
        model = self.model
        cdt, nsub = self.control_dt, self.substeps
        h = cdt / nsub
        clear_r = R + self.robot_radius
        pos, vel = _point(model, X)
        pos = np.ascontiguousarray(pos, dtype=float)

        collided = np.zeros(B, dtype=bool)
        crashed = np.zeros(B, dtype=bool)
        reached = np.zeros(B, dtype=bool)
        t_goal = np.full(B, np.nan)
        min_clear = np.full(B, np.inf)
        path = np.zeros(B)
        peak = np.hypot.reduce(vel, axis=1) if B else np.zeros(0)
        infeasible = np.zeros(B, dtype=np.int64)
        modified = np.zeros(B, dtype=np.int64)
        steps = np.zeros(B, dtype=np.int64)
        positions = [pos.copy()] if record else None

        def clearance(P: np.ndarray, rows: np.ndarray, t: float) -> np.ndarray:
            if N == 0:
                return np.full(rows.size, np.inf)
            D = C0[rows] + V[rows] * t - P[:, None, :]
            cl = np.sqrt(np.sum(D * D, axis=2)) - clear_r[rows]
            return np.where(M[rows], cl, np.inf).min(axis=1)

        all_rows = np.arange(B)
        min_clear = np.minimum(min_clear, clearance(pos, all_rows, 0.0))
        collided |= min_clear < 0.0
        crashed |= min_clear < self.stop_clearance
        newly = ~crashed & (np.hypot.reduce(G - pos, axis=1) <= self.goal_tol)
        reached |= newly
        t_goal[newly] = 0.0
        active = ~(crashed | reached)
        n_steps = int(math.ceil(T.max() / cdt - 1e-9)) if B else 0
        if self.backend == "numba":
            from c3bf._numba.sim import NumbaLoop

            loop = NumbaLoop(self, X, G)
        elif B:
            ref = goal_reference(model, X, G)
            pmodel = model.plant()
            dyn = pmodel.dynamics

        for k in range(n_steps):
            t = k * cdt
            active &= t < T - _TIME_TOL
            act = np.flatnonzero(active)
            if act.size == 0:  # rows only ever stop
                break
            Xa = X[act]
            U_ref = loop.reference(t, Xa, act) if self.backend == "numba" else ref(t, X)[act]
            if self.filter is not None and N:
                U, status, mod = self._filter(Xa, U_ref, C0[act] + V[act] * t, V[act], R[act], M[act])
                infeasible[act] += status != "optimal"
                modified[act] += mod
            else:
                U = np.clip(U_ref, self.u_min, self.u_max)
                modified[act] += np.any(U != U_ref, axis=1)
            if self.backend == "numba":
                Xa, pa, cl_min, speed = loop.hold(Xa, U, act, t, pos, path, C0, V, clear_r, M)
                pos[act] = pa
            else:
                cl_min = np.full(act.size, np.inf)
                state = {"p": pos[act], "v": point_rate(pmodel, dyn, Xa, U)[1] if N else None}

                def on_substep(x: np.ndarray, j: int) -> None:
                    p_new = _point(model, x)[0]
                    path[act] += np.hypot.reduce(p_new - state["p"], axis=1)
                    if N:  # between the two RK4 steps: the interpolated relative motion (c3bf.sim.clearance)
                        v_new = point_rate(pmodel, dyn, x, U)[1]
                        t0, t1 = t + j * h, t + (j + 1) * h
                        q0 = C0[act] + V[act] * t0 - state["p"][:, None, :]
                        q1 = C0[act] + V[act] * t1 - p_new[:, None, :]
                        dist = segment_min_distance(q0, V[act] - state["v"][:, None, :], q1,
                                                    V[act] - v_new[:, None, :], h)
                        between = np.where(M[act], dist - clear_r[act], np.inf).min(axis=1)
                        np.minimum(cl_min, between, out=cl_min)
                        state["v"] = v_new
                    state["p"] = p_new
                    np.minimum(cl_min, clearance(p_new, act, t + (j + 1) * h), out=cl_min)

                Xa = hold(dyn, Xa, U, cdt, nsub, on_substep)
                pos[act] = state["p"]
                speed = np.hypot.reduce(_point(model, Xa)[1], axis=1)
            X[act] = Xa
            steps[act] += 1
            peak[act] = np.maximum(peak[act], speed)
            min_clear[act] = np.minimum(min_clear[act], cl_min)
            collided[act] |= cl_min < 0.0
            hit = cl_min < self.stop_clearance
            crashed[act] |= hit
            arrive = ~hit & (np.hypot.reduce(G[act] - pos[act], axis=1) <= self.goal_tol)
            reached[act[arrive]] = True
            t_goal[act[arrive]] = t + cdt
            active[act[hit | arrive]] = False
            if record:
                positions.append(pos.copy())
        return BatchResult(
            collided=collided, crashed=crashed, min_clearance=min_clear, reached_goal=reached, time_to_goal=t_goal,
            path_length=path, peak_speed=peak, infeasible_steps=infeasible, modified_steps=modified, steps=steps,
            final_state=X, wall_time_s=time.perf_counter() - t_start,
            positions=np.stack(positions) if record else None,
            meta={"model": model.name, "barrier": None if self.filter is None else self.filter.barrier.name,
                  "gamma": self.gamma, "margin": self.margin, "control_dt": cdt, "substeps": nsub,
                  "sampled_margin": 0.0 if self.filter is None else self.filter.config.sampled_margin,
                  "stop_clearance": self.stop_clearance, "goal_tol": self.goal_tol, "backend": self.backend},
        )

    def _filter(self, X, U_ref, C, V, R, M) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Filtered inputs, status strings and modified flags of the rows (absent obstacles masked out)."""
        u, info = self.filter(X, U_ref, C, V, R, mask=M)
        return u, info.status, info.modified

    def __repr__(self) -> str:
        bar = None if self.filter is None else self.filter.barrier.name
        return (f"BatchSimulator(model={self.model.name!r}, barrier={bar!r}, gamma={self.gamma}, "
                f"control_dt={self.control_dt}, substeps={self.substeps}, backend={self.backend!r})")


def random_scenarios(
    model: Model | str,
    batch: int,
    n_obstacles: int,
    seed: int = 0,
    length: float = 4.0,
    speed: float = 0.1,
    half_width: float = 1.0,
) -> dict[str, np.ndarray]:
    """Seeded random corridor scenarios for :meth:`BatchSimulator.run` (benchmarks, tests).

    The robot starts at rest at the origin heading ``+x`` toward a goal
    ``length`` m ahead; obstacles (radius 0.15-0.3 m) are scattered in the
    corridor ``x in [0.8, length - 0.3]``, ``|y| <= half_width`` m and drift in
    random directions at up to ``speed`` m/s.  Returns the keyword arguments of
    :meth:`BatchSimulator.run`.
    """
    model = make_model(model) if isinstance(model, str) else model
    rng = np.random.default_rng(seed)
    x0 = np.zeros((batch, model.n))
    goals = np.zeros((batch, 2))
    goals[:, 0] = length
    C = np.empty((batch, n_obstacles, 2))
    C[..., 0] = rng.uniform(0.8, length - 0.3, (batch, n_obstacles))
    C[..., 1] = rng.uniform(-half_width, half_width, (batch, n_obstacles))
    ang = rng.uniform(0.0, 2.0 * np.pi, (batch, n_obstacles))
    sp = rng.uniform(0.0, speed, (batch, n_obstacles))
    V = np.stack([sp * np.cos(ang), sp * np.sin(ang)], axis=-1)
    R = rng.uniform(0.15, 0.3, (batch, n_obstacles))
    return {"x0": x0, "goals": goals, "centers": C, "velocities": V, "radii": R}
