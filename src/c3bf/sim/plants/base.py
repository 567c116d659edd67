"""The plant interface, the ideal (RK4) plant and the plant registry.

A *plant* is what the filter's commands act on.  The simulation loop
(:func:`c3bf.sim.simulate`) only ever talks to a plant through

* :meth:`Plant.reset` ``(x0, obstacles)``: put the robot at ``x0`` (the filter
  model's coordinates) and the scripted obstacles at their ``t = 0`` places;
* :meth:`Plant.step` ``(u, period)``: hold the filter model's input ``u`` for
  one control period ``T_c`` (zero-order hold, ``u(t) = u(t_j)`` on
  ``[t_j, t_j + T_c)``);
* :meth:`Plant.state`: the measured state, in the filter model's coordinates;
* :meth:`Plant.contacts`: the engine's contacts between the robot and the
  obstacles during the last step (always empty for the ideal plant);
* :attr:`Plant.time`: the plant's clock, s.

The ideal plant integrates the model's own plant dynamics
(``model.plant().dynamics``; the exact kinematic bicycle for the bicycle) with
:func:`c3bf.sim.integrate.hold`, ``N = T_c / dt`` RK4 steps per period: the
filter meets a plant it knows exactly.  Physics plants
(:mod:`c3bf.sim.plants.mujoco`) map the same ``u`` to actuator commands.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Sequence

import math

import numpy as np

from c3bf._checks import Registry, positive
from c3bf.errors import C3BFInputError
from c3bf.geometry import Obstacle
from c3bf.models.base import Model
from c3bf.sim.integrate import hold

__all__ = ["Plant", "IdealPlant", "EnginePlant", "Contact", "make_plant", "available_plants", "register_plant",
           "substeps_of", "may_touch"]


@dataclass(frozen=True)
class Contact:
    """One engine contact between the robot and a scripted obstacle.

    Attributes
    ----------
    time : float
        Plant time of the physics step that reported it, s.
    obstacle : int
        Index of the obstacle in the list given to :meth:`Plant.reset`.
    name : str
        The obstacle's name (``obstacle{k}`` when it has none).
    depth : float
        Penetration depth reported by the engine, m (>= 0 means overlap).
    """

    time: float
    obstacle: int
    name: str
    depth: float


def substeps_of(period: float, dt: float, what: str = "plant") -> int:
    """Number ``N = T_c / dt`` of integration steps in one control period (must be a whole number >= 1)."""
    n = int(round(period / dt))
    if n < 1 or abs(n * dt - period) > 1e-9 * period:
        raise C3BFInputError(f"{what}: expected a step dt = {dt} s that divides the control period {period} s")
    return n


def may_touch(model: Model, x: np.ndarray, obstacles: Sequence[Obstacle], t: float, period: float) -> bool:
    """Whether the robot's disc can touch an obstacle within the coming control period.

    True when some obstacle's true clearance to the disc at ``p_v(x)`` (radius
    ``model.default_radius``, the obstacle at time ``t``) is below the reach

    .. math:: 2\\,(|v_v| + |\\dot c|)\\,T_c + 5\\ \\mathrm{cm}

    (twice the distance the two close at their present speeds, plus 5 cm).
    Physics plants scan for contacts only in such periods.  For an ellipse or
    ellipsoid the exact clearance (an iterative solve) is computed only when its
    bounding sphere (radius the largest semi-axis) is within reach; a state that
    is not finite never touches.
    """
    if not obstacles or not np.all(np.isfinite(x)):
        return False
    pk = model.point(x)
    p = pk.position
    speed = float(np.linalg.norm(pk.velocity))
    r = float(model.default_radius)
    for ob in obstacles:
        reach = 2.0 * (speed + float(np.linalg.norm(ob.velocity))) * period + 0.05
        if ob.kind in ("circle", "sphere"):  # the exact clearance, without building the moved obstacle
            if float(np.linalg.norm(p - (ob.center + ob.velocity * t))) - ob.radius - r < reach:
                return True
            continue
        if ob.kind in ("ellipse", "ellipsoid"):
            bound = float(np.linalg.norm(p - (ob.center + ob.velocity * t))) - float(np.max(ob.axes)) - r
            if bound >= reach:  # a lower bound of the clearance is out of reach already
                continue
        if ob.at(t).clearance(p, r) < reach:
            return True
    return False


class Plant:
    """Base class of the plants (see the module docstring).

    Parameters
    ----------
    model : Model
        The filter's model: :meth:`state` is in its coordinates and
        :meth:`step` takes its input.
    """

    name: str = "plant"

    def __init__(self, model: Model) -> None:
        if not isinstance(model, Model):
            raise C3BFInputError(f"plant: expected a c3bf Model, got {type(model).__name__}")
        self.model = model
        self.time = 0.0
        self.obstacles: list[Obstacle] = []

    def reset(self, x0: Any, obstacles: Sequence[Obstacle] = (), u0: Any = None) -> None:
        """Put the robot at state ``x0`` and the obstacles at their ``t = 0`` places; ``time = 0``.

        ``u0`` (m,), optional: the input the actuators have settled at (a plant
        without actuator state ignores it).
        """
        raise NotImplementedError

    def step(self, u: Any, period: float) -> None:
        """Hold the filter model's input ``u`` (m,) for one control period ``T_c = period`` s."""
        raise NotImplementedError

    def state(self) -> np.ndarray:
        """The measured state (n,) in the filter model's coordinates (a fresh array)."""
        raise NotImplementedError

    def contacts(self) -> list[Contact]:
        """Engine contacts with the obstacles registered during the last :meth:`step`."""
        return []

    def _check_obstacles(self, obstacles: Sequence[Obstacle]) -> list[Obstacle]:
        obs = list(obstacles)
        for k, ob in enumerate(obstacles):
            if not isinstance(ob, Obstacle):
                raise C3BFInputError(f"{self.name} plant reset: obstacles[{k}]: expected an Obstacle, "
                                     f"got {type(ob).__name__}")
            if ob.dim != self.model.dim:
                raise C3BFInputError(f"{self.name} plant reset: obstacles[{k}]: expected a {self.model.dim}D "
                                     f"obstacle for the {self.model.name} model, got {ob.dim}D")
        return obs

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.model.name}, t={self.time:g})"


class EnginePlant(Plant):
    """What the physics-engine plants (MuJoCo, PyBullet) share; each engine's calls stay in its subclass.

    The subclass sets :attr:`robots` (model name -> its robot class),
    :attr:`default_timesteps` and :attr:`supported_what`, and implements
    :meth:`_built`, :meth:`_build`, :meth:`_start` and :meth:`step` (starting
    with :meth:`_begin_step`).  This class resolves the physics step, builds
    the robot from the hardware options, validates the arguments of
    :meth:`reset` and :meth:`step`, keeps the obstacles' straight-line motion
    ``c(t) = c_0 + c_dot t``, records the contacts, and answers :meth:`state`
    (all NaN once :attr:`diverged` is set) and :meth:`contacts`.

    Parameters
    ----------
    model : Model
        The filter's model; its name must be a key of :attr:`robots`.
    dt : float, optional
        The scenario's integration step: the physics step is
        ``min(dt, default)`` unless ``timestep`` is given.
    timestep : float, optional
        Physics step, s.  Each control period ``T_c`` takes
        ``N = ceil(T_c / timestep)`` steps of ``T_c / N``.
    hardware : dict
        Overrides of the robot's hardware dataclass fields.
    """

    #: model name -> the engine's robot class ``cls(model, hardware)``
    robots: dict[str, type] = {}
    #: model name -> default physics step, s
    default_timesteps: dict[str, float] = {}
    #: what a supported model has, for the error message ("MuJoCo scene", "PyBullet robot")
    supported_what = "physics robot"

    def __init__(self, model: Model, dt: float | None = None, timestep: float | None = None,
                 hardware: dict | None = None) -> None:
        super().__init__(model)
        if model.name not in self.robots:
            raise C3BFInputError(f"{self.name} plant: expected a model with a {self.supported_what} "
                                 f"{sorted(self.robots)}, got {model.name!r}")
        default = self.default_timesteps[model.name]
        if timestep is not None:
            self.timestep = positive(timestep, f"{self.name} plant timestep", unit="s")
        elif dt is not None:
            self.timestep = min(positive(dt, f"{self.name} plant dt", unit="s"), default)
        else:
            self.timestep = default
        try:
            self.robot = self.robots[model.name](model, dict(hardware or {}))
        except TypeError as exc:
            raise C3BFInputError(f"{self.name} plant: unknown hardware option ({exc})") from None
        self._scene_key: Any = None
        self._contacts: list[Contact] = []
        self._x = np.zeros(model.n)
        #: physics steps since the last :meth:`reset`
        self.physics_steps = 0
        #: why the simulation stopped being trustworthy, ``None`` while it is
        self.diverged: str | None = None

    def _built(self) -> bool:
        """Whether :meth:`reset` has built a scene."""
        raise NotImplementedError

    def _build(self, obstacles: list[Obstacle]) -> None:
        """Build the engine's scene: the robot and one body per obstacle."""
        raise NotImplementedError

    def _start(self, x: np.ndarray, u0: np.ndarray | None) -> np.ndarray:
        """Put the robot at ``x`` (actuators at ``u0``) and the obstacles at ``t = 0``; returns the measured state."""
        raise NotImplementedError

    def _require_scene(self, what: str) -> None:
        if not self._built():
            raise C3BFInputError(f"{self.name} plant: call reset(x0, obstacles) before {what}")

    def reset(self, x0: Any, obstacles: Sequence[Obstacle] = (), u0: Any = None) -> None:
        """Build (or reuse) the scene, put the robot at ``x0``; ``u0`` presets the actuator state (quadrotor).

        The scene is rebuilt only when the obstacles changed (it is keyed by their ``repr``).
        """
        obs = self._check_obstacles(obstacles)
        x = np.array(self.model.check_state(x0, "plant initial state x0"), dtype=float)
        u0a = None if u0 is None else self.model.check_input(u0, "plant initial input u0")
        key = tuple(repr(ob) for ob in obs)
        if not self._built() or key != self._scene_key:
            self._build(obs)
            self._scene_key = key
        self.obstacles = obs
        self._c0 = np.array([ob.center for ob in obs], dtype=float).reshape(len(obs), self.model.dim)
        self._cv = np.array([ob.velocity for ob in obs], dtype=float).reshape(len(obs), self.model.dim)
        self._moving = bool(np.any(self._cv))
        self.time = 0.0
        self._x = self._start(x, u0a)
        self._contacts = []
        self.physics_steps = 0
        self.diverged = None

    def _obstacle_centres(self, t: float) -> np.ndarray:
        """The obstacles' centres ``c(t) = c_0 + c_dot t``, shape (obstacles, dim)."""
        return self._c0 + self._cv * t

    def _begin_step(self, u: Any, period: float) -> tuple[np.ndarray, float, int]:
        """Check the arguments of :meth:`step`; returns ``(u, T_c, N)`` with ``N = ceil(T_c / timestep)``.

        Clears the contacts of the previous period.
        """
        self._require_scene("step")
        ua = np.asarray(u, dtype=float) if isinstance(u, np.ndarray) else None
        if ua is None or ua.shape != (self.model.m,) or not np.isfinite(ua).all():  # else the fast path
            ua = self.model.check_input(u, "plant input u")
        T = positive(period, f"{self.name} plant period", unit="s")
        n = max(1, int(math.ceil(T / self.timestep - 1e-9)))
        self._contacts = []
        return ua, T, n

    def _near_obstacles(self, period: float) -> bool:
        """Whether the shell can touch an obstacle this period (:func:`may_touch`)."""
        return may_touch(self.model, self._x, self.obstacles, self.time, period)

    def _add_contact(self, t: float, k: int, depth: float) -> None:
        """Record a contact with obstacle ``k`` at time ``t`` of penetration ``depth`` (m)."""
        name = self.obstacles[k].name or f"obstacle{k}"
        self._contacts.append(Contact(time=t, obstacle=k, name=name, depth=depth))

    def state(self) -> np.ndarray:
        """The measured state in the model's coordinates; all NaN once the simulation has diverged.

        A diverged engine goes on from a state that is not the robot's (MuJoCo
        resets it to the model's initial pose, Bullet's may be non-finite); the
        plant reports NaN instead (see :attr:`diverged`) and
        :func:`c3bf.sim.simulate` stops the run with its non-finite-state message.
        """
        self._require_scene("state")
        if self.diverged is not None:
            return np.full(self.model.n, np.nan)
        return self._x.copy()

    def contacts(self) -> list[Contact]:
        return list(self._contacts)


_PLANTS: Registry = Registry("plant")
#: class decorator adding a plant to the registry used by :func:`make_plant`
register_plant = _PLANTS.register
#: plants whose module is imported only when asked for (their engine is an optional extra)
_LAZY = {"mujoco": "c3bf.sim.plants.mujoco", "pybullet": "c3bf.sim.plants.pybullet"}


def available_plants() -> list[str]:
    """The sorted names accepted by :func:`make_plant` (whether or not their engine is installed)."""
    return sorted(set(_PLANTS.names()) | set(_LAZY))


@register_plant("ideal")
class IdealPlant(Plant):
    """The model's own plant dynamics integrated with RK4 under a zero-order hold.

    .. math:: x(t_j + T_c) = (\\Phi^{RK4}_{dt, u(t_j)})^N\\, x(t_j), \\qquad N = T_c / dt,

    with ``F = model.plant().dynamics`` (:func:`c3bf.sim.integrate.hold`).  This
    is exactly what :func:`c3bf.sim.simulate` did before plants existed.

    Parameters
    ----------
    model : Model
    dt : float
        RK4 step, s; must divide every control period given to :meth:`step`.
    """

    def __init__(self, model: Model, dt: float = 0.01) -> None:
        super().__init__(model)
        self.dt = positive(dt, "ideal plant dt", unit="s")
        self._dynamics: Callable = model.plant().dynamics
        self._x = np.zeros(model.n)

    def reset(self, x0: Any, obstacles: Sequence[Obstacle] = (), u0: Any = None) -> None:
        # u0 is ignored: the RK4 plant has no actuator state
        self.obstacles = self._check_obstacles(obstacles)
        self._x = np.array(self.model.check_state(x0, "plant initial state x0"), dtype=float)
        self.time = 0.0

    def step(self, u: Any, period: float) -> None:
        n = substeps_of(period, self.dt, "ideal plant")
        states = [self._x]
        self._x = hold(self._dynamics, self._x, np.asarray(u, dtype=float), period, n,
                       lambda x, k: states.append(x))
        #: the states at the start of the last step and after each of its RK4 steps, shape (N + 1, n)
        #: (the simulation loop checks the clearance along them, not only at the control instants)
        self.trajectory = np.array(states)
        self.time += period

    def state(self) -> np.ndarray:
        return self._x.copy()


def make_plant(name: str | Plant, model: Model, **options: Any) -> Plant:
    """Build a plant by name for a filter model.

    Parameters
    ----------
    name : {"ideal", "mujoco", "pybullet"} or Plant
        Registry name (:func:`available_plants`); a :class:`Plant` instance is
        returned unchanged (its model must be ``model``'s kind).
    model : Model
        The filter's model.
    **options
        Keyword options of the plant class (``dt`` for the ideal plant,
        ``timestep`` ... for MuJoCo, see :class:`c3bf.sim.plants.mujoco.MujocoPlant`).

    Returns
    -------
    Plant
    """
    if isinstance(name, Plant):
        if name.model.name != model.name:
            raise C3BFInputError(f"make_plant: expected a plant for the {model.name} model, "
                                 f"got one for {name.model.name}")
        return name
    if isinstance(name, str) and name in _LAZY and name not in _PLANTS.names():
        import importlib  # importing c3bf must not import an optional engine

        importlib.import_module(_LAZY[name])
    cls = _PLANTS.get(name)
    try:
        return cls(model, **options)
    except TypeError as exc:  # an option the plant does not take
        raise C3BFInputError(f"make_plant {name!r}: expected options of {cls.__name__}, got {sorted(options)} "
                             f"({exc})") from None
