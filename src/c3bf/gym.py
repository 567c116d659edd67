"""Gymnasium integration: a safety-filter wrapper, its vector version, and a small navigation env.

Requires ``gymnasium`` (extra ``gym``: ``pip install 'c3bf[gym]'``).

* :class:`SafetyFilterWrapper` applies a :class:`c3bf.SafetyFilter` to every
  action of an environment: the agent's action is the reference ``u_ref``,
  the environment receives the filtered ``u``, and ``info["safety_filter"]``
  reports the intervention (``u_ref``, ``u``, ``modified``, ``status``,
  ``min_h``).
* :class:`SafetyFilterVectorWrapper` does the same for a vector env, with a
  :class:`c3bf.batch.BatchSafetyFilter` (one call for all sub-envs) or a
  single filter applied sub-env by sub-env.
* :class:`C3BFNavEnv`: a unicycle (acceleration inputs) driving to a goal
  among constant-velocity circular obstacles, RK4 at ``dt`` under a
  zero-order hold of the action for ``control_dt``; seeded with
  ``reset(seed=...)``.  :func:`nav_state` and :func:`nav_obstacles` are the
  ``state_fn`` / ``obstacles_fn`` for it.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np

try:
    import gymnasium
    from gymnasium import spaces
except ImportError as exc:  # optional dependency
    raise ImportError("c3bf.gym needs gymnasium: pip install 'c3bf[gym]'") from exc

from c3bf.batch import BatchSafetyFilter
from c3bf.errors import C3BFInputError
from c3bf.filter import SafetyFilter
from c3bf.geometry import Obstacle
from c3bf.models import make_model
from c3bf.sim.integrate import rk4_step

__all__ = ["SafetyFilterWrapper", "SafetyFilterVectorWrapper", "C3BFNavEnv", "nav_state", "nav_obstacles"]


def _report(u_ref: np.ndarray, u: np.ndarray, status: str, modified: bool, min_h: float) -> dict[str, Any]:
    return {"u_ref": u_ref, "u": u, "modified": bool(modified), "status": str(status), "min_h": float(min_h)}


def _step_filtered(env: Any, u: np.ndarray, report: dict[str, Any]) -> tuple:
    """Step ``env`` with the filtered action ``u`` (cast to a Box space's dtype); ``info["safety_filter"] = report``."""
    space = env.action_space
    act = u.astype(space.dtype) if isinstance(space, spaces.Box) else u
    obs, reward, terminated, truncated, info = env.step(act)
    info = dict(info)
    info["safety_filter"] = report
    return obs, reward, terminated, truncated, info


class SafetyFilterWrapper(gymnasium.Wrapper):
    """Filter every action through a CBF-QP safety filter.

    Parameters
    ----------
    env : gymnasium.Env
        Its action is the model's input ``u`` (shape ``(m,)``).
    filter : SafetyFilter
    state_fn : callable
        ``state_fn(env.unwrapped) -> x`` (shape ``(n,)``), the model state now.
    obstacles_fn : callable
        ``obstacles_fn(env.unwrapped) -> list[Obstacle]`` seen now.

    The step's ``info`` gets ``info["safety_filter"] = {"u_ref", "u",
    "modified", "status", "min_h"}``; ``self.interventions`` counts the
    modified steps since the last reset.
    """

    def __init__(
        self,
        env: gymnasium.Env,
        filter: SafetyFilter,
        state_fn: Callable[[Any], Any],
        obstacles_fn: Callable[[Any], Sequence[Obstacle]],
    ) -> None:
        super().__init__(env)
        if not isinstance(filter, SafetyFilter):
            raise C3BFInputError(f"SafetyFilterWrapper: expected a c3bf.SafetyFilter, got {type(filter).__name__}")
        self.filter = filter
        self.state_fn = state_fn
        self.obstacles_fn = obstacles_fn
        self.interventions = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self.interventions = 0
        return self.env.reset(seed=seed, options=options)

    def step(self, action: Any):
        u_ref = np.asarray(action, dtype=float).reshape(-1)
        base = self.env.unwrapped
        u, finfo = self.filter(self.state_fn(base), u_ref, list(self.obstacles_fn(base)))
        self.interventions += int(finfo.modified)
        return _step_filtered(self.env, u, _report(u_ref, u, finfo.status, finfo.modified, finfo.min_h))


class SafetyFilterVectorWrapper(gymnasium.vector.VectorWrapper):
    """:class:`SafetyFilterWrapper` for a vector env (actions of shape (B, m)).

    Parameters
    ----------
    env : gymnasium.vector.VectorEnv
        E.g. a ``SyncVectorEnv`` (its sub-envs are ``env.envs``).
    filter : BatchSafetyFilter or SafetyFilter
        A batched filter is called once for all sub-envs; a single filter once per sub-env.
    state_fn : callable
        ``state_fn(sub_env.unwrapped) -> x`` for one sub-env.
    obstacles_fn : callable
        ``obstacles_fn(sub_env.unwrapped) -> list[Obstacle]`` (circles; every sub-env the same count
        when the filter is batched).

    ``info["safety_filter"]`` holds arrays over the sub-envs (``u_ref`` (B, m), ``u``,
    ``modified`` (B,), ``status`` (B,), ``min_h`` (B,)).
    """

    def __init__(self, env: Any, filter: Any, state_fn: Callable, obstacles_fn: Callable) -> None:
        super().__init__(env)
        if not isinstance(filter, (SafetyFilter, BatchSafetyFilter)):
            raise C3BFInputError(
                f"SafetyFilterVectorWrapper: expected a SafetyFilter or BatchSafetyFilter, got {type(filter).__name__}"
            )
        if not hasattr(env, "envs"):
            raise C3BFInputError("SafetyFilterVectorWrapper: expected a vector env with sub-envs in .envs (SyncVectorEnv)")
        self.filter = filter
        self.state_fn = state_fn
        self.obstacles_fn = obstacles_fn

    def step(self, actions: Any):
        U = np.asarray(actions, dtype=float)
        subs = [e.unwrapped for e in self.env.envs]
        X = np.array([self.state_fn(s) for s in subs], dtype=float)
        obs_lists = [list(self.obstacles_fn(s)) for s in subs]
        if isinstance(self.filter, BatchSafetyFilter):
            C = np.array([[o.center for o in ol] for ol in obs_lists], dtype=float).reshape(len(subs), -1, 2)
            V = np.array([[o.velocity for o in ol] for ol in obs_lists], dtype=float).reshape(C.shape)
            R = np.array([[o.radius for o in ol] for ol in obs_lists], dtype=float).reshape(C.shape[:2])
            u, binfo = self.filter(X, U, C, V, R)
            status, modified, min_h = binfo.status, binfo.modified, binfo.min_h
        else:
            res = [self.filter(x, ur, ol) for x, ur, ol in zip(X, U, obs_lists)]
            u = np.array([r[0] for r in res])
            status = np.array([r[1].status for r in res])
            modified = np.array([r[1].modified for r in res])
            min_h = np.array([r[1].min_h for r in res])
        return _step_filtered(self.env, u, {"u_ref": U, "u": u, "modified": np.asarray(modified, dtype=bool),
                                            "status": np.asarray(status), "min_h": np.asarray(min_h, dtype=float)})


class C3BFNavEnv(gymnasium.Env):
    """Unicycle to a goal among moving circular obstacles (see module docstring).

    Observation (float32): ``[x, y, theta, v, omega, g_x - x, g_y - y,`` then per
    obstacle ``c_x - x, c_y - y, cdot_x, cdot_y, radius]``.  Action (float32):
    ``[a, alpha]`` within the unicycle's bounds (clipped).  Reward: progress
    toward the goal (m) per step, ``+10`` at the goal, ``-10`` on collision
    (true clearance of the robot disc < 0).  Terminates at the goal or on
    collision; truncates after ``max_steps``.

    Parameters
    ----------
    n_obstacles : int
    max_steps : int
    control_dt, dt : float
        Control period and RK4 step, s.
    obstacle_speed : float
        Largest obstacle speed, m/s.
    """

    metadata = {"render_modes": []}

    def __init__(self, n_obstacles: int = 3, max_steps: int = 400, control_dt: float = 0.05, dt: float = 0.01,
                 obstacle_speed: float = 0.1) -> None:
        super().__init__()
        self.model = make_model("unicycle")
        self.n_obstacles = int(n_obstacles)
        self.max_steps = int(max_steps)
        self.control_dt, self.dt = float(control_dt), float(dt)
        self.substeps = max(1, int(round(control_dt / dt)))
        self.obstacle_speed = float(obstacle_speed)
        self.goal_tol = 0.15
        lo, hi = self.model.u_min.astype(np.float32), self.model.u_max.astype(np.float32)
        self.action_space = spaces.Box(lo, hi, dtype=np.float32)
        dim = 7 + 5 * self.n_obstacles
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(dim,), dtype=np.float32)
        self.state = np.zeros(5)
        self.goal = np.zeros(2)
        self.centers = np.zeros((self.n_obstacles, 2))
        self.velocities = np.zeros((self.n_obstacles, 2))
        self.radii = np.zeros(self.n_obstacles)
        self.steps = 0

    # -------------------------------------------------------------- helpers
    def position(self) -> np.ndarray:
        """Reference point ``p_v`` of the robot, m."""
        return self.model.position(self.state)

    def obstacles(self) -> list[Obstacle]:
        """The obstacles now (``c3bf.Obstacle``)."""
        return [Obstacle(c, velocity=v, radius=float(r)) for c, v, r in zip(self.centers, self.velocities, self.radii)]

    def clearance(self) -> float:
        """Smallest true clearance between the robot disc and the obstacles, m."""
        if self.n_obstacles == 0:
            return float("inf")
        d = np.linalg.norm(self.centers - self.position(), axis=1) - self.radii - self.model.default_radius
        return float(d.min())

    def _obs(self) -> np.ndarray:
        x = self.state
        parts = [x, self.goal - x[:2]]
        for c, v, r in zip(self.centers, self.velocities, self.radii):
            parts.append(np.concatenate([c - x[:2], v, [r]]))
        return np.concatenate(parts).astype(np.float32)

    # ------------------------------------------------------------------ API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        self.state = np.zeros(5)
        self.state[2] = rng.uniform(-0.3, 0.3)
        self.goal = np.array([rng.uniform(2.5, 3.5), rng.uniform(-0.5, 0.5)])
        n = self.n_obstacles
        self.centers = np.stack([rng.uniform(0.8, 2.5, n), rng.uniform(-0.8, 0.8, n)], axis=1).reshape(n, 2)
        ang = rng.uniform(0, 2 * np.pi, n)
        sp = rng.uniform(0, self.obstacle_speed, n)
        self.velocities = np.stack([sp * np.cos(ang), sp * np.sin(ang)], axis=1).reshape(n, 2)
        self.radii = rng.uniform(0.1, 0.25, n)
        self.steps = 0
        return self._obs(), {"clearance": self.clearance()}

    def step(self, action: Any):
        u = np.clip(np.asarray(action, dtype=float).reshape(2), self.model.u_min, self.model.u_max)
        before = float(np.linalg.norm(self.goal - self.position()))
        plant = self.model.plant().dynamics
        collided = False
        for _ in range(self.substeps):
            self.state = rk4_step(plant, self.state, u, self.dt)
            self.centers = self.centers + self.velocities * self.dt
            collided |= self.clearance() < 0.0
        self.steps += 1
        dist = float(np.linalg.norm(self.goal - self.position()))
        reached = dist <= self.goal_tol
        reward = (before - dist) + (10.0 if reached else 0.0) - (10.0 if collided else 0.0)
        terminated = bool(reached or collided)
        truncated = bool(self.steps >= self.max_steps and not terminated)
        info = {"clearance": self.clearance(), "collided": bool(collided), "reached_goal": bool(reached)}
        return self._obs(), float(reward), terminated, truncated, info


def nav_state(env: C3BFNavEnv) -> np.ndarray:
    """``state_fn`` for :class:`C3BFNavEnv`: the unicycle state."""
    return env.state


def nav_obstacles(env: C3BFNavEnv) -> list[Obstacle]:
    """``obstacles_fn`` for :class:`C3BFNavEnv`: its obstacles now."""
    return env.obstacles()
