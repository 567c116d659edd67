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

import numpy as np

from c3bf._checks import Registry, positive
from c3bf.errors import C3BFInputError
from c3bf.geometry import Obstacle
from c3bf.models.base import Model
from c3bf.sim.integrate import hold

__all__ = ["Plant", "IdealPlant", "Contact", "make_plant", "available_plants", "register_plant", "substeps_of"]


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


_PLANTS: Registry = Registry("plant")
#: class decorator adding a plant to the registry used by :func:`make_plant`
register_plant = _PLANTS.register
#: plants whose module is imported only when asked for (their engine is an optional extra)
_LAZY = {"mujoco": "c3bf.sim.plants.mujoco"}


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
    name : {"ideal", "mujoco"} or Plant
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
