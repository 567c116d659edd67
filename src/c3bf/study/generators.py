"""Seeded random scenarios for the Monte-Carlo comparison of barriers.

A *sample* is one planar encounter: a robot (unicycle, bicycle or 2D point
mass) starts near the origin and drives to a goal a distance ``L`` away, while
1-20 circular obstacles move with constant velocity ``c(t) = c_0 + c_dot t``.

Sampling (all lengths in m, speeds in m/s, ``v_r`` = the model's reference
speed ``params.v_max``, ``T_L = L / v_r``):

* path direction ``psi ~ U(-pi, pi)``, ``L ~ U(L_min, L_max)`` (per model); the
  reference point starts within 0.5 m of the origin, heading ``psi + U(-0.3, 0.3)``,
  at rest with probability 1/2, otherwise at speed ``U(0, 1) v_r``;
* horizon ``T = 2 T_L + 6`` s;
* approach kind ``k`` in ``{static, toward, across, along, mixed}`` (uniform);
  ``mixed`` draws the kind of every obstacle independently from the four others;
* speed ratio ``rho ~ U(0, rho_max)`` (``rho_max = 2``, so the fastest obstacles
  move at twice the robot's speed); obstacle ``j`` moves at
  ``|c_dot_j| = rho v_r U(0.5, 1)`` (0 for ``static``);
* heading: ``toward`` = ``-d`` (against the path direction ``d``), ``along`` =
  ``+d``, ``across`` = ``+-n`` (normal to the path);
* placement aims each obstacle at an *encounter*: a point ``e_j`` of the path at
  fraction ``f ~ U(0.2, 0.85)`` plus a lateral offset ``U(-1.5, 1.5) r_j``; the
  obstacle starts where it would be ``t_j = f T_L (1 + U(-0.2, 0.2))`` seconds
  before reaching ``e_j``: ``c_0 = e_j - c_dot_j t_j``;
* radius ``r_j ~ U(r_min, r_max)`` of the true circle (the barriers inflate it
  by the robot radius, see :mod:`c3bf.geometry`);
* placements whose true clearance at ``t = 0`` is below 0.05 m, or static
  obstacles within 0.3 m of the goal, are redrawn (up to 30 times; the last
  draw is kept, so an unsafe start can still occur and is *recorded*).

Start safety: for every barrier ``b`` of :data:`START_SAFETY_BARRIERS`,
``start_safe[b]`` is ``min_j h_b(x_0, obstacle_j) >= 0`` (with ``|p|^2 >= r^2``
for the higher-order ones), evaluated with the same radius and margin as the
filter; ``start_safe_all`` is the conjunction with "no overlap" (every true
clearance > 0).  Results can be split on it.

Reproducibility: sample ``i`` of seed ``s`` is drawn from
``np.random.default_rng(SeedSequence(s, spawn_key=(i,)))`` (exactly the
``i``-th child of ``SeedSequence(s).spawn``), so it is the same whatever the
chunking, the executor and the number of workers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from c3bf._checks import finite_vector, integer_at_least, non_negative_length
from c3bf.barriers.base import make_barrier, stack_obstacles
from c3bf.errors import C3BFInputError
from c3bf.geometry import Obstacle
from c3bf.models.base import Model, make_model

__all__ = [
    "Sample",
    "ModelSpec",
    "MODEL_SPECS",
    "APPROACH_KINDS",
    "START_SAFETY_BARRIERS",
    "generate_sample",
    "generate_samples",
    "sample_rng",
    "initial_state",
    "start_safety",
]

#: approach kinds of a sample (``mixed``: every obstacle its own kind)
APPROACH_KINDS = ("static", "toward", "across", "along", "mixed")
_OBSTACLE_KINDS = ("static", "toward", "across", "along")
#: barriers whose start value decides ``start_safe_all``
START_SAFETY_BARRIERS = ("c3bf", "hocbf", "ho-sqrt", "ellipse")
#: largest obstacle speed over the robot's reference speed
SPEED_RATIO_MAX = 2.0
#: simulated time ``T = HORIZON_FACTOR * L / v_r + HORIZON_EXTRA_S``
HORIZON_FACTOR = 2.0
HORIZON_EXTRA_S = 6.0


@dataclass(frozen=True)
class ModelSpec:
    """Scene scale of one model (m, m/s).

    Attributes
    ----------
    path_length : (float, float)
        Range of the start-goal distance ``L``, m.
    obstacle_radius : (float, float)
        Range of the true obstacle radius, m.
    goal_tol : float
        Distance of the reference point to the goal that counts as reached, m.
    """

    path_length: tuple[float, float]
    obstacle_radius: tuple[float, float]
    goal_tol: float


MODEL_SPECS: dict[str, ModelSpec] = {
    # TurtleBot-like: 0.22 m/s, 0.105 m radius
    "unicycle": ModelSpec((2.0, 3.5), (0.1, 0.35), 0.1),
    # 1/10 car: 2 m/s, 0.15 m half-width
    "bicycle": ModelSpec((10.0, 16.0), (0.2, 0.6), 0.4),
    # point mass: 1 m/s, 0.1 m radius
    "point2d": ModelSpec((4.0, 7.0), (0.1, 0.4), 0.1),
}


@dataclass(frozen=True)
class Sample:
    """One random encounter (see module docstring).

    Attributes
    ----------
    index : int
        Sample number ``i`` (its random stream is child ``i`` of the seed).
    model : str
    x0 : ndarray, shape (n,)
        Initial state.
    goal : ndarray, shape (2,)
        Goal of the reference point, m.
    centers, velocities : ndarray, shape (K, 2)
        Obstacle centres at ``t = 0`` (m) and velocities (m/s).
    radii : ndarray, shape (K,)
        True obstacle radii, m.
    kinds : tuple of str
        Approach kind of every obstacle.
    approach : str
        Sample-level approach kind (one of :data:`APPROACH_KINDS`).
    speed_ratio : float
        ``rho``: the speed scale of the obstacles over the robot's reference speed.
    v_ref : float
        Robot reference speed, m/s.
    horizon_s : float
        Simulated time, s.
    path_length_ref : float
        Straight-line start-goal distance ``L``, m (the obstacle-free path's
        length is measured by simulation, see :mod:`c3bf.study.compare`).
    start_h : dict
        ``min_j h_b`` at ``x0`` for each barrier ``b`` of :data:`START_SAFETY_BARRIERS`.
    start_safe : dict
        ``start_h[b] >= 0`` (and no inflated overlap for the higher-order ones).
    start_clearance : float
        Smallest true clearance at ``t = 0``, m.
    start_safe_all : bool
    """

    index: int
    model: str
    x0: np.ndarray
    goal: np.ndarray
    centers: np.ndarray
    velocities: np.ndarray
    radii: np.ndarray
    kinds: tuple[str, ...]
    approach: str
    speed_ratio: float
    v_ref: float
    horizon_s: float
    path_length_ref: float
    start_h: dict = field(default_factory=dict)
    start_safe: dict = field(default_factory=dict)
    start_clearance: float = math.inf
    start_safe_all: bool = True

    @property
    def n_obstacles(self) -> int:
        return int(self.radii.shape[0])

    @property
    def max_obstacle_speed(self) -> float:
        """Largest obstacle speed, m/s."""
        return float(np.linalg.norm(self.velocities, axis=1).max()) if self.n_obstacles else 0.0

    def obstacles(self) -> list[Obstacle]:
        """The obstacles as :class:`c3bf.geometry.Obstacle` circles (at ``t = 0``)."""
        return [Obstacle(c, v, radius=float(r)) for c, v, r in zip(self.centers, self.velocities, self.radii)]

    def features(self) -> dict[str, Any]:
        """The columns of this sample in ``runs.csv``."""
        return {
            "n_obstacles": self.n_obstacles,
            "max_obstacle_speed_mps": round(self.max_obstacle_speed, 6),
            "speed_ratio": round(self.max_obstacle_speed / self.v_ref, 6),
            "approach": self.approach,
            "start_clearance_m": round(self.start_clearance, 6),
            "start_safe_all": bool(self.start_safe_all),
            **{f"start_safe_{b}": bool(v) for b, v in self.start_safe.items()},
        }


def _range(value: Any, what: str, integer: bool = False) -> tuple[Any, Any]:
    """A ``(lo, hi)`` pair of numbers (integers when ``integer``), in either order of size checked by the caller."""
    pair = finite_vector(value, what, 2)
    if integer:
        return integer_at_least(pair[0], 0, what + "[0]"), integer_at_least(pair[1], 0, what + "[1]")
    return float(pair[0]), float(pair[1])


def sample_rng(seed: int, index: int) -> np.random.Generator:
    """The random stream of sample ``index``: child ``index`` of ``SeedSequence(seed)``."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(int(index),)))


def _check_model(model: str | Model) -> Model:
    m = make_model(model) if isinstance(model, str) else model
    if not isinstance(m, Model):
        raise C3BFInputError(f"scenario generator: expected a model name or Model, got {type(model).__name__}")
    if m.name not in MODEL_SPECS:
        raise C3BFInputError(
            f"scenario generator: expected a model among {sorted(MODEL_SPECS)}, got {m.name!r}"
        )
    return m


def initial_state(model: Model, start: np.ndarray, heading: float, speed: float) -> np.ndarray:
    """State with the reference point at ``start``, heading ``heading`` (rad) and speed ``speed`` (m/s)."""
    c, s = math.cos(heading), math.sin(heading)
    if model.name == "unicycle":
        l = model.params.l
        return np.array([start[0] - l * c, start[1] - l * s, heading, speed, 0.0])
    if model.name == "bicycle":
        return np.array([start[0], start[1], heading, speed])
    if model.name == "point2d":
        return np.array([start[0], start[1], speed * c, speed * s])
    raise C3BFInputError(f"initial_state: expected unicycle, bicycle or point2d, got {model.name!r}")


def start_safety(
    model: Model,
    x0: np.ndarray,
    obstacles: Sequence[Obstacle],
    barriers: Sequence[str] = START_SAFETY_BARRIERS,
    margin: float = 0.0,
) -> tuple[dict, dict, float]:
    """``min_j h_b(x0)`` and the start-safety flag for each barrier, plus the smallest true clearance.

    A higher-order barrier (``hocbf``, whose ``h`` is ``psi_1``) is safe at the
    start when both ``psi_1 >= 0`` and ``|p|^2 - r^2 >= 0``.
    """
    pos = model.position(x0)
    clear = min((ob.clearance(pos, model.default_radius) for ob in obstacles), default=math.inf)
    hs: dict[str, float] = {}
    safe: dict[str, bool] = {}
    stacked: dict[tuple, Any] = {}  # barriers that see the obstacles alike share one stack (circles: all)
    for name in barriers:
        bar = make_barrier(name)
        key = tuple((bar.projects(ob), bar.encloses(ob)) for ob in obstacles)
        if key not in stacked:
            stacked[key] = stack_obstacles(obstacles, model.dim, model.default_radius, margin, bar)
        arr = stacked[key]
        lie = bar.lie_batch(model, x0, arr)
        q = np.einsum("nd,nd->n", lie.p, lie.p) - lie.r**2
        hmin = float(lie.h.min()) if lie.h.size else math.inf
        hs[name] = hmin
        safe[name] = bool(hmin >= 0.0 and (q.size == 0 or q.min() >= 0.0))
    return hs, safe, clear


def generate_sample(
    model: str | Model,
    seed: int,
    index: int,
    n_obstacles: tuple[int, int] = (1, 20),
    approach: str | None = None,
    speed_ratio: tuple[float, float] = (0.0, SPEED_RATIO_MAX),
    margin: float = 0.0,
) -> Sample:
    """Draw sample ``index`` of ``seed`` for ``model`` (see module docstring).

    Parameters
    ----------
    model : str or Model
        ``"unicycle"``, ``"bicycle"`` or ``"point2d"``.
    seed, index : int
    n_obstacles : (int, int)
        Inclusive range of the obstacle count.
    approach : str, optional
        Force the approach kind (e.g. ``"toward"`` for a fast head-on subset).
    speed_ratio : (float, float)
        Range of ``rho`` (obstacle speed scale over the robot's reference speed).
    margin : float
        Safety margin used for the start-safety check, m.
    """
    mdl = _check_model(model)
    seed = integer_at_least(seed, 0, "generate_sample seed")
    index = integer_at_least(index, 0, "generate_sample index")
    lo_n, hi_n = _range(n_obstacles, "generate_sample n_obstacles", integer=True)
    if not 1 <= lo_n <= hi_n:
        raise C3BFInputError(f"generate_sample n_obstacles: expected 1 <= lo <= hi, got {n_obstacles}")
    if approach is not None and approach not in APPROACH_KINDS:
        raise C3BFInputError(f"generate_sample approach: expected one of {APPROACH_KINDS}, got {approach!r}")
    rlo, rhi = _range(speed_ratio, "generate_sample speed_ratio")
    if not 0.0 <= rlo <= rhi:
        raise C3BFInputError(f"generate_sample speed_ratio: expected 0 <= lo <= hi, got {speed_ratio}")
    margin = non_negative_length(margin, "generate_sample margin")
    spec = MODEL_SPECS[mdl.name]
    rng = sample_rng(seed, index)
    v_ref = float(mdl.params.v_max)
    R = mdl.default_radius

    psi = rng.uniform(-math.pi, math.pi)
    d = np.array([math.cos(psi), math.sin(psi)])
    nrm = np.array([-d[1], d[0]])
    L = rng.uniform(*spec.path_length)
    start = rng.uniform(-0.5, 0.5, size=2)
    goal = start + L * d
    heading = psi + rng.uniform(-0.3, 0.3)
    speed0 = 0.0 if rng.uniform() < 0.5 else rng.uniform(0.0, 1.0) * v_ref
    x0 = initial_state(mdl, start, heading, speed0)
    kind = approach if approach is not None else APPROACH_KINDS[rng.integers(len(APPROACH_KINDS))]
    rho = rng.uniform(rlo, rhi)
    K = int(rng.integers(lo_n, hi_n + 1))
    T_L = L / v_ref

    existing: list[Obstacle] = []
    kinds: list[str] = []
    centers = np.empty((K, 2))
    vels = np.empty((K, 2))
    radii = np.empty(K)
    p0 = mdl.position(x0)
    for j in range(K):
        kj = _OBSTACLE_KINDS[rng.integers(4)] if kind == "mixed" else kind
        for _attempt in range(30):
            r = rng.uniform(*spec.obstacle_radius)
            spd = 0.0 if kj == "static" else rho * v_ref * rng.uniform(0.5, 1.0)
            if kj == "toward":
                dirn = -d
            elif kj == "along":
                dirn = d
            elif kj == "across":
                dirn = nrm if rng.uniform() < 0.5 else -nrm
            else:
                dirn = np.zeros(2)
            f = rng.uniform(0.2, 0.85)
            e = start + f * L * d + rng.uniform(-1.5, 1.5) * (r + R) * nrm
            t_enc = f * T_L * (1.0 + rng.uniform(-0.2, 0.2))
            vel = spd * dirn
            c0 = e - vel * t_enc
            # the circle's true clearance at t = 0, as Obstacle.clearance computes it
            ok = (float(np.linalg.norm(p0 - c0)) - r) - R > 0.05
            if kj == "static" or spd == 0.0:
                ok = ok and float(np.linalg.norm(c0 - goal)) - r - R > 0.3
            if ok:
                break
        centers[j], vels[j], radii[j] = c0, vel, r
        kinds.append(kj)
        existing.append(Obstacle(c0, vel, radius=r))

    hs, safe, clear = start_safety(mdl, x0, existing, margin=margin)
    return Sample(
        index=int(index),
        model=mdl.name,
        x0=x0,
        goal=goal,
        centers=centers,
        velocities=vels,
        radii=radii,
        kinds=tuple(kinds),
        approach=kind,
        speed_ratio=float(rho),
        v_ref=v_ref,
        horizon_s=float(HORIZON_FACTOR * T_L + HORIZON_EXTRA_S),
        path_length_ref=float(L),
        start_h=hs,
        start_safe=safe,
        start_clearance=float(clear),
        start_safe_all=bool(all(safe.values()) and clear > 0.0),
    )


def generate_samples(
    model: str | Model,
    seed: int,
    indices: Sequence[int] | int,
    **options: Any,
) -> list[Sample]:
    """Samples ``indices`` (or ``range(indices)``) of ``seed``; options as :func:`generate_sample`."""
    if isinstance(indices, (int, np.integer)) and not isinstance(indices, bool):
        indices = range(integer_at_least(indices, 0, "generate_samples indices"))
    elif isinstance(indices, (bool, np.bool_, str, float)):
        raise C3BFInputError(f"generate_samples indices: expected a count or a sequence of integers, got {indices!r}")
    mdl = _check_model(model)
    return [generate_sample(mdl, seed, i, **options) for i in indices]
