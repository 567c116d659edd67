"""Simulation results: the data every metric and picture is drawn from.

One :class:`AgentTrace` per robot, sampled at the *control* rate (one row per
control update, plus the final state).  Obstacles are recorded at the same
instants.  Everything is plain numpy so that results can be saved (``.npz``)
and plotted without re-running anything.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["AgentTrace", "SimResult"]


@dataclass
class AgentTrace:
    """The trace of one robot.

    Attributes
    ----------
    name : str
    model : str
        Registry name of the model (``"unicycle"``, ...).
    barrier : str
        Barrier name, or ``"none"`` for an unfiltered run.
    robot_radius : float
        Radius of the vehicle disc/sphere used for collision checks, m.
    t : ndarray, shape (T,)
        Control instants, s.
    x : ndarray, shape (T, n)
        State at each instant.
    u : ndarray, shape (T, m)
        Applied (filtered) input, held until the next instant (row T-1 repeats T-2).
    u_ref : ndarray, shape (T, m)
        Reference input.
    position : ndarray, shape (T, d)
        Vehicle reference point ``p_v``.
    h : ndarray, shape (T, K)
        Barrier value for each of the K obstacles this agent sees (other agents included).
    r : ndarray, shape (T, K)
        Enclosing radius enforced for each obstacle (the cone's radius), m.
    rel_p, rel_v : ndarray, shape (T, K, d)
        Relative position ``c - p_v`` and velocity ``c_dot - v_v`` used by the barrier.
    clearance : ndarray, shape (T, K)
        True clearance between the robot's disc/sphere and each obstacle's real shape, m.
    status : ndarray of str, shape (T,)
        Filter status at each instant (``"optimal"``, ``"infeasible"``, ...; ``"none"`` unfiltered).
    filter_time_s : ndarray, shape (T,)
        Wall time of each filter call, s (0 when unfiltered).
    slack : ndarray, shape (T,)
        Largest constraint violation left at each instant.
    goal : ndarray or None
        Goal position, if the reference has one.
    obstacle_names : list of str
        Names of the K obstacles (scripted ones first, then the other agents).
    direction : ndarray, shape (d,) or None
        Unit vector of the nominal motion (start to goal, or the target velocity).
    cruise_speed : float
        Nominal speed of the reference task, m/s.
    goal_tolerance : float
        Distance at which the goal counts as reached, m.
    h_barrier : str
        Barrier whose values fill ``h`` (the scenario's barrier for unfiltered runs).
    speed : ndarray, shape (T,) or None
        The speed the model's speed limit bounds (:meth:`~c3bf.models.base.Model.speed`), m/s.
    speed_limit : float
        The speed limit in force (the model's default when the filter has no limits), m/s.
    limits : bool
        Whether the filter enforced the model's limits.
    hold_clearance : ndarray, shape (T, K) or None
        Smallest true clearance to each obstacle over the hold that starts at each instant (after every
        RK4 step and between them, :mod:`c3bf.sim.engine`), m; NaN where not checked (the last row, a
        physics plant).
    sampled_margin : float
        The sampled-data margin the filter added to every radius, m (0: none).
    """

    name: str
    model: str
    barrier: str
    robot_radius: float
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    u_ref: np.ndarray
    position: np.ndarray
    h: np.ndarray
    r: np.ndarray
    rel_p: np.ndarray
    rel_v: np.ndarray
    clearance: np.ndarray
    status: np.ndarray
    filter_time_s: np.ndarray
    slack: np.ndarray
    goal: np.ndarray | None = None
    obstacle_names: list[str] = field(default_factory=list)
    direction: np.ndarray | None = None
    cruise_speed: float = float("nan")
    goal_tolerance: float = 0.1
    h_barrier: str = ""
    speed: np.ndarray | None = None
    speed_limit: float = float("inf")
    limits: bool = False
    hold_clearance: np.ndarray | None = None
    sampled_margin: float = 0.0


@dataclass
class SimResult:
    """A whole run.

    Attributes
    ----------
    scenario : str
        Scenario name.
    t : ndarray, shape (T,)
        Control instants, s.
    agents : list of AgentTrace
    obstacle_centers : ndarray, shape (T, M, d)
        Centres of the M scripted (non-agent) obstacles.
    obstacles : list
        The scripted obstacles at t = 0 (``c3bf.Obstacle``).
    dt : float
        Integration step, s.
    control_dt : float
        Control period, s.
    meta : dict
        Free-form scenario data (description, expected behaviour, ...).
    aborted : str or None
        Why the run stopped early (a non-finite state), ``None`` if it ran to the end.
    """

    scenario: str
    t: np.ndarray
    agents: list[AgentTrace]
    obstacle_centers: np.ndarray
    obstacles: list[Any]
    dt: float
    control_dt: float
    meta: dict = field(default_factory=dict)
    aborted: str | None = None
