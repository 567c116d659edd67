"""Physics steps per second of a plant (the ``c3bf bench`` physics rows)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from c3bf._checks import integer_at_least
from c3bf.errors import C3BFInputError
from c3bf.models import make_model
from c3bf.sim.plants.base import make_plant

__all__ = ["physics_rate", "reference_scenario"]


def reference_scenario(model_name: str) -> Any:
    """The first built-in scenario (by name) of a model: its start state, ``dt`` and control period set the timing."""
    from c3bf.scenarios import list_scenarios, load_scenario

    for info in list_scenarios():
        sc = load_scenario(info.name)
        if sc.agents[0].model == model_name:
            return sc
    raise C3BFInputError(f"physics_rate: expected a model with a built-in scenario, got {model_name!r}")


def physics_rate(plant: str, model_name: str, periods: int = 200) -> dict[str, float]:
    """Time a plant holding its robot's start input, without obstacles or a filter.

    The robot starts at the first built-in scenario's start state (for the
    model, :func:`reference_scenario`) and holds ``u = 0`` (hover thrust for
    the quadrotor) for ``periods`` control periods ``T_c`` of that scenario;
    the plant is built as :func:`c3bf.sim.simulate` builds it (``dt`` of the
    scenario).  A *physics step* is one RK4 step of ``dt`` for the ideal plant,
    one engine step for MuJoCo and PyBullet.

    Parameters
    ----------
    plant : str
        Plant name (:func:`~c3bf.sim.plants.available_plants`).
    model_name : str
    periods : int

    Returns
    -------
    dict
        ``steps_per_second`` (physics steps per wall second), ``realtime_factor``
        (simulated seconds per wall second), ``step_s`` (the physics step, s),
        ``period_s`` (``T_c``), ``steps`` (physics steps timed).
    """
    periods = integer_at_least(periods, 1, "physics_rate periods")
    sc = reference_scenario(model_name)
    model = make_model(model_name)
    T = 1.0 / float(sc.control_rate)
    p = make_plant(plant, model, dt=float(sc.dt))
    x0 = np.array(sc.agents[0].state, dtype=float)
    u = np.full(model.m, float(model.hover_thrust)) if model_name == "quadrotor" else np.zeros(model.m)
    p.reset(x0, [])
    p.step(u, T)  # warm-up (first-call costs)
    p.reset(x0, [])
    start = time.perf_counter()
    for _ in range(periods):
        p.step(u, T)
    wall = time.perf_counter() - start
    if hasattr(p, "physics_steps"):
        steps = int(p.physics_steps)
        step_s = periods * T / steps
    else:  # the ideal plant: N = T_c / dt RK4 steps per period
        step_s = float(getattr(p, "dt", sc.dt))
        steps = periods * int(round(T / step_s))
    close = getattr(p, "close", None)
    if close is not None:
        close()
    return {"steps_per_second": steps / wall, "realtime_factor": periods * T / wall, "step_s": step_s,
            "period_s": T, "steps": float(steps)}
