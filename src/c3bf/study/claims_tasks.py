"""Simulation tasks of the claims study (:mod:`c3bf.study.claims`): pure, seeded, picklable.

Every task is a module-level function of plain arguments that returns a list of
plain dicts (one per encounter), so the same task list gives the same results on
joblib workers, Ray tasks or in-process; the orchestrator sorts nothing and
relies on task order only.

Outcome of one run (min over the run of the *true* clearance ``c`` between the
robot's disc/sphere and the obstacles' real shapes, checked after every RK4
sub-step of the integration, i.e. between control instants too):

* ``crash``: ``c < -1 mm`` (:data:`CRASH_DEPTH`);
* ``overlap``: ``c < -1 um`` (:data:`NUMERICAL_DEPTH`) -- crashes included;
* ``numerical``: ``-1 um <= c < 0`` (a floating-point graze of a barrier that
  rides ``h = 0`` under the zero-order hold: reported, not counted as an overlap).

Encounters
----------
* planar Monte Carlo: :func:`c3bf.study.generators.generate_sample`;
* quadrotor Monte Carlo with spheres: :func:`quadrotor_sample` (the same
  recipe in 3D: obstacles aimed at a point of the path with a lateral offset in
  both normal directions);
* quadrotor with cylinders: :func:`cylinder_case` (length, axis, offset and
  velocity drawn per case), run by the single-run simulator
  :func:`c3bf.sim.simulate` (the batch simulator has no cylinders);
* fast-oncoming grid: :func:`oncoming_arrays` (offset x obstacle speed);
* multi-agent swaps: :func:`swap_scenario` (N point masses on a circle, each
  aimed at its antipode).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from c3bf.barriers.base import make_barrier, stack_obstacles
from c3bf.geometry import Obstacle
from c3bf.models.base import make_model
from c3bf.sim.batch import BatchSimulator
from c3bf.study.generators import MODEL_SPECS, generate_sample, initial_state, sample_rng

__all__ = [
    "CRASH_DEPTH",
    "NUMERICAL_DEPTH",
    "Setting",
    "QuadSample",
    "quadrotor_sample",
    "cylinder_case",
    "oncoming_arrays",
    "swap_scenario",
    "mc_task",
    "mc_runs_task",
    "grid_task",
    "cylinder_task",
    "swap_task",
    "oracle_task",
    "validity_task",
    "validity_own_task",
    "degenerate_task",
    "outcome",
    "start_safe",
    "STUDY_TIMING",
]

#: a run deeper than this (m) is a crash
CRASH_DEPTH = 1e-3
#: overlaps shallower than this (m) are numerical grazes
NUMERICAL_DEPTH = 1e-6
#: control period (s) and RK4 sub-steps per period of each model in the study (clearance after each sub-step);
#: the car gets the fine check (10 sub-steps of 5 ms at 20 Hz)
STUDY_TIMING = {
    "unicycle": (0.05, 2),
    "point2d": (0.05, 2),
    "bicycle": (0.05, 10),
    "quadrotor": (0.02, 4),
}
#: initial speed of the swapping agents, m/s
START_SPEED = 1.0
#: the fast-oncoming grid: control period and sub-steps (faster than the Monte Carlo: obstacles up to 4 m/s)
GRID_TIMING = {"unicycle": (0.05, 5), "point2d": (0.02, 4), "quadrotor": (0.02, 4)}


@dataclass(frozen=True)
class Setting:
    """Filter setting of one run: barrier options, class-K gain, QP weights, state limits."""

    gamma: float = 1.0
    weights: tuple[float, ...] | None = None  # None: W = I
    limits: bool = True
    barrier_params: tuple[tuple[str, float], ...] = ()

    @property
    def key(self) -> str:
        w = "I" if self.weights is None else "diag(" + ",".join(f"{v:g}" for v in self.weights) + ")"
        bp = "".join(f",{k}={v:g}" for k, v in self.barrier_params)
        return f"gamma={self.gamma:g},W={w},limits={'on' if self.limits else 'off'}{bp}"

    def barrier(self, name: str):
        return make_barrier(name, **dict(self.barrier_params))


def outcome(min_clearance: float) -> dict[str, bool]:
    """``crash`` / ``overlap`` / ``numerical`` flags of a run's minimum true clearance (module docstring)."""
    c = float(min_clearance)
    return {"crash": c < -CRASH_DEPTH, "overlap": c < -NUMERICAL_DEPTH, "numerical": -NUMERICAL_DEPTH <= c < 0.0}


def start_safe(model: Any, barrier: Any, x0: np.ndarray, obstacles: Sequence[Obstacle]) -> bool:
    """``min_j h_b(x0) >= 0`` for the barrier object (and ``|p|^2 >= r^2``): the start is in ITS safe set."""
    if not obstacles:
        return True
    arr = stack_obstacles(list(obstacles), model.dim, model.default_radius, 0.0, barrier)
    lie = barrier.lie_batch(model, x0, arr)
    q = np.einsum("nd,nd->n", lie.p, lie.p) - lie.r**2
    return bool(lie.h.min() >= 0.0 and q.min() >= 0.0)


# ----------------------------------------------------------------------------- encounters
@dataclass(frozen=True)
class QuadSample:
    """One quadrotor encounter with spheres (the attributes the batch runner and the oracle read)."""

    index: int
    x0: np.ndarray
    goal: np.ndarray
    centers: np.ndarray
    velocities: np.ndarray
    radii: np.ndarray
    horizon_s: float
    n_obstacles: int = field(default=0)

    def obstacles(self) -> list[Obstacle]:
        return [Obstacle(c, v, radius=float(r)) for c, v, r in zip(self.centers, self.velocities, self.radii)]


def _unit_normals(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n1 = np.array([-d[1], d[0], 0.0])
    n1 /= np.linalg.norm(n1)
    return n1, np.cross(d, n1)


def quadrotor_sample(seed: int, index: int, n_obstacles: tuple[int, int] = (1, 8)) -> QuadSample:
    """Quadrotor encounter ``index`` of ``seed`` with 1-8 moving spheres.

    Start ``(0, 0, 1) + U(-0.3, 0.3)^3`` m at rest or cruising (``U(0, 0.6)`` m/s
    along the path), goal at ``L ~ U(4, 6)`` m in a horizontal direction
    ``psi ~ U(-pi, pi)``; each sphere (radius ``U(0.1, 0.3)`` m) is of kind
    static / toward / across / along at ``rho U(0.5, 1)`` m/s, ``rho ~ U(0, 1.5)``,
    aimed at the point ``f L`` along the path (``f ~ U(0.2, 0.85)``) plus offsets
    ``U(-1.5, 1.5) (r + w/2)`` along both normals, reached at ``f L / 0.6 m/s``
    (+-20 %).  Placements within 5 cm of the start are redrawn (up to 30 times).
    Horizon ``2 L / 0.6 + 4`` s.
    """
    model = make_model("quadrotor")
    R = model.default_radius
    rng = sample_rng(seed, index + 1_000_000)
    psi = rng.uniform(-math.pi, math.pi)
    d = np.array([math.cos(psi), math.sin(psi), 0.0])
    n1, n2 = _unit_normals(d)
    L = rng.uniform(4.0, 6.0)
    start = np.array([0.0, 0.0, 1.0]) + rng.uniform(-0.3, 0.3, 3)
    goal = start + L * d
    x0 = np.zeros(12)
    x0[:3] = start
    if rng.uniform() < 0.5:
        x0[3:6] = rng.uniform(0.0, 0.6) * d
    x0[8] = psi
    v_ref = 0.6
    rho = rng.uniform(0.0, 1.5)
    K = int(rng.integers(n_obstacles[0], n_obstacles[1] + 1))
    C, V, Rr = np.empty((K, 3)), np.empty((K, 3)), np.empty(K)
    for j in range(K):
        kind = ("static", "toward", "across", "along")[rng.integers(4)]
        for _ in range(30):
            r = rng.uniform(0.1, 0.3)
            spd = 0.0 if kind == "static" else rho * rng.uniform(0.5, 1.0)
            dirn = {"static": 0.0 * d, "toward": -d, "along": d}.get(kind)
            if dirn is None:
                dirn = n1 if rng.uniform() < 0.5 else -n1
            f = rng.uniform(0.2, 0.85)
            e = start + f * L * d + (r + R) * (rng.uniform(-1.5, 1.5) * n1 + rng.uniform(-1.5, 1.5) * n2)
            t_enc = f * L / v_ref * (1.0 + rng.uniform(-0.2, 0.2))
            vel = spd * dirn
            c0 = e - vel * t_enc
            if np.linalg.norm(c0 - start) - r - R > 0.05 and np.linalg.norm(c0 - goal) - r - R > 0.3:
                break
        C[j], V[j], Rr[j] = c0, vel, r
    return QuadSample(int(index), x0, goal, C, V, Rr, float(2.0 * L / v_ref + 4.0), K)


def cylinder_case(seed: int, index: int) -> dict[str, Any]:
    """Quadrotor and one long cylinder: case ``index`` of ``seed`` (a scenario dict for :func:`c3bf.sim.simulate`).

    The quadrotor starts at ``(0, 0, 1)`` m cruising at 0.6 m/s towards ``(4, 0, 1.05)``;
    a cylinder of radius ``U(0.05, 0.15)`` m and length ``U(0.5, 3)`` m with axis
    vertical, horizontal across the path, or random (1/3 each) is centred at
    ``x ~ U(1.6, 2.4)`` m with offset ``U(-1, 1) (r + w/2)`` normal to the path
    (along ``y``, and along ``z`` for the horizontal axis), static with
    probability 1/2, else moving toward the robot or across at ``U(0.1, 0.8)`` m/s.
    """
    rng = sample_rng(seed, index + 2_000_000)
    R = make_model("quadrotor").default_radius
    r = rng.uniform(0.05, 0.15)
    length = rng.uniform(0.5, 3.0)
    kind = ("vertical", "across", "random")[rng.integers(3)]
    if kind == "vertical":
        axis, off_dir = np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])
    elif kind == "across":
        axis, off_dir = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    else:
        z = rng.normal(size=3)
        axis = z / np.linalg.norm(z)
        off_dir = np.cross(axis, [1.0, 0.0, 0.0])
        off_dir = off_dir / np.linalg.norm(off_dir) if np.linalg.norm(off_dir) > 1e-6 else np.array([0.0, 1.0, 0.0])
    offset = rng.uniform(-1.0, 1.0) * (r + R)
    center = np.array([rng.uniform(1.6, 2.4), 0.0, 1.0]) + offset * off_dir
    motion = ("static", "toward", "across")[rng.integers(3)] if rng.uniform() >= 0.5 else "static"
    spd = rng.uniform(0.1, 0.8)
    vel = {"static": [0.0, 0.0, 0.0], "toward": [-spd, 0.0, 0.0], "across": list(spd * off_dir)}[motion]
    center = center - np.asarray(vel) * 2.0  # at the path about when the robot gets there
    return {
        "name": f"claims_cylinder_{index}",
        "description": "claims study: quadrotor past one long cylinder",
        "duration": 9.0,
        "dt": 0.005,
        "control_rate": 50.0,
        "robot": {"model": "quadrotor", "state": [0.0, 0.0, 1.0, 0.6, 0, 0, 0, 0, 0, 0, 0, 0]},
        "reference": {"type": "goal", "goal": [4.0, 0.0, 1.05], "speed": 0.6, "tolerance": 0.1},
        "filter": {"barrier": "c3bf-projection", "gamma": 1.0},
        "obstacles": [{"name": "cylinder", "shape": "cylinder", "center": [float(v) for v in center],
                       "axis": [float(v) for v in axis], "radius": float(r), "height": float(length),
                       "velocity": [float(v) for v in vel]}],
        "_features": {"length_m": round(float(length), 4), "axis": kind, "offset_m": round(float(offset), 4),
                      "motion": motion, "speed_mps": round(float(spd), 4) if motion != "static" else 0.0},
    }


def oncoming_arrays(model_name: str, offsets: Sequence[float], speeds: Sequence[float]) -> dict[str, Any]:
    """The fast-oncoming grid (offset x obstacle speed) of one model as batch-simulator arrays.

    * unicycle: TurtleBot cruising at 0.15 m/s along ``+x``, goal 8 m ahead, obstacle of
      radius 0.25 m starting 5 m ahead at lateral offset ``y`` moving at ``-s`` (the
      scenario ``unicycle_fast_oncoming``), horizon 10 s;
    * point2d (``v_max = 1.2`` m/s): cruising at 1 m/s, goal 8 m ahead, radius 0.3 m
      obstacle from 10 m ahead (``point2d_fast_oncoming``), horizon 6 s;
    * quadrotor: cruising at 0.5 m/s at 1 m height, goal 8 m ahead, a 0.15 m sphere from
      4 m ahead (``quadrotor_oncoming``), horizon 7 s.
    """
    grid = [(float(o), float(s)) for s in speeds for o in offsets]
    B = len(grid)
    if model_name == "unicycle":
        model = make_model("unicycle")
        x0 = np.tile(initial_state(model, np.zeros(2), 0.0, 0.15), (B, 1))
        goal, c0, rad, T, d = [8.0, 0.0], [5.0, 0.0], 0.25, 10.0, 2
    elif model_name == "point2d":
        model = make_model("point2d", v_max=1.2)
        x0 = np.tile([0.0, 0.0, 1.0, 0.0], (B, 1))
        goal, c0, rad, T, d = [8.0, 0.0], [10.0, 0.0], 0.3, 6.0, 2
    elif model_name == "quadrotor":
        model = make_model("quadrotor")
        x = np.zeros(12)
        x[2], x[3] = 1.0, 0.5
        x0 = np.tile(x, (B, 1))
        goal, c0, rad, T, d = [8.0, 0.0, 1.0], [4.0, 0.0, 1.0], 0.15, 7.0, 3
    else:  # pragma: no cover - internal
        raise ValueError(model_name)
    C = np.tile(np.asarray(c0, float), (B, 1, 1)).reshape(B, 1, d)
    V = np.zeros((B, 1, d))
    for i, (o, s) in enumerate(grid):
        C[i, 0, 1] += o
        V[i, 0, 0] = -s
    return {"model": model, "x0": x0, "goals": np.tile(goal, (B, 1)).astype(float), "centers": C, "velocities": V,
            "radii": np.full((B, 1), rad), "horizon": float(T), "grid": grid}


def swap_scenario(n_agents: int, seed: int, barrier: str, gamma: float = 1.0) -> dict[str, Any]:
    """N point masses (``v_max`` 1 m/s) on a circle of radius ``max(2, 0.4 N)`` m swapping to their antipodes.

    Starts cruising at :data:`START_SPEED` towards the antipode (as ``point2d_swap``), angles ``2 pi k / N`` plus a seeded jitter ``U(-0.02, 0.02)`` rad (breaks the
    exact symmetry, where every barrier's QP has ties); the goal law at 1 m/s; 20 Hz control, RK4 at
    10 ms; horizon ``2 (2 R_c) / 1 m/s + 8`` s; margin 0.
    """
    rng = sample_rng(seed, 3_000_000 + n_agents)
    Rc = max(2.0, 0.4 * n_agents)
    ang = 2.0 * math.pi * np.arange(n_agents) / n_agents + rng.uniform(-0.02, 0.02, n_agents)
    pos = np.stack([Rc * np.cos(ang), Rc * np.sin(ang)], axis=1)
    vel = -pos / Rc * START_SPEED  # cruising towards the antipode (from rest C3BF does not start: issue 9)
    agents = [{"name": f"a{k}", "state": [float(pos[k, 0]), float(pos[k, 1]), float(vel[k, 0]), float(vel[k, 1])],
               "reference": {"type": "goal", "goal": [float(-pos[k, 0]), float(-pos[k, 1])], "speed": 1.0}}
              for k in range(n_agents)]
    first = agents[0]
    return {
        "name": f"claims_swap_{n_agents}",
        "description": "claims study: N point masses swap places across a circle",
        "duration": float(4.0 * Rc + 8.0),
        "dt": 0.01,
        "control_rate": 20.0,
        "robot": {"name": first["name"], "model": "point2d", "state": first["state"]},
        "reference": first["reference"],
        "filter": {"barrier": barrier, "gamma": float(gamma), "margin": 0.0},
        "agents": agents[1:],
    }


# ----------------------------------------------------------------------------- tasks
def _padded(samples: Sequence[Any], d: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    B = len(samples)
    K = max(int(s.n_obstacles) for s in samples)
    C, V, R, M = np.zeros((B, K, d)), np.zeros((B, K, d)), np.ones((B, K)), np.zeros((B, K), dtype=bool)
    for i, s in enumerate(samples):
        k = int(s.n_obstacles)
        C[i, :k], V[i, :k], R[i, :k], M[i, :k] = s.centers, s.velocities, s.radii, True
    return C, V, R, M


def _samples(model_name: str, seed: int, indices: Sequence[int]) -> list[Any]:
    if model_name == "quadrotor":
        return [quadrotor_sample(seed, int(i)) for i in indices]
    return [generate_sample(model_name, seed, int(i)) for i in indices]


def _simulator(model: Any, barrier: Any, setting: Setting, control_dt: float, substeps: int, goal_tol: float):
    return BatchSimulator(
        model, barrier, setting.gamma, 0.0, weights=None if setting.weights is None else np.diag(setting.weights),
        control_dt=control_dt, substeps=substeps, stop_clearance=-CRASH_DEPTH, goal_tol=goal_tol,
        filter_options={"limits": bool(setting.limits)},
    )


def _rows(res: Any, i: int) -> dict[str, Any]:
    mc = float(res.min_clearance[i])
    return {
        "min_clearance_m": mc,
        **outcome(mc),
        "reached_goal": bool(res.reached_goal[i]),
        "time_to_goal_s": float(res.time_to_goal[i]),
        "any_infeasible": bool(res.infeasible_steps[i] > 0),
        "peak_speed_mps": float(res.peak_speed[i]),
    }


def mc_runs_task(model_name: str, runs: Sequence[tuple[str, str, Setting]], seed: int,
                 indices: Sequence[int]) -> dict[str, list[dict]]:
    """Monte-Carlo runs of encounters ``indices`` under several barriers and settings: ``{key: rows}``.

    ``runs`` lists ``(key, barrier, setting)``; the encounters are drawn once and every run
    simulates all of them as ONE batch of the batch simulator (its compiled loop for the
    planar models), so the cost per encounter is the simulation's alone.  Each run's rows
    (one dict per encounter, in the order of ``indices``) have the keys of :func:`mc_task`.
    A row is a function of its encounter, barrier and setting only: the simulator treats
    rows independently, so neither the batch size nor the grouping of runs changes it.
    """
    warnings.simplefilter("ignore")
    model = make_model(model_name)
    samples = _samples(model_name, seed, indices)
    cdt, sub = STUDY_TIMING[model_name]
    goal_tol = MODEL_SPECS[model_name].goal_tol if model_name in MODEL_SPECS else 0.1
    C, V, R, M = _padded(samples, model.dim)
    X0 = np.stack([s.x0 for s in samples])
    G = np.stack([s.goal for s in samples])
    H = np.array([s.horizon_s for s in samples])
    obs = [s.obstacles() for s in samples]
    cone = make_barrier("c3bf")
    in_cone = [start_safe(model, cone, s.x0, o) for s, o in zip(samples, obs)]
    own: dict[tuple, list[bool]] = {}  # the start-safe flags depend on the barrier and its options only
    out: dict[str, list[dict]] = {}
    for key, barrier, setting in runs:
        bar = setting.barrier(barrier)
        tag = (barrier, setting.barrier_params)
        if tag not in own:
            own[tag] = [start_safe(model, bar, s.x0, o) for s, o in zip(samples, obs)]
        res = _simulator(model, bar, setting, cdt, sub, goal_tol).run(X0, G, C, V, R, mask=M, horizon=H)
        out[key] = [{"sample": int(s.index), **_rows(res, i), "start_safe_own": own[tag][i],
                     "start_in_cone": in_cone[i], "n_obstacles": int(s.n_obstacles)} for i, s in enumerate(samples)]
    return out


def mc_task(model_name: str, barrier: str, setting: Setting, seed: int, indices: Sequence[int]) -> list[dict]:
    """Monte-Carlo runs of encounters ``indices`` with one barrier and setting: one dict per encounter.

    Keys: ``sample``, the outcome flags (:func:`outcome`), ``min_clearance_m``, ``reached_goal``,
    ``any_infeasible``, ``peak_speed_mps``, ``start_safe_own`` (start in this barrier's own safe set,
    with its options), ``start_in_cone`` (start in C3BF's safe set: outside every collision cone),
    ``n_obstacles``.  (:func:`mc_runs_task` with one run.)
    """
    return mc_runs_task(model_name, [("run", barrier, setting)], seed, indices)["run"]


def grid_task(model_name: str, barrier: str, setting: Setting, offsets: Sequence[float],
              speeds: Sequence[float]) -> list[dict]:
    """The fast-oncoming grid of one model, barrier and setting: one dict per (offset, speed)."""
    warnings.simplefilter("ignore")
    a = oncoming_arrays(model_name, offsets, speeds)
    cdt, sub = GRID_TIMING[model_name]
    sim = _simulator(a["model"], setting.barrier(barrier), setting, cdt, sub, 0.1)
    res = sim.run(a["x0"], a["goals"], a["centers"], a["velocities"], a["radii"], horizon=a["horizon"])
    return [{"offset_m": o, "speed_mps": s, **_rows(res, i)} for i, (o, s) in enumerate(a["grid"])]


def cylinder_task(barrier: str, setting: Setting, seed: int, indices: Sequence[int]) -> list[dict]:
    """Quadrotor and one long cylinder (:func:`cylinder_case`), single-run simulator: one dict per case."""
    warnings.simplefilter("ignore")
    from c3bf.scenarios.loader import parse_scenario
    from c3bf.sim.engine import simulate
    from c3bf.sim.metrics import compute_metrics

    out = []
    for i in indices:
        case = cylinder_case(seed, int(i))
        feats = case.pop("_features")
        case["filter"] = {"barrier": barrier, "gamma": setting.gamma, "margin": 0.0, "limits": bool(setting.limits)}
        if setting.barrier_params:
            case["filter"]["options"] = dict(setting.barrier_params)
        m = compute_metrics(simulate(parse_scenario(case, f"<claims cylinder {i}>")))
        mc = float(m["min_clearance_m"])
        out.append({"sample": int(i), **feats, "min_clearance_m": mc, **outcome(mc),
                    "reached_goal": bool(m["reached_goal"]), "any_infeasible": bool(m["infeasible_steps"] > 0),
                    "path_length_m": float(m["path_length_m"])})
    return out


def swap_task(n_agents: int, barrier: str, setting: Setting, seed: int) -> list[dict]:
    """N-agent swap (:func:`swap_scenario`): one dict per agent (its clearance to every other agent)."""
    warnings.simplefilter("ignore")
    from c3bf.scenarios.loader import parse_scenario
    from c3bf.sim.engine import simulate
    from c3bf.sim.metrics import compute_metrics

    sc = swap_scenario(n_agents, seed, barrier, setting.gamma)
    sc["filter"]["limits"] = bool(setting.limits)
    m = compute_metrics(simulate(parse_scenario(sc, f"<claims swap {n_agents}>"), allow_long=True))
    out = []
    for k, a in enumerate(m.get("agents", [m])):
        mc = float(a["min_clearance_m"])
        out.append({"agent": k, "n_agents": n_agents, "min_clearance_m": mc, **outcome(mc),
                    "reached_goal": bool(a["reached_goal"]), "any_infeasible": bool(a["infeasible_steps"] > 0)})
    return out


def oracle_task(model_name: str, seed: int, indices: Sequence[int], limits: bool = True) -> list[dict]:
    """Avoidability verdicts of encounters ``indices`` (:func:`c3bf.study.oracle.avoidable`), one dict each.

    Raises ImportError when the oracle module is not there (the orchestrator then records "not-tested").
    """
    warnings.simplefilter("ignore")
    from c3bf.study.oracle import avoidable

    out = []
    for s in _samples(model_name, seed, indices):  # one call per encounter: its verdict is independent of chunking
        res = avoidable(model_name, [s], limits=limits, seed=int(seed) * 1_000_003 + int(s.index))
        out.append({"sample": int(s.index), "verdict": str(res.verdicts[0].verdict)})
    return out


def validity_task(samples: int, seed: int) -> dict[str, list[dict]]:
    """Table I sampled on the domain ``D`` (:func:`c3bf.study.validity.validity_table`): ``{"validity|table": rows}``."""
    warnings.simplefilter("ignore")
    from c3bf.study.validity import validity_table

    return {"validity|table": validity_table(samples, seed)}


def validity_own_task(samples: int, seed: int) -> dict[str, list[dict]]:
    """Every Table I row sampled on the barrier's own safe set (``h >= 0``): ``{"validity|own": rows}``.

    Row ``i`` of :data:`c3bf.study.validity.ROWS` draws from child ``i`` of ``SeedSequence(seed + 7)``;
    the extra rows are skipped (one dict per paper row, in order).
    """
    warnings.simplefilter("ignore")
    from dataclasses import replace

    from c3bf.study import validity as V

    seeds = np.random.SeedSequence(seed + 7).spawn(len(V.ROWS))
    return {"validity|own": [V._evaluate(replace(spec, domain="C"), samples, np.random.default_rng(s), 1.0)
                             for spec, s in zip(V.ROWS, seeds) if not spec.extra]}


def degenerate_task(seed: int, row: int) -> dict[str, list[dict]]:
    """The constructed state on ``{L_g h = 0}`` of Table I row ``row`` (:func:`c3bf.study.validity.degenerate_states`)."""
    warnings.simplefilter("ignore")
    from c3bf.study.validity import degenerate_states

    return {"validity|degenerate": degenerate_states(1.0, seed, rows=[row])}
