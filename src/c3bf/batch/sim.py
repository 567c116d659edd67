"""Lockstep simulation of B scenarios at once (planar two-input models), for Monte-Carlo studies.

Every scenario ``b`` has a robot state ``x_b(0)``, a goal ``g_b`` (m), and
``N`` circular obstacles moving with constant velocity,
``c_{bj}(t) = c_{bj}(0) + \\dot c_{bj} t``.  All scenarios advance together:

* the reference controller (a vectorised PD to the goal, see
  :func:`pd_reference`) and the safety filter
  (:class:`~c3bf.batch.BatchSafetyFilter`, or none) run every
  ``control_dt``; their output is held over the ``control_dt / dt``
  integration steps (zero-order hold);
* the plant (``model.plant()``: the exact kinematic bicycle for the bicycle)
  is integrated with classical RK4 at ``dt``:
  ``x_{k+1} = x_k + dt/6 (k_1 + 2 k_2 + 2 k_3 + k_4)``;
* metrics are taken at every integration step from the *true* geometry:
  clearance ``|p_v - c| - (radius + w/2)`` between the robot's disc (centre
  ``p_v``, the model's reference point, radius ``w/2``) and each circle.

Per-scenario outputs (:class:`BatchResult`): collided, minimum clearance,
reached goal (``|p_v - g| <= goal_tol``), time to goal, path length (of
``p_v``, until the goal is reached), infeasible control steps.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from c3bf.batch.filter import BatchSafetyFilter
from c3bf.errors import C3BFInputError
from c3bf.models import make_model
from c3bf.models.base import Model

__all__ = ["BatchSimulator", "BatchResult", "pd_reference", "plant_dynamics", "rk4_batch"]


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


# --------------------------------------------------------------------------- plants
def _unicycle_f(model: Model, X: np.ndarray, U: np.ndarray) -> np.ndarray:
    th, v, w = X[:, 2], X[:, 3], X[:, 4]
    return np.stack([v * np.cos(th), v * np.sin(th), w, U[:, 0], U[:, 1]], axis=1)


def _bicycle_exact_f(model: Model, X: np.ndarray, U: np.ndarray) -> np.ndarray:
    th, v = X[:, 2], X[:, 3]
    a, beta = U[:, 0], U[:, 1]
    return np.stack(
        [v * np.cos(th + beta), v * np.sin(th + beta), v / model.params.l_r * np.sin(beta), a], axis=1
    )


def _point2d_f(model: Model, X: np.ndarray, U: np.ndarray) -> np.ndarray:
    return np.concatenate([X[:, 2:4], U], axis=1)


#: vectorised plant ``x_dot = F(x, u)`` per model name (the plant, i.e. ``model.plant().dynamics``)
_PLANTS: dict[str, Callable[[Model, np.ndarray, np.ndarray], np.ndarray]] = {
    "unicycle": _unicycle_f,
    "bicycle": _bicycle_exact_f,
    "bicycle-exact": _bicycle_exact_f,
    "point2d": _point2d_f,
}


def plant_dynamics(model: Model, X: np.ndarray, U: np.ndarray) -> np.ndarray:
    """Vectorised ``model.plant().dynamics`` for states ``X`` (B, n) and inputs ``U`` (B, 2)."""
    try:
        fn = _PLANTS[model.name]
    except KeyError:
        raise C3BFInputError(f"BatchSimulator: no vectorised plant for model {model.name!r}; expected one of {sorted(_PLANTS)}") from None
    return fn(model, X, U)


def rk4_batch(model: Model, X: np.ndarray, U: np.ndarray, dt: float) -> np.ndarray:
    """One classical RK4 step of the plant for every row, input held constant."""
    k1 = plant_dynamics(model, X, U)
    k2 = plant_dynamics(model, X + 0.5 * dt * k1, U)
    k3 = plant_dynamics(model, X + 0.5 * dt * k2, U)
    k4 = plant_dynamics(model, X + dt * k3, U)
    return X + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


# ------------------------------------------------------------------------ reference
@dataclass(frozen=True)
class PDGains:
    """Gains of :func:`pd_reference`.

    Attributes
    ----------
    k_v : float
        Speed-error gain, 1/s (``a = k_v (v_des - v)``).
    k_heading : float
        Heading-error gain, 1/s^2 (unicycle ``alpha``) or rad/rad (bicycle ``beta``).
    k_omega : float
        Turn-rate damping, 1/s (unicycle).
    slow_radius : float
        Distance to the goal below which the desired speed ramps down linearly, m.
    v_des : float or None
        Cruise speed, m/s (default: the model's ``v_max``).
    """

    k_v: float = 2.0
    k_heading: float = 4.0
    k_omega: float = 2.0
    slow_radius: float = 0.5
    v_des: float | None = None


def pd_reference(model: Model, X: np.ndarray, goals: np.ndarray, gains: PDGains = PDGains()) -> np.ndarray:
    """Vectorised proportional-derivative reference input toward ``goals`` (B, 2).

    With ``e = g - p`` (from the reference point), ``d = |e|`` and the desired
    speed ``v_d = v_des min(1, d / slow_radius)``:

    * unicycle: ``a = k_v (v_d cos(psi) - v)``, ``alpha = k_heading psi - k_omega omega``,
      ``psi = wrap(atan2(e) - theta)``;
    * bicycle: ``a = k_v (v_d cos(psi) - v)``, ``beta = k_heading psi`` (the filter bounds it);
    * point2d: ``a = k_v (v_d e / d - v)``.
    """
    v_des = gains.v_des if gains.v_des is not None else float(getattr(model.params, "v_max", 1.0))
    try:
        law = _REFERENCES[model.name]
    except KeyError:
        raise C3BFInputError(f"pd_reference: no reference for model {model.name!r}; expected one of {sorted(_REFERENCES)}") from None
    pos = model.point(X).position
    e = goals - pos
    d = np.hypot(e[:, 0], e[:, 1])
    vd = v_des * np.minimum(1.0, d / gains.slow_radius)
    return law(X, e, d, vd, gains)


def _ref_point2d(X, e, d, vd, gains):
    unit = e / np.maximum(d, 1e-12)[:, None]
    return gains.k_v * (vd[:, None] * unit - X[:, 2:4])


def _ref_unicycle(X, e, d, vd, gains):
    psi = _wrap(np.arctan2(e[:, 1], e[:, 0]) - X[:, 2])
    a = gains.k_v * (vd * np.cos(psi) - X[:, 3])
    return np.stack([a, gains.k_heading * psi - gains.k_omega * X[:, 4]], axis=1)


def _ref_bicycle(X, e, d, vd, gains):
    psi = _wrap(np.arctan2(e[:, 1], e[:, 0]) - X[:, 2])
    a = gains.k_v * (vd * np.cos(psi) - X[:, 3])
    return np.stack([a, gains.k_heading * psi], axis=1)


#: reference law per model name: (X, e = goal - p_v, |e|, desired speed, gains) -> u_ref
_REFERENCES = {"unicycle": _ref_unicycle, "bicycle": _ref_bicycle, "bicycle-exact": _ref_bicycle, "point2d": _ref_point2d}


# --------------------------------------------------------------------------- result
@dataclass
class BatchResult:
    """Per-scenario outcome of :meth:`BatchSimulator.run` (arrays of length B).

    Attributes
    ----------
    collided : ndarray of bool
        True clearance went below zero at some integration step.
    min_clearance : ndarray
        Smallest true clearance over the run and all obstacles, m (``inf`` without obstacles).
    reached_goal : ndarray of bool
    time_to_goal : ndarray
        First time ``|p_v - g| <= goal_tol``, s (NaN if never).
    path_length : ndarray
        Length of the path of ``p_v`` until the goal (or the end), m.
    infeasible_steps : ndarray of int
        Control steps whose filter status was not ``"optimal"``.
    modified_steps : ndarray of int
        Control steps where the filter changed the reference.
    final_state : ndarray, shape (B, n)
    control_steps : int
        Control steps simulated (each scenario).
    wall_time_s : float
    positions : ndarray, shape (T + 1, B, 2) or None
        ``p_v`` at each control instant when recorded.
    """

    collided: np.ndarray
    min_clearance: np.ndarray
    reached_goal: np.ndarray
    time_to_goal: np.ndarray
    path_length: np.ndarray
    infeasible_steps: np.ndarray
    modified_steps: np.ndarray
    final_state: np.ndarray
    control_steps: int
    wall_time_s: float
    positions: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    @property
    def scenario_steps_per_second(self) -> float:
        """Throughput: scenarios x control steps / wall time."""
        return self.collided.size * self.control_steps / max(self.wall_time_s, 1e-12)

    def to_records(self) -> list[dict[str, Any]]:
        """One dict of plain Python numbers per scenario (JSON/CSV-ready)."""
        out = []
        for b in range(self.collided.size):
            out.append(
                {
                    "scenario": b,
                    "collided": bool(self.collided[b]),
                    "min_clearance": float(self.min_clearance[b]),
                    "reached_goal": bool(self.reached_goal[b]),
                    "time_to_goal_s": float(self.time_to_goal[b]),
                    "path_length_m": float(self.path_length[b]),
                    "infeasible_steps": int(self.infeasible_steps[b]),
                    "modified_steps": int(self.modified_steps[b]),
                }
            )
        return out


# ------------------------------------------------------------------------ simulator
class BatchSimulator:
    """Run B planar scenarios in lockstep (see module docstring).

    Parameters
    ----------
    model : Model or str
        ``"unicycle"``, ``"bicycle"`` or ``"point2d"`` (or such a Model).
    barrier : str, Barrier or None
        Barrier of the filter; ``None`` runs unfiltered (``u = clip(u_ref)``).
    gamma : float
        Class-K gain of the filter.
    dt : float
        Integration step, s.
    control_dt : float
        Control period, s (a multiple of ``dt``).
    duration : float
        Simulated time, s.
    goal_tol : float
        Goal radius, m.
    gains : PDGains
        Reference-controller gains.
    filter_options : dict, optional
        Extra keyword arguments of :class:`~c3bf.batch.BatchSafetyFilter`
        (``weights``, ``u_min``, ``u_max``, ``robot_radius``, ``margin``).
    backend : {"auto", "numba", "numpy"}
        Implementation of the filter and, with ``"numba"``, of the whole filtered
        loop (compiled PD reference, filter and RK4 with the metrics; the
        least-violation fallback still through DAQP): same operations, same
        results as ``"numpy"``.  ``"auto"`` picks numba when importable.
    parallel : bool
        Run the compiled filter on all cores (see :class:`~c3bf.batch.BatchSafetyFilter`).

    Examples
    --------
    >>> sim = BatchSimulator("unicycle", "c3bf", duration=5.0)
    >>> res = sim.run(x0, goals, centers, velocities, radii)  # doctest: +SKIP
    >>> res.collided.mean(), res.reached_goal.mean()  # doctest: +SKIP
    """

    def __init__(
        self,
        model: Model | str,
        barrier: Any = "c3bf",
        gamma: float = 1.0,
        dt: float = 0.01,
        control_dt: float = 0.05,
        duration: float = 20.0,
        goal_tol: float = 0.1,
        gains: PDGains = PDGains(),
        filter_options: dict | None = None,
        backend: str = "auto",
        parallel: bool = False,
    ) -> None:
        self.model = make_model(model) if isinstance(model, str) else model
        if self.model.name not in _PLANTS:
            raise C3BFInputError(
                f"BatchSimulator: expected one of {sorted(_PLANTS)}, got model {self.model.name!r}"
            )
        for name, val in (("dt", dt), ("control_dt", control_dt), ("duration", duration), ("goal_tol", goal_tol)):
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
                raise C3BFInputError(f"BatchSimulator {name}: expected a number > 0, got {val!r}")
        ratio = control_dt / dt
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise C3BFInputError(f"BatchSimulator: control_dt ({control_dt}) must be a multiple of dt ({dt})")
        self.dt, self.control_dt, self.duration, self.goal_tol = float(dt), float(control_dt), float(duration), float(goal_tol)
        self.substeps = int(round(ratio))
        self.gains = gains
        opts = dict(filter_options or {})
        opts.setdefault("backend", backend)
        opts.setdefault("parallel", parallel)
        self.filter = None if barrier is None else BatchSafetyFilter(self.model, barrier, gamma, **opts)
        #: implementation of the filtered loop: "numba" (compiled filter, reference and RK4) or "numpy"
        self.backend = "numpy" if self.filter is None else self.filter.backend
        single = self.filter.single if self.filter is not None else None
        self.u_min = self.model.u_min if single is None else single.u_min
        self.u_max = self.model.u_max if single is None else single.u_max
        rr = opts.get("robot_radius")
        self.robot_radius = self.model.default_radius if rr is None else float(rr)

    def run(
        self,
        x0: Any,
        goals: Any,
        centers: Any,
        velocities: Any = None,
        radii: Any = None,
        record: bool = False,
    ) -> BatchResult:
        """Simulate every scenario for ``duration`` seconds.

        Parameters
        ----------
        x0 : array_like, shape (B, n)
            Initial states.
        goals : array_like, shape (B, 2) or (2,)
            Goal positions of the reference point, m.
        centers : array_like, shape (B, N, 2) or (N, 2)
            Obstacle centres at t = 0, m.
        velocities : array_like, shape (B, N, 2) or (N, 2), optional
            Constant obstacle velocities, m/s (default static).
        radii : array_like, shape (B, N) or (N,)
            True obstacle radii, m.
        record : bool
            Keep ``p_v`` at each control instant (``BatchResult.positions``).
        """
        t_start = time.perf_counter()
        model = self.model
        X = np.array(x0, dtype=float)
        if X.ndim != 2 or X.shape[1] != model.n or not np.all(np.isfinite(X)):
            raise C3BFInputError(f"BatchSimulator x0: expected finite values of shape (B, {model.n}), got {X.shape}")
        B = X.shape[0]
        goals = np.broadcast_to(np.asarray(goals, dtype=float), (B, 2)).copy()
        C0 = np.asarray(centers, dtype=float)
        if C0.ndim == 2:
            C0 = np.broadcast_to(C0, (B,) + C0.shape)
        if C0.ndim != 3 or C0.shape[0] != B or C0.shape[2] != 2:
            raise C3BFInputError(f"BatchSimulator centers: expected shape (N, 2) or ({B}, N, 2), got {C0.shape}")
        N = C0.shape[1]
        Vc = np.zeros((B, N, 2)) if velocities is None else np.broadcast_to(np.asarray(velocities, dtype=float), (B, N, 2))
        if radii is None:
            raise C3BFInputError("BatchSimulator: expected radii (N,) or (B, N)")
        R = np.broadcast_to(np.asarray(radii, dtype=float), (B, N))
        steps = int(round(self.duration / self.control_dt))
        clear_r = R + self.robot_radius
        min_clear = np.full(B, np.inf)
        reached = np.zeros(B, dtype=bool)
        t_goal = np.full(B, np.nan)
        path = np.zeros(B)
        infeasible = np.zeros(B, dtype=np.int64)
        modified = np.zeros(B, dtype=np.int64)
        pos = model.point(X).position
        positions = [pos.copy()] if record else None

        def observe(pos: np.ndarray, C: np.ndarray, t: float) -> None:
            nonlocal min_clear
            if N:
                d = np.hypot(pos[:, None, 0] - C[..., 0], pos[:, None, 1] - C[..., 1]) - clear_r
                min_clear = np.minimum(min_clear, d.min(axis=1))
            hit = ~reached & (np.hypot(pos[:, 0] - goals[:, 0], pos[:, 1] - goals[:, 1]) <= self.goal_tol)
            t_goal[hit] = t
            reached[hit] = True

        observe(pos, C0, 0.0)
        if self.backend == "numba" and N:
            self._run_numba(X, goals, C0, Vc, R, clear_r, steps, pos, min_clear, reached, t_goal, path, infeasible,
                            modified, positions)
            steps_iter = range(0)
        else:
            steps_iter = range(steps)
        t = 0.0
        for k in steps_iter:
            Ck = C0 + Vc * t
            U_ref = pd_reference(model, X, goals, self.gains)
            if self.filter is not None and N:
                U, info = self.filter(X, U_ref, Ck, Vc, R)
                infeasible += info.status != "optimal"
                modified += info.modified
            else:
                U = np.clip(U_ref, self.u_min, self.u_max)
                modified += np.any(U != U_ref, axis=1)
            for _ in range(self.substeps):
                X = rk4_batch(model, X, U, self.dt)
                t += self.dt
                new_pos = model.point(X).position
                step_len = np.hypot(new_pos[:, 0] - pos[:, 0], new_pos[:, 1] - pos[:, 1])
                path += np.where(reached, 0.0, step_len)
                pos = new_pos
                observe(pos, C0 + Vc * t, t)
            t = (k + 1) * self.control_dt  # no drift of the control clock
            if record:
                positions.append(pos.copy())
        return BatchResult(
            collided=min_clear < 0.0,
            min_clearance=min_clear,
            reached_goal=reached,
            time_to_goal=t_goal,
            path_length=path,
            infeasible_steps=infeasible,
            modified_steps=modified,
            final_state=X,
            control_steps=steps,
            wall_time_s=time.perf_counter() - t_start,
            positions=np.stack(positions) if record else None,
            meta={"model": model.name, "barrier": None if self.filter is None else self.filter.barrier.name,
                  "dt": self.dt, "control_dt": self.control_dt, "duration": self.duration,
                  "backend": self.backend if N else "numpy"},
        )

    def _run_numba(self, X, goals, C0, Vc, R, clear_r, steps, pos, min_clear, reached, t_goal, path, infeasible,
                   modified, positions) -> None:
        """The loop of :meth:`run` with compiled kernels (updates the metric arrays in place).

        Same operations as the NumPy loop: ``t = k control_dt`` at each control step, obstacles at
        ``C0 + Vc t``, PD reference, filter (least-violation rows through DAQP), then the substeps
        of RK4 with the metrics observed after each (the clock advanced by ``dt`` per substep).
        """
        filt = self.filter
        kern = filt._kern
        kind, mpar = filt._kind, filt._mpar
        B = X.shape[0]
        filt._obstacles(B, C0, Vc, R, None)  # validate once (finite centres/velocities, radii > 0)
        g = self.gains
        v_des = g.v_des if g.v_des is not None else float(getattr(self.model.params, "v_max", 1.0))
        Xc = np.ascontiguousarray(X)
        C0c, Vcc, Rc = (np.ascontiguousarray(a, dtype=float) for a in (C0, Vc, R))
        clear_c = np.ascontiguousarray(clear_r, dtype=float)
        goals = np.ascontiguousarray(goals)
        U_ref = np.empty((B, 2))
        for k in range(steps):
            t = k * self.control_dt
            Ck = C0c + Vcc * t
            kern.pd_batch(kind, mpar, Xc, goals, v_des, g.k_v, g.k_heading, g.k_omega, g.slow_radius, U_ref)
            out = filt._solve_numba(Xc, U_ref, Ck, Vcc, Rc, None, False)
            U, code, mod = out[0], out[1], out[11]
            infeasible += code != 0
            modified += mod
            kern.integrate_batch(kind, mpar, Xc, U, self.dt, self.substeps, t, C0c, Vcc, clear_c, goals,
                                 self.goal_tol, pos, min_clear, reached, t_goal, path)
            if positions is not None:
                positions.append(pos.copy())
        X[...] = Xc


def random_scenarios(
    model: Model | str,
    batch: int,
    n_obstacles: int,
    seed: int = 0,
    length: float = 4.0,
    speed: float = 0.1,
    half_width: float = 1.0,
) -> dict[str, np.ndarray]:
    """Seeded random corridor scenarios for :meth:`BatchSimulator.run` (benchmarks, tests, studies).

    The robot starts at rest at the origin heading ``+x`` toward a goal
    ``length`` m ahead; obstacles (radius 0.15-0.3 m) are scattered in the
    corridor ``x in [0.8, length - 0.3]``, ``|y| <= half_width`` m and drift in random
    directions at up to ``speed`` m/s.  Returns the keyword arguments of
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
