"""Scenario files (TOML) -> :class:`Scenario`, with a strict schema.

A scenario is data: the robot(s), their reference task, the filter settings,
the obstacles (constant velocity, ``c(t) = c_0 + c_dot t``) and the behaviour
the run should show.  The schema is documented in ``docs/scenarios.md``;
unknown keys, wrong types and missing required keys raise
:class:`~c3bf.errors.ScenarioError` with the file, the key's path (e.g.
``obstacles[1].radius``) and what was expected.

Timing: the plant is integrated with fixed-step RK4 at ``dt`` and the
controller/filter run at ``control_rate``; ``1 / (control_rate dt)`` must be an
integer (the number of RK4 steps per zero-order-hold interval).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple

from c3bf import _checks as checks
from c3bf.errors import C3BFInputError, ScenarioError
from c3bf.geometry import Obstacle
from c3bf.models.base import make_model

__all__ = [
    "Scenario",
    "AgentSpec",
    "ReferenceSpec",
    "FilterSpec",
    "ScenarioInfo",
    "EXPECT_KEYS",
    "load_scenario",
    "list_scenarios",
    "builtin_dir",
    "scenario_names",
    "parse_scenario",
]

#: behaviours an ``[expect]`` table may ask for (see c3bf.sim.metrics.check_expectations)
EXPECT_KEYS = {
    "reverse": "minimum forward speed < 0 (the robot backs away)",
    "stops_short": "the robot stops before the obstacle without passing it",
    "overtakes": "the robot passes an obstacle moving in its own direction",
    "turns": "the robot leaves its nominal line sideways",
    "slows": "the robot slows well below its cruise speed",
    "passes": "the robot ends beyond every obstacle it started behind",
    "reaches_goal": "every agent reaches its goal",
    "collides_without_filter": "the unfiltered reference collides (default true)",
    "hocbf_fails": "the HOCBF baseline collides or goes infeasible",
}


# ---------------------------------------------------------------- dataclasses
@dataclass(frozen=True)
class ReferenceSpec:
    """The ``[reference]`` table: task of the reference controller.

    Attributes
    ----------
    type : {"goal", "velocity"}
    goal, velocity : tuple of float or None
    speed : float or None
        Cruise speed towards the goal, m/s.
    tolerance : float
        Distance at which the goal counts as reached, m.
    gains : dict
        Controller gains (names depend on the model's controller).
    """

    type: str
    goal: tuple[float, ...] | None = None
    velocity: tuple[float, ...] | None = None
    speed: float | None = None
    tolerance: float = 0.1
    gains: dict = field(default_factory=dict)

    def controller_spec(self) -> dict:
        """Keyword table for :func:`c3bf.control.make_reference`."""
        out: dict[str, Any] = {"type": self.type, "gains": dict(self.gains)}
        if self.goal is not None:
            out["goal"] = list(self.goal)
        if self.velocity is not None:
            out["velocity"] = list(self.velocity)
        if self.speed is not None:
            out["speed"] = self.speed
        return out


@dataclass(frozen=True)
class FilterSpec:
    """The ``[filter]`` table (arguments of :class:`c3bf.SafetyFilter`)."""

    barrier: str = "c3bf"
    gamma: float = 1.0
    u_min: tuple[float, ...] | None = None
    u_max: tuple[float, ...] | None = None
    weights: tuple[float, ...] | None = None
    margin: float = 0.0
    slack_penalty: float | None = None
    options: dict = field(default_factory=dict)


@dataclass(frozen=True)
class AgentSpec:
    """One robot: model, initial state, radius, reference task and filter."""

    name: str
    model: str
    params: dict
    state: tuple[float, ...]
    radius: float | None
    reference: ReferenceSpec
    filter: FilterSpec


@dataclass(frozen=True)
class Scenario:
    """A loaded scenario (see ``docs/scenarios.md``).

    Attributes
    ----------
    name, description : str
    duration : float
        Simulated time, s.
    dt : float
        RK4 integration step, s.
    control_rate : float
        Rate of the reference controller and the filter, Hz.
    agents : tuple of AgentSpec
        ``agents[0]`` is the ``[robot]``; the rest come from ``[[agents]]``.
    obstacles : tuple of Obstacle
        Scripted obstacles at ``t = 0``.
    expect : dict
        Behaviour to verify (keys of :data:`EXPECT_KEYS`).
    tags : tuple of str
    source : str
        File the scenario was read from.
    """

    name: str
    description: str
    duration: float
    dt: float
    control_rate: float
    agents: tuple[AgentSpec, ...]
    obstacles: tuple[Obstacle, ...]
    expect: dict = field(default_factory=dict)
    tags: tuple[str, ...] = ()
    source: str = ""
    #: the ``[plant]`` table: ``engine`` (plant name) and the plant's options (empty: the ideal plant)
    plant: dict = field(default_factory=dict)

    @property
    def model(self) -> str:
        """Model of the first robot."""
        return self.agents[0].model

    @property
    def barrier(self) -> str:
        """Barrier of the first robot's filter."""
        return self.agents[0].filter.barrier

    @property
    def substeps(self) -> int:
        """RK4 steps per control interval."""
        return int(round(1.0 / (self.control_rate * self.dt)))

    @property
    def control_steps(self) -> int:
        """Number of control intervals in ``duration``."""
        return int(round(self.duration * self.control_rate))


class ScenarioInfo(NamedTuple):
    """Row of :func:`list_scenarios`."""

    name: str
    model: str
    description: str


# ------------------------------------------------------------------ schema
class _Ctx:
    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, path: str, expected: str, got: Any = None, show: bool = True) -> ScenarioError:
        tail = f", got {got!r}" if show else ""
        return ScenarioError(f"{self.source}: {path or '<top>'}: expected {expected}{tail}")

    def check(self, validator: Callable[..., Any], value: Any, path: str, *args: Any, **kw: Any) -> Any:
        """``validator(value, *args, what=source, path=path)`` from c3bf._checks, its error as a ScenarioError."""
        try:
            return validator(value, *args, what=self.source, path=path or "<top>", **kw)
        except C3BFInputError as exc:
            raise ScenarioError(str(exc)) from None


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _number(ctx: _Ctx, v: Any, path: str, positive: bool = False, nonneg: bool = False) -> float:
    check = checks.positive if positive else checks.non_negative if nonneg else checks.number
    return ctx.check(check, v, path)


def _vector(ctx: _Ctx, v: Any, path: str, size: int | None = None, allow_inf: bool = False) -> tuple[float, ...]:
    if not isinstance(v, list) or not v:
        raise ctx.fail(path, f"an array of {size} numbers" if size else "an array of numbers", v)
    return tuple(ctx.check(checks.finite_vector, v, path, size=size, allow_inf=allow_inf).tolist())


def _string(ctx: _Ctx, v: Any, path: str, choices: tuple[str, ...] | None = None) -> str:
    if not isinstance(v, str):
        raise ctx.fail(path, "a string", v)
    if choices is not None and v not in choices:
        raise ctx.fail(path, f"one of {list(choices)}", v)
    return v


def _table(ctx: _Ctx, v: Any, path: str, keys: Mapping[str, bool]) -> dict:
    """Check ``v`` is a table whose keys are among ``keys`` (value: required)."""
    if not isinstance(v, dict):
        raise ctx.fail(path, "a table", v)
    for k in v:
        if k not in keys:
            raise ctx.fail(_join(path, k), f"no such key (allowed here: {sorted(keys)})", show=False)
    for k, required in keys.items():
        if required and k not in v:
            raise ctx.fail(_join(path, k), "this required key", show=False)
    return v


_TOP = {
    "name": True,
    "description": True,
    "duration": True,
    "dt": True,
    "control_rate": True,
    "tags": False,
    "robot": True,
    "reference": True,
    "filter": False,
    "obstacles": False,
    "agents": False,
    "expect": False,
    "plant": False,
}
_ROBOT = {"model": True, "params": False, "state": True, "radius": False, "name": False}
_AGENT = {"name": False, "model": False, "params": False, "state": True, "radius": False,
          "reference": True, "filter": False}
_REFERENCE = {"type": True, "goal": False, "velocity": False, "speed": False, "tolerance": False, "gains": False}
_FILTER = {"barrier": False, "gamma": False, "u_min": False, "u_max": False, "weights": False,
           "margin": False, "slack_penalty": False, "options": False}
_OBSTACLE = {"name": False, "shape": True, "center": True, "velocity": False, "radius": False,
             "axes": False, "axis": False, "height": False}
_SHAPES = {
    "circle": (2, ("radius",), ()),
    "sphere": (3, ("radius",), ()),
    "ellipse": (2, ("axes",), ()),
    "ellipsoid": (3, ("axes",), ()),
    "cylinder": (3, ("radius", "axis"), ("height",)),
}


_PLANT = {"engine": False, "timestep": False, "options": False}


def _plant(ctx: _Ctx, v: Any, path: str) -> dict:
    """The ``[plant]`` table: ``engine`` (``"ideal"``, ``"mujoco"``), ``timestep`` (s), ``options`` (numbers)."""
    from c3bf.sim.plants import available_plants

    t = _table(ctx, v, path, _PLANT)
    out: dict = {"engine": _string(ctx, t.get("engine", "ideal"), _join(path, "engine"), tuple(available_plants()))}
    if "timestep" in t:
        out["timestep"] = _number(ctx, t["timestep"], _join(path, "timestep"), positive=True)
    options = t.get("options", {})
    if not isinstance(options, dict):
        raise ctx.fail(_join(path, "options"), "a table of plant hardware options", options)
    for k, o in options.items():
        out[k] = _number(ctx, o, _join(_join(path, "options"), k))
    return out


def _reference(ctx: _Ctx, v: Any, path: str, dim: int) -> ReferenceSpec:
    t = _table(ctx, v, path, _REFERENCE)
    kind = _string(ctx, t["type"], _join(path, "type"), ("goal", "velocity"))
    need = "goal" if kind == "goal" else "velocity"
    other = "velocity" if kind == "goal" else "goal"
    if need not in t:
        raise ctx.fail(_join(path, need), f"this key (required for type = {kind!r})", show=False)
    if other in t:
        raise ctx.fail(_join(path, other), f"no {other!r} with type = {kind!r}", show=False)
    if kind == "velocity" and "speed" in t:
        raise ctx.fail(_join(path, "speed"), "no 'speed' with type = 'velocity' (the speed is |velocity|)",
                       show=False)
    vec = _vector(ctx, t[need], _join(path, need), dim)
    speed = _number(ctx, t["speed"], _join(path, "speed"), positive=True) if "speed" in t else None
    tol = _number(ctx, t.get("tolerance", 0.1), _join(path, "tolerance"), positive=True)
    gains = t.get("gains", {})
    if not isinstance(gains, dict):
        raise ctx.fail(_join(path, "gains"), "a table of gains", gains)
    for k, g in gains.items():
        _number(ctx, g, _join(_join(path, "gains"), k), nonneg=True)
    return ReferenceSpec(
        type=kind,
        goal=vec if kind == "goal" else None,
        velocity=vec if kind == "velocity" else None,
        speed=speed,
        tolerance=tol,
        gains={k: float(g) for k, g in gains.items()},
    )


def _filter(ctx: _Ctx, v: Any, path: str, m: int, base: FilterSpec | None = None) -> FilterSpec:
    t = _table(ctx, v, path, _FILTER)
    b = base or FilterSpec()
    options = t.get("options", b.options)
    if not isinstance(options, dict):
        raise ctx.fail(_join(path, "options"), "a table of barrier options", options)
    for k, o in options.items():
        _number(ctx, o, _join(_join(path, "options"), k))
    from c3bf.barriers import available_barriers

    barrier = _string(ctx, t.get("barrier", b.barrier), _join(path, "barrier"), tuple(available_barriers()))

    def vec_or(key: str, default, allow_inf=False):
        return _vector(ctx, t[key], _join(path, key), m, allow_inf) if key in t else default

    weights = vec_or("weights", b.weights)
    if weights is not None and min(weights) <= 0:
        raise ctx.fail(_join(path, "weights"), "weights > 0", list(weights))
    return FilterSpec(
        barrier=barrier,
        gamma=_number(ctx, t.get("gamma", b.gamma), _join(path, "gamma"), positive=True),
        u_min=vec_or("u_min", b.u_min, True),
        u_max=vec_or("u_max", b.u_max, True),
        weights=weights,
        margin=_number(ctx, t.get("margin", b.margin), _join(path, "margin"), nonneg=True),
        slack_penalty=(
            _number(ctx, t["slack_penalty"], _join(path, "slack_penalty"), positive=True)
            if "slack_penalty" in t
            else b.slack_penalty
        ),
        options={k: float(o) for k, o in options.items()},
    )


def _model_info(ctx: _Ctx, name: Any, params: Any, path: str):
    from c3bf.models import available_models

    name = _string(ctx, name, _join(path, "model"), tuple(available_models()))
    if not isinstance(params, dict):
        raise ctx.fail(_join(path, "params"), "a table of model parameters", params)
    clean = {}
    for k, val in params.items():
        if isinstance(val, list):
            clean[k] = tuple(_vector(ctx, val, _join(_join(path, "params"), k)))
        elif isinstance(val, str):
            clean[k] = val
        else:
            clean[k] = _number(ctx, val, _join(_join(path, "params"), k))
    try:
        model = make_model(name, **clean)
    except (TypeError, C3BFInputError) as exc:
        raise ScenarioError(f"{ctx.source}: {_join(path, 'params')}: {exc}") from None
    return name, clean, model


def _obstacle(ctx: _Ctx, v: Any, path: str, dim: int) -> Obstacle:
    t = _table(ctx, v, path, _OBSTACLE)
    shape = _string(ctx, t["shape"], _join(path, "shape"), tuple(_SHAPES))
    sdim, required, optional = _SHAPES[shape]
    if sdim != dim:
        raise ctx.fail(_join(path, "shape"), f"a {dim}D shape for this robot "
                       f"({'circle or ellipse' if dim == 2 else 'sphere, ellipsoid or cylinder'})", shape)
    allowed_geo = set(required) | set(optional)
    for k in ("radius", "axes", "axis", "height"):
        if k in t and k not in allowed_geo:
            raise ctx.fail(_join(path, k), f"no {k!r} for shape {shape!r} (it takes {sorted(allowed_geo)})",
                           show=False)
    for k in required:
        if k not in t:
            raise ctx.fail(_join(path, k), f"this key (required for shape {shape!r})", show=False)
    kw: dict[str, Any] = {
        "center": _vector(ctx, t["center"], _join(path, "center"), dim),
        "velocity": _vector(ctx, t["velocity"], _join(path, "velocity"), dim) if "velocity" in t else None,
        "name": _string(ctx, t["name"], _join(path, "name")) if "name" in t else None,
    }
    if "radius" in t:
        kw["radius"] = _number(ctx, t["radius"], _join(path, "radius"), positive=True)
    if "axes" in t:
        kw["axes"] = _vector(ctx, t["axes"], _join(path, "axes"), dim)
        if min(kw["axes"]) <= 0:
            raise ctx.fail(_join(path, "axes"), "semi-axes > 0", list(kw["axes"]))
    if "axis" in t:
        kw["axis"] = _vector(ctx, t["axis"], _join(path, "axis"), 3)
    if "height" in t:
        kw["height"] = _number(ctx, t["height"], _join(path, "height"), positive=True)
    elif shape == "cylinder":
        kw["height"] = math.inf
    try:
        return Obstacle(**kw)
    except C3BFInputError as exc:
        raise ScenarioError(f"{ctx.source}: {path}: {exc}") from None


def parse_scenario(data: Mapping[str, Any], source: str = "<dict>") -> Scenario:
    """Validate a scenario table (as read from TOML) and build a :class:`Scenario`.

    Raises
    ------
    ScenarioError
        Naming ``source``, the key's path and what was expected.
    """
    ctx = _Ctx(source)
    top = _table(ctx, dict(data), "", _TOP)
    name = _string(ctx, top["name"], "name")
    description = _string(ctx, top["description"], "description")
    duration = _number(ctx, top["duration"], "duration", positive=True)
    dt = _number(ctx, top["dt"], "dt", positive=True)
    rate = _number(ctx, top["control_rate"], "control_rate", positive=True)
    ratio = 1.0 / (rate * dt)
    if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
        raise ctx.fail("control_rate", f"a rate whose period is a whole number of dt = {dt} s steps "
                       f"(1 / (control_rate dt) = {ratio:g})", rate)
    if duration * rate < 1:
        raise ctx.fail("duration", "at least one control period", duration)
    tags = top.get("tags", [])
    if not isinstance(tags, list):
        raise ctx.fail("tags", "an array of strings", tags)
    tags = tuple(_string(ctx, tg, f"tags[{i}]") for i, tg in enumerate(tags))

    robot = _table(ctx, top["robot"], "robot", _ROBOT)
    mname, params, model = _model_info(ctx, robot["model"], robot.get("params", {}), "robot")
    state = _vector(ctx, robot["state"], "robot.state", model.n)
    radius = _number(ctx, robot["radius"], "robot.radius", nonneg=True) if "radius" in robot else None
    ref = _reference(ctx, top["reference"], "reference", model.dim)
    filt = _filter(ctx, top.get("filter", {}), "filter", model.m)
    rname = _string(ctx, robot["name"], "robot.name") if "name" in robot else "robot"
    agents = [AgentSpec(rname, mname, params, state, radius, ref, filt)]

    raw_agents = top.get("agents", [])
    if not isinstance(raw_agents, list):
        raise ctx.fail("agents", "an array of tables ([[agents]])", raw_agents)
    for i, a in enumerate(raw_agents):
        path = f"agents[{i}]"
        t = _table(ctx, a, path, _AGENT)
        if "model" in t:
            am, ap, amodel = _model_info(ctx, t["model"], t.get("params", {}), path)
        elif "params" in t:
            am, ap, amodel = _model_info(ctx, mname, t["params"], path)
        else:
            am, ap, amodel = mname, params, model
        if amodel.dim != model.dim:
            raise ctx.fail(_join(path, "model"), f"a {model.dim}D model like the robot's", am)
        ast = _vector(ctx, t["state"], _join(path, "state"), amodel.n)
        ar = _number(ctx, t["radius"], _join(path, "radius"), nonneg=True) if "radius" in t else None
        aref = _reference(ctx, t["reference"], _join(path, "reference"), amodel.dim)
        if "filter" in t:
            afilt = _filter(ctx, t["filter"], _join(path, "filter"), amodel.m,
                            base=filt if amodel.m == model.m else None)
        else:
            if amodel.m != model.m:
                raise ctx.fail(_join(path, "filter"), "a [filter] table (its model differs from the robot's)",
                               show=False)
            afilt = filt
        an = _string(ctx, t["name"], _join(path, "name")) if "name" in t else f"agent{i + 1}"
        agents.append(AgentSpec(an, am, ap, ast, ar, aref, afilt))
    names = [a.name for a in agents]
    if len(set(names)) != len(names):
        raise ctx.fail("agents", "distinct agent names", names)

    raw_obs = top.get("obstacles", [])
    if not isinstance(raw_obs, list):
        raise ctx.fail("obstacles", "an array of tables ([[obstacles]])", raw_obs)
    obstacles = tuple(_obstacle(ctx, o, f"obstacles[{i}]", model.dim) for i, o in enumerate(raw_obs))

    expect = top.get("expect", {})
    expect = _table(ctx, expect, "expect", {k: False for k in EXPECT_KEYS})
    for k, val in expect.items():
        ctx.check(checks.boolean, val, _join("expect", k))
    return Scenario(
        name=name,
        description=description,
        duration=duration,
        dt=dt,
        control_rate=rate,
        agents=tuple(agents),
        obstacles=obstacles,
        expect=dict(expect),
        tags=tags,
        source=source,
        plant=_plant(ctx, top["plant"], "plant") if "plant" in top else {},
    )


# ------------------------------------------------------------------ files
def builtin_dir() -> Path:
    """Directory of the built-in scenario files."""
    return Path(str(resources.files("c3bf.scenarios").joinpath("builtin")))


def _read(path: Path) -> Scenario:
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML ({exc})") from None
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read scenario file ({exc.strerror})") from None
    return parse_scenario(data, str(path))


def scenario_names() -> list[str]:
    """Names of the built-in scenarios, sorted (the file names, without reading the files)."""
    return sorted(x.stem for x in builtin_dir().glob("*.toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a built-in scenario by name, or a scenario file by path.

    Parameters
    ----------
    name_or_path : str or Path
        A built-in name (see :func:`list_scenarios`) or a path to a ``.toml`` file.

    Raises
    ------
    ScenarioError
        Unknown name, unreadable file, or a schema violation (file + key path).
    """
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.is_file() or any(sep in str(name_or_path) for sep in ("/", "\\")):
        return _read(p)
    f = builtin_dir() / f"{name_or_path}.toml"
    if not f.is_file():
        raise ScenarioError(
            f"unknown scenario {str(name_or_path)!r}; expected a .toml path or one of {scenario_names()}"
        )
    return _read(f)


def list_scenarios() -> list[ScenarioInfo]:
    """``(name, model, description)`` of every built-in scenario, sorted by name."""
    out = []
    for f in sorted(builtin_dir().glob("*.toml")):
        sc = _read(f)
        out.append(ScenarioInfo(sc.name, sc.model, sc.description))
    return out
