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

import inspect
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
    "read_text",
    "barrier_options",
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
    #: the model's speed/state limits: True (on, the model's values), False, or a dict of overrides
    limits: bool | dict = True
    #: the sampled-data margin for the scenario's control period (issue 9 item 4): True (on) or False
    sampled_margin: bool = True
    #: the tie-breaker of symmetric deadlocks (:mod:`c3bf.filter.tie_break`): False, True or {angle, speed}
    tie_break: bool | dict = False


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
    #: the ``[realism]`` table (c3bf.sim.realism knobs; empty: an ideal run)
    realism: dict = field(default_factory=dict)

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
    "realism": False,
}
_ROBOT = {"model": True, "params": False, "state": True, "radius": False, "name": False}
_AGENT = {"name": False, "model": False, "params": False, "state": True, "radius": False,
          "reference": True, "filter": False}
_REFERENCE = {"type": True, "goal": False, "velocity": False, "speed": False, "tolerance": False, "gains": False}
_FILTER = {"barrier": False, "gamma": False, "u_min": False, "u_max": False, "weights": False,
           "margin": False, "slack_penalty": False, "options": False, "limits": False, "sampled_margin": False,
           "tie_break": False}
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


def _realism(ctx: _Ctx, v: Any, path: str, models: list[Any]) -> dict:
    """The ``[realism]`` table: the knobs of :data:`c3bf.sim.realism.REALISM_KEYS` (checked for every robot's model)."""
    from c3bf.sim.realism import REALISM_KEYS, Realism

    t = _table(ctx, v, path, {k: False for k in REALISM_KEYS})
    out: dict = {}
    for k, val in t.items():
        key = _join(path, k)
        if k == "obstacle_velocity":
            out[k] = _string(ctx, val, key, ("true", "difference"))
        elif k in ("latency", "seed"):
            out[k] = ctx.check(checks.integer_at_least, val, key, 0)
        elif k.endswith("_ratio"):
            out[k] = _number(ctx, val, key, positive=True)
        else:
            out[k] = _number(ctx, val, key, nonneg=True)
    Realism(**out)
    for k in ("l_ratio", "wheelbase_ratio", "mass_ratio"):
        if k not in out:
            continue
        for model in models:
            try:
                Realism(**{k: out[k]}).plant_model(model)
                Realism(**{k: out[k]}).plant_options(model, "ideal", {})
            except C3BFInputError as exc:
                raise ScenarioError(f"{ctx.source}: {_join(path, k)}: {str(exc).split(': ', 1)[-1]}") from None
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


def barrier_options(name: str) -> tuple[str, ...]:
    """Keyword options the registered barrier ``name`` accepts (``[filter] options`` keys), sorted."""
    from c3bf.barriers import make_barrier

    init = type(make_barrier(name)).__init__
    if init is object.__init__:
        return ()
    kinds = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    return tuple(sorted(p.name for p in list(inspect.signature(init).parameters.values())[1:] if p.kind in kinds))


def _filter(ctx: _Ctx, v: Any, path: str, m: int, base: FilterSpec | None = None,
            bounds: tuple[Any, Any] | None = None) -> FilterSpec:
    t = _table(ctx, v, path, _FILTER)
    b = base or FilterSpec()
    from c3bf.barriers import available_barriers

    barrier = _string(ctx, t.get("barrier", b.barrier), _join(path, "barrier"), tuple(available_barriers()))
    options = t.get("options", b.options)
    if not isinstance(options, dict):
        raise ctx.fail(_join(path, "options"), "a table of barrier options", options)
    allowed = barrier_options(barrier)
    for k, o in options.items():
        if k not in allowed:
            takes = f"it takes {list(allowed)}" if allowed else "it takes no options"
            raise ctx.fail(_join(_join(path, "options"), k),
                           f"an option of barrier {barrier!r} ({takes})", show=False)
        _number(ctx, o, _join(_join(path, "options"), k))

    def vec_or(key: str, default, allow_inf=False):
        return _vector(ctx, t[key], _join(path, key), m, allow_inf) if key in t else default

    weights = vec_or("weights", b.weights)
    if weights is not None and min(weights) <= 0:
        raise ctx.fail(_join(path, "weights"), "weights > 0", list(weights))
    u_min = vec_or("u_min", b.u_min, True)
    u_max = vec_or("u_max", b.u_max, True)
    _check_bounds(ctx, path, u_min, u_max, "u_min" in t, "u_max" in t, bounds)
    return FilterSpec(
        barrier=barrier,
        gamma=_number(ctx, t.get("gamma", b.gamma), _join(path, "gamma"), positive=True),
        u_min=u_min,
        u_max=u_max,
        weights=weights,
        margin=_number(ctx, t.get("margin", b.margin), _join(path, "margin"), nonneg=True),
        slack_penalty=(
            _number(ctx, t["slack_penalty"], _join(path, "slack_penalty"), positive=True)
            if "slack_penalty" in t
            else b.slack_penalty
        ),
        options={k: float(o) for k, o in options.items()},
        limits=_limits(ctx, t.get("limits", b.limits), _join(path, "limits")),
        sampled_margin=(ctx.check(checks.boolean, t["sampled_margin"], _join(path, "sampled_margin"))
                        if "sampled_margin" in t else b.sampled_margin),
        tie_break=_tie_break(ctx, t.get("tie_break", b.tie_break), _join(path, "tie_break")),
    )


def _switch_or_numbers(ctx: _Ctx, value: Any, path: str, table: str) -> bool | dict:
    """True, false or a table of numbers (the filter checks the names and values); ``table`` says which, for errors."""
    if isinstance(value, bool):
        return value
    if isinstance(value, dict):
        return {str(k): _number(ctx, v, _join(path, str(k))) for k, v in value.items()}
    raise ctx.fail(path, f"true, false or a table {table}", value)


def _tie_break(ctx: _Ctx, value: Any, path: str) -> bool | dict:
    """``[filter] tie_break``: true, false or a table ``{angle = rad, speed = m/s}``."""
    return _switch_or_numbers(ctx, value, path, "{angle = rad, speed = m/s}")


def _limits(ctx: _Ctx, value: Any, path: str) -> bool | dict:
    """``[filter] limits``: true, false or a table of limit values."""
    return _switch_or_numbers(ctx, value, path, "of limit values (e.g. {v_max = 0.3})")


def _check_limits(ctx: _Ctx, path: str, model: Any, spec: FilterSpec) -> None:
    """A ``limits`` table names limits of the model, with valid values (:meth:`Model.limit_values`)."""
    if isinstance(spec.limits, dict):
        try:
            model.limit_values(spec.limits)
        except C3BFInputError as exc:
            raise ctx.fail(path, f"limits of the {model.name} model ({exc})", spec.limits) from None
    if isinstance(spec.tie_break, dict):  # (and the tie-breaker's table, checked with the model too)
        from c3bf.filter.tie_break import make_tie_break

        tpath = path.rsplit("limits", 1)[0] + "tie_break"
        try:
            make_tie_break(spec.tie_break, model, owner="tie_break")
        except C3BFInputError as exc:
            raise ctx.fail(tpath, f"a valid tie-breaker table ({exc})", spec.tie_break) from None


def _check_bounds(ctx: _Ctx, path: str, u_min, u_max, min_given: bool, max_given: bool,
                  bounds: tuple[Any, Any] | None) -> None:
    """``u_min < +inf``, ``u_max > -inf`` and ``u_min <= u_max`` per entry (the model's bounds where not given)."""
    if u_min is not None:
        for i, lo in enumerate(u_min):
            if lo == math.inf:
                raise ctx.fail(f"{_join(path, 'u_min')}[{i}]", "a lower bound < inf (-inf: no bound)", lo)
    if u_max is not None:
        for i, hi in enumerate(u_max):
            if hi == -math.inf:
                raise ctx.fail(f"{_join(path, 'u_max')}[{i}]", "an upper bound > -inf (inf: no bound)", hi)
    lo = u_min if u_min is not None else (None if bounds is None else tuple(map(float, bounds[0])))
    hi = u_max if u_max is not None else (None if bounds is None else tuple(map(float, bounds[1])))
    if lo is None or hi is None or not (min_given or max_given):
        return
    for i, (a, c) in enumerate(zip(lo, hi)):
        if a > c:
            key = _join(path, "u_min" if min_given else "u_max")
            src = {True: "", False: " (the model's default)"}
            raise ScenarioError(
                f"{ctx.source}: {key}[{i}]: expected u_min[{i}] <= u_max[{i}], got u_min[{i}] = {a:g}"
                f"{src[min_given]} and u_max[{i}] = {c:g}{src[max_given]}"
            )


def _model_params(name: str) -> dict[str, Any]:
    """Default parameter values of model ``name`` (its Params dataclass fields)."""
    from dataclasses import fields

    model = make_model(name)
    return {f.name: getattr(model.params, f.name) for f in fields(model.params)}


def _model_info(ctx: _Ctx, name: Any, params: Any, path: str):
    from c3bf.models import available_models

    name = _string(ctx, name, _join(path, "model"), tuple(available_models()))
    if not isinstance(params, dict):
        raise ctx.fail(_join(path, "params"), "a table of model parameters", params)
    defaults = _model_params(name)
    clean = {}
    for k, val in params.items():
        key = _join(_join(path, "params"), k)
        if k not in defaults:
            raise ctx.fail(key, f"a parameter of model {name!r} (one of {sorted(defaults)})", show=False)
        default = defaults[k]
        if isinstance(default, str):
            clean[k] = _string(ctx, val, key)
        elif isinstance(default, (tuple, list)):
            clean[k] = tuple(_vector(ctx, val, key, len(default)))
        elif isinstance(default, bool):
            clean[k] = ctx.check(checks.boolean, val, key)
        else:
            clean[k] = _number(ctx, val, key)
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


def _check_reference(ctx: _Ctx, path: str, params_path: str, model: Any, params: dict, state: Any,
                     ref: ReferenceSpec) -> None:
    """Build the reference controller once so that its errors name the file and the key the user wrote."""
    from c3bf.control import make_reference

    if ref.type == "goal" and ref.speed is None:
        vmax = getattr(model.params, "v_max", None)
        if vmax is not None and not (math.isfinite(float(vmax)) and float(vmax) > 0):
            key = _join(params_path, "v_max") if "v_max" in params else f"{path}.speed"
            raise ctx.fail(key, f"a speed > 0 (without {path}.speed the reference cruises at the model's v_max)",
                           vmax)
    spec = ref.controller_spec()
    gains = spec.pop("gains")
    try:
        known = type(make_reference(model, state, spec)).defaults
    except C3BFInputError as exc:
        raise ScenarioError(f"{ctx.source}: {path}: {exc}") from None
    for k in gains:
        if k not in known:
            raise ctx.fail(_join(_join(path, "gains"), k), f"a gain among {sorted(known)}", show=False)
    try:
        make_reference(model, state, ref.controller_spec())
    except C3BFInputError as exc:
        raise ScenarioError(f"{ctx.source}: {_join(path, 'gains')}: {exc}") from None


def parse_scenario(data: Mapping[str, Any], source: str = "<dict>", *, allow_long: bool = False) -> Scenario:
    """Validate a scenario table (as read from TOML) and build a :class:`Scenario`.

    Parameters
    ----------
    data : mapping
        The scenario table.
    source : str
        Where it came from (starts every error message).
    allow_long : bool
        Accept more than :data:`c3bf._checks.MAX_STEPS` integration steps.

    Raises
    ------
    ScenarioError
        Naming ``source``, the key's path and what was expected; also beyond
        the limits :data:`c3bf._checks.MAX_STEPS` (steps ``duration / dt``) and
        :data:`c3bf._checks.MAX_OBSTACLES` (obstacles).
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
    ctx.check(checks.step_count, duration, "duration", dt, allow_long=allow_long)
    tags = top.get("tags", [])
    if not isinstance(tags, list):
        raise ctx.fail("tags", "an array of strings", tags)
    tags = tuple(_string(ctx, tg, f"tags[{i}]") for i, tg in enumerate(tags))

    robot = _table(ctx, top["robot"], "robot", _ROBOT)
    mname, params, model = _model_info(ctx, robot["model"], robot.get("params", {}), "robot")
    state = _vector(ctx, robot["state"], "robot.state", model.n)
    radius = _number(ctx, robot["radius"], "robot.radius", nonneg=True) if "radius" in robot else None
    ref = _reference(ctx, top["reference"], "reference", model.dim)
    _check_reference(ctx, "reference", "robot.params", model, params, state, ref)
    filt = _filter(ctx, top.get("filter", {}), "filter", model.m, bounds=(model.u_min, model.u_max))
    _check_limits(ctx, "filter.limits", model, filt)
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
        _check_reference(ctx, _join(path, "reference"),
                         _join(path if "params" in t else "robot", "params"), amodel, ap, ast, aref)
        if "filter" in t:
            afilt = _filter(ctx, t["filter"], _join(path, "filter"), amodel.m,
                            base=filt if amodel.m == model.m else None, bounds=(amodel.u_min, amodel.u_max))
            _check_limits(ctx, _join(path, "filter.limits"), amodel, afilt)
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
    if len(raw_obs) > checks.MAX_OBSTACLES:
        raise ScenarioError(
            f"{source}: obstacles: expected at most {checks.MAX_OBSTACLES:,} obstacles, got {len(raw_obs):,}")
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
        realism=_realism(ctx, top["realism"], "realism", [make_model(a.model, **a.params) for a in agents])
        if "realism" in top else {},
    )


# ------------------------------------------------------------------ files
def builtin_dir() -> Path:
    """Directory of the built-in scenario files."""
    return Path(str(resources.files("c3bf.scenarios").joinpath("builtin")))


_BOM = b"\xef\xbb\xbf"


def read_text(path: Path) -> str:
    """The UTF-8 text of a scenario file, at most :data:`c3bf._checks.MAX_SCENARIO_BYTES` bytes.

    A UTF-8 byte-order mark is stripped.  Folders, unreadable files, larger
    files (read no further than the limit, so ``/dev/zero`` stops at once) and
    text that is not UTF-8 raise :class:`ScenarioError` in one line.
    """
    limit = checks.MAX_SCENARIO_BYTES
    if path.is_dir():
        raise ScenarioError(f"{path}: is a directory; expected a scenario .toml file")
    try:
        with open(path, "rb") as fh:
            raw = fh.read(limit + 1)
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read scenario file ({exc.strerror})") from None
    if len(raw) > limit:
        raise ScenarioError(f"{path}: expected a scenario file of at most {limit:,} bytes, got a larger one")
    if raw.startswith(_BOM):
        raw = raw[len(_BOM):]
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(
            f"{path}: expected UTF-8 text, got byte 0x{raw[exc.start]:02x} at offset {exc.start}"
        ) from None


def _read(path: Path, allow_long: bool = False) -> Scenario:
    text = read_text(path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML ({exc})") from None
    return parse_scenario(data, str(path), allow_long=allow_long)


def scenario_names() -> list[str]:
    """Names of the built-in scenarios, sorted (the file names, without reading the files)."""
    return sorted(x.stem for x in builtin_dir().glob("*.toml"))


def load_scenario(name_or_path: str | Path, *, allow_long: bool = False) -> Scenario:
    """Load a built-in scenario by name, or a scenario file by path.

    Parameters
    ----------
    name_or_path : str or Path
        A built-in name (see :func:`list_scenarios`) or a path to a ``.toml`` file.
    allow_long : bool
        Accept more than :data:`c3bf._checks.MAX_STEPS` integration steps.

    Raises
    ------
    ScenarioError
        Unknown name, a folder, unreadable, too large or non-UTF-8 file, or a
        schema violation (file + key path).
    """
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists() or any(sep in str(name_or_path) for sep in ("/", "\\")):
        return _read(p, allow_long)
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
