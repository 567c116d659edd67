"""The simulation loop: plant integration, reference controller and safety filter.

Time stepping
-------------
Each robot's commands act on a plant (:mod:`c3bf.sim.plants`, chosen with
``simulate(..., plant=...)`` or the scenario's ``[plant]`` table).  The default,
ideal plant integrates the robot's plant dynamics (``model.plant().dynamics``,
the exact kinematic bicycle for the bicycle) with the classical fixed-step RK4
at ``dt`` (:func:`c3bf.sim.integrate.rk4_step`):

.. math::

    k_1 = F(x_k, u),\\ k_2 = F(x_k + \\tfrac{dt}{2} k_1, u),\\
    k_3 = F(x_k + \\tfrac{dt}{2} k_2, u),\\ k_4 = F(x_k + dt\\, k_3, u),

    x_{k+1} = x_k + \\tfrac{dt}{6}(k_1 + 2k_2 + 2k_3 + k_4).

The reference controller and the filter run at ``control_rate`` (period
``T_c = N dt``, ``N`` an integer) and their output is held constant over the
``N`` RK4 steps (zero-order hold, :func:`c3bf.sim.integrate.hold`):
``u(t) = u(t_j)`` for ``t_j <= t < t_j + T_c``.
Obstacles move with constant velocity, ``c(t) = c_0 + c_dot t``.  A physics
plant (``"mujoco"``) holds the same ``u`` over the period as actuator commands
and reports the measured state; the filter sees only that state.

Multi-agent
-----------
Each robot runs its own filter and sees every other robot ``j`` as a moving
circle/sphere of radius ``w_j / 2`` (the other's robot radius) centred at its
reference point ``p_{v,j}`` and moving with ``v_{v,j}``.  The filter adds its
own radius, so the enclosing radius of that obstacle is ``w_i/2 + w_j/2 +
margin`` — each radius counted once.

Sampled-data margin
-------------------
By default (``[filter] sampled_margin = true``) each robot's filter is built with
``sample_period = T_c``: every enclosing radius grows by the margin of
:func:`c3bf.filter.config.sampled_margin`, which covers the motion over one hold
(issue 9 item 4); ``sampled_margin = false`` gives the paper's continuous-time filter.

Clearance along the integration
-------------------------------
Besides the control instants, the true clearance is checked along each hold
(``AgentTrace.hold_clearance``): after every RK4 step of the ideal plant and, for
circles, spheres and the other robots (whose clearance is a distance between
centres), at the minimum of the distance between two RK4 steps, where the
relative motion is known from the states and velocities at both ends: the cubic
Hermite interpolant of the relative position (exact for the point masses, whose
relative motion over a hold is quadratic) is evaluated at
:data:`c3bf.sim.clearance.BETWEEN_SAMPLES` points per RK4 step.  Physics plants report no
intermediate states: their holds are checked at the instants only (and by the
engine's contacts).

Recording
---------
One row per control instant plus the final state (see
:class:`~c3bf.sim.result.AgentTrace`).  The clearance is the true one,
:meth:`c3bf.Obstacle.clearance` between the robot's disc/sphere and the real
shape (not the inflated circle).  For an unfiltered run (``barrier="none"``)
``h``, ``r``, ``rel_p``, ``rel_v`` are still evaluated with the scenario's
barrier, for comparison, and ``status`` is ``"none"``.

A non-finite state or reference stops the run: the traces end at the last
finite state and :attr:`SimResult.aborted` says why.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from c3bf import _checks as checks
from c3bf.barriers import make_barrier
from c3bf.control import make_reference
from c3bf.errors import C3BFInputError
from c3bf.filter import SafetyFilter
from c3bf.geometry import Obstacle
from c3bf.models import make_model
from c3bf.scenarios.loader import AgentSpec, Scenario, load_scenario
from c3bf.sim.clearance import point_rate, segment_min_distance
from c3bf.sim.plants import available_plants, make_plant
from c3bf.sim.realism import Realism, RealismRun, make_realism
from c3bf.sim.result import AgentTrace, SimResult

__all__ = ["simulate"]



class _Agent:
    """Run-time state of one robot."""

    def __init__(self, spec: AgentSpec, barrier: str | None, plant: str, plant_options: dict, dt: float,
                 obstacles: list[Obstacle], control_period: float | None = None,
                 realism: Realism | None = None, index: int = 0) -> None:
        self.spec = spec
        self.name = spec.name
        self.model = make_model(spec.model, **spec.params)
        rl = Realism() if realism is None else realism
        # the plant's model: the filter's, or one with mismatched parameters (c3bf.sim.realism)
        self.true_model = rl.plant_model(self.model, spec.params)
        self.plant_model = self.true_model.plant()
        self.sensor = RealismRun(rl, self.model, plant, index)
        self.plant = make_plant(plant, self.true_model, dt=dt, **rl.plant_options(self.model, plant, plant_options))
        self.plant.reset(np.array(spec.state, dtype=float), obstacles)
        self.x = self.plant.state()
        self.contacts: list = []
        self.radius = self.model.default_radius if spec.radius is None else float(spec.radius)
        self.ref = make_reference(self.model, self.x, spec.reference.controller_spec())
        fs = spec.filter
        name = fs.barrier if barrier is None else barrier
        self.barrier_name = name
        kw: dict[str, Any] = dict(
            gamma=fs.gamma,
            weights=None if fs.weights is None else np.array(fs.weights),
            u_min=None if fs.u_min is None else np.array(fs.u_min),
            u_max=None if fs.u_max is None else np.array(fs.u_max),
            robot_radius=self.radius,
            margin=fs.margin,
            limits=fs.limits,
            sample_period=control_period if getattr(fs, "sampled_margin", False) else None,
            tie_break=fs.tie_break,
        )
        probe_name = fs.barrier if name == "none" else name
        opts = fs.options if probe_name == fs.barrier else {}
        bar = make_barrier(probe_name, **opts)
        if probe_name == "c3bf-horizon" and not {"tau", "v_max"} & set(opts):
            bar = _scene_horizon(self.model, obstacles, self.radius, kw)
        self.h_barrier = probe_name
        if name == "none":
            self.filter = None
            self.probe = SafetyFilter(self.model, bar, **kw)
        else:
            self.filter = SafetyFilter(self.model, bar, slack_penalty=fs.slack_penalty, **kw)
            self.probe = self.filter
        self.u = np.zeros(self.model.m)
        self.rows: dict[str, list] = {k: [] for k in (
            "t", "x", "u", "u_ref", "position", "h", "r", "rel_p", "rel_v", "clearance", "status",
            "filter_time_s", "slack", "hold_clearance")}

    def disc(self) -> Obstacle:
        """This robot as an obstacle for the others (radius = own robot radius)."""
        pk = self.true_model.point(self.x)
        return Obstacle(center=pk.position, velocity=pk.velocity, radius=max(self.radius, 1e-9), name=self.name)


def _scene_horizon(model: Any, obstacles: list[Obstacle], radius: float, kw: dict) -> Any:
    """``c3bf-horizon`` with the scene's fixed horizon (:meth:`c3bf.barriers.horizon.HorizonC3BF.for_scene`).

    ``v_obs``: the fastest scripted obstacle, or the robot's own speed limit if faster (the other
    robots); ``r_max``: the largest enclosing radius of a scripted obstacle or of a robot like this
    one, with the margin and the sampled-data margin.
    """
    from c3bf.barriers.horizon import HorizonC3BF
    from c3bf.filter.config import FilterConfig

    cfg = FilterConfig.from_args(model, "c3bf", **{k: v for k, v in kw.items() if k != "robot_radius"},
                                 robot_radius=radius, warn=False)
    vm = model.speed_limit(cfg.limits)
    vm = float(model.params.v_max) if not np.isfinite(vm) else vm
    v_obs = max([float(np.linalg.norm(ob.velocity)) for ob in obstacles] + [vm])
    r_max = max([ob.enclosing_radius(radius, cfg.margin) for ob in obstacles] + [2 * radius + cfg.margin])
    return HorizonC3BF.for_scene(model, v_obs, r_max, v_max=vm)


def _as_scenario(scenario: Scenario | str, allow_long: bool = False) -> Scenario:
    if isinstance(scenario, Scenario):
        return scenario
    if isinstance(scenario, str):
        return load_scenario(scenario, allow_long=allow_long)
    raise C3BFInputError(f"simulate: expected a Scenario or a scenario name/path, got {type(scenario).__name__}")


#: RK4 steps from which :func:`simulate` shows a progress bar by default (on a terminal)
PROGRESS_STEPS = 100_000


def _progress(steps: range, enabled: bool | None, rk4_steps: int, name: str):
    """``steps`` wrapped in a tqdm bar on stderr; ``enabled=None``: on a terminal for long runs only."""
    if enabled is None and rk4_steps < PROGRESS_STEPS:
        return steps
    import sys

    from tqdm import tqdm

    return tqdm(steps, desc=f"simulate {name}", unit="step", file=sys.stderr,
                disable=None if enabled is None else not enabled)


def simulate(scenario: Scenario | str, barrier: str | None = None, *, duration: float | None = None,
             dt: float | None = None, allow_long: bool = False, progress: bool | None = None,
             plant: str | None = None, plant_options: dict | None = None,
             realism: Realism | dict | None = None) -> SimResult:
    """Run a scenario: the plant, and the reference + filter at ``control_rate`` (ZOH).

    Parameters
    ----------
    scenario : Scenario or str
        A loaded scenario, or a built-in name / ``.toml`` path.
    barrier : str, optional
        ``None``: each robot's barrier from the scenario; ``"none"``: the
        reference runs unfiltered; any other name (``"c3bf"``, ``"hocbf"``,
        ...) replaces the scenario's barrier for every robot (barrier options
        of the scenario apply only to its own barrier).
    duration, dt : float, optional
        Override the scenario's duration and integration step (``dt`` must
        still divide the control period).
    allow_long : bool
        Run more than :data:`c3bf._checks.MAX_STEPS` integration steps
        ``duration / dt`` (refused otherwise, before any work).
    progress : bool, optional
        Show a progress bar of the control steps on stderr; ``None``: only on
        a terminal and from :data:`PROGRESS_STEPS` RK4 steps on.
    plant : {"ideal", "mujoco"}, optional
        What the commands act on (:func:`c3bf.sim.plants.make_plant`, one
        plant per robot, reset to its initial state with the scripted
        obstacles); ``None``: the scenario's ``[plant]`` table, else
        ``"ideal"`` (the model's plant dynamics with RK4 at ``dt``).
    plant_options : dict, optional
        Keyword options of the plant (e.g. ``{"timestep": 0.001}``); ``None``:
        the scenario's ``[plant]`` options when ``plant`` is ``None``, else none.
    realism : Realism or dict, optional
        Sensor noise, obstacle estimation, latency, control rate, actuator lag
        and parameter mismatch (:mod:`c3bf.sim.realism`); ``None``: the
        scenario's ``[realism]`` table, else none (an ideal run).  The filter
        and the reference see the measurement; the recorded state, position
        and clearance are the plant's true ones.

    Returns
    -------
    SimResult
        ``meta["plant"]`` names the plant; ``meta["contacts"]`` (``None`` for
        the ideal plant) holds, per robot, the engine's contacts with the
        scripted obstacles cross-checked with the sampled clearance;
        ``meta["realism"]`` the knob settings.
    """
    sc = _as_scenario(scenario, checks.boolean(allow_long, "simulate allow_long"))
    if barrier is not None and not isinstance(barrier, str):
        raise C3BFInputError(f"simulate barrier: expected a barrier name, 'none' or None, got {barrier!r}")
    T = sc.duration if duration is None else checks.positive(duration, "simulate duration", unit="s")
    step = sc.dt if dt is None else checks.positive(dt, "simulate dt", unit="s")
    checks.step_count(T, step, "simulate", allow_long=allow_long)
    checks.count_at_most(len(sc.obstacles), checks.MAX_OBSTACLES, "simulate obstacles",
                         hint="c3bf._checks.MAX_OBSTACLES")
    rl = make_realism(getattr(sc, "realism", None) if realism is None else realism)
    rate = rl.control_rate or sc.control_rate
    Tc = 1.0 / rate
    if rl.control_rate:  # a new rate: shorten the RK4 step to divide its period
        step = Tc / max(1, math.ceil(Tc / step - 1e-9))
    nsub = int(round(Tc / step))
    if nsub < 1 or abs(nsub * step - Tc) > 1e-9 * Tc:
        raise C3BFInputError(f"simulate: dt = {step} s must divide the control period {Tc} s")
    nctrl = int(round(T * rate))
    plant_name, popts = _plant_choice(sc, plant, plant_options)

    scripted = list(sc.obstacles)
    agents = [_Agent(a, barrier, plant_name, popts, step, scripted, Tc, rl, i) for i, a in enumerate(sc.agents)]
    M = len(scripted)
    d = agents[0].model.dim
    centers: list[np.ndarray] = []
    aborted: str | None = None

    for k in _progress(range(nctrl + 1), progress, nctrl * nsub, sc.name):
        t = k * Tc
        now = [ob.at(t) for ob in scripted]
        discs = [a.disc() for a in agents] if len(agents) > 1 else []
        centers.append(np.array([ob.center for ob in now]).reshape(M, d))
        for i, ag in enumerate(agents):
            obs = now + [discs[j] for j in range(len(agents)) if j != i]
            xm, seen = ag.sensor.measure(ag.x, obs, Tc)  # (ag.x, obs) themselves in an ideal run
            u_ref = np.asarray(ag.ref(t, xm), dtype=float)
            if not np.all(np.isfinite(u_ref)):
                aborted = f"non-finite reference input of agent {ag.name!r} at t = {t:.4f} s"
                break
            if ag.filter is not None:
                u, info = ag.filter(xm, u_ref, seen)
                status, ftime = info.status, info.solve_time_s
                slack = float(info.slack.max()) if info.slack.size else 0.0
                lie = info.lie
                if lie is None:  # a filter fast path may skip the raw barrier data
                    _, _, lie = ag.probe.constraints(xm, seen)
            else:
                u = u_ref
                _, _, lie = ag.probe.constraints(xm, seen)
                status, ftime, slack = "none", 0.0, 0.0
            pos = ag.true_model.position(ag.x)
            rows = ag.rows
            rows["t"].append(t)
            rows["x"].append(ag.x.copy())
            # the final row repeats the last applied input (nothing is applied after it)
            last = k == nctrl
            rows["u"].append(ag.u.copy() if last and k > 0 else u)
            rows["u_ref"].append(rows["u_ref"][-1] if last and k > 0 else u_ref)
            rows["position"].append(pos)
            rows["h"].append(lie.h.copy())
            rows["r"].append(lie.r.copy())
            rows["rel_p"].append(lie.p.copy())
            rows["rel_v"].append(lie.v.copy())
            rows["clearance"].append(np.array([ob.clearance(pos, ag.radius) for ob in obs]))
            rows["status"].append(status)
            rows["filter_time_s"].append(ftime)
            rows["slack"].append(slack)
            ag.u = np.asarray(u, dtype=float)
        if aborted is not None or k == nctrl:
            if aborted is not None:
                _trim(agents, centers)
            break
        for ag in agents:
            ag.plant.step(ag.sensor.actuate(ag.u, Tc), Tc)
            x = ag.plant.state()
            ag.contacts.extend(ag.plant.contacts())
            if not np.all(np.isfinite(x)):
                why = getattr(ag.plant, "diverged", None)
                aborted = f"non-finite state of agent {ag.name!r} after t = {t:.4f} s" + (f" ({why})" if why else "")
                break
            ag.x = x
        if aborted is not None:
            break
        for ag, cl in zip(agents, _hold_clearance(agents, scripted, t, Tc)):
            ag.rows["hold_clearance"].append(cl)

    traces = []
    for i, ag in enumerate(agents):
        r = ag.rows
        K = M + len(agents) - 1
        nT = len(r["t"])
        names = [ob.name or f"obstacle{j}" for j, ob in enumerate(scripted)] + [
            a.name for j, a in enumerate(agents) if j != i
        ]
        hc = np.full((nT, K), np.nan)
        if r["hold_clearance"]:
            n_h = min(len(r["hold_clearance"]), nT)
            hc[:n_h] = np.array(r["hold_clearance"][:n_h]).reshape(n_h, K)
        traces.append(
            AgentTrace(
                name=ag.name,
                model=ag.model.name,
                barrier=ag.barrier_name,
                robot_radius=ag.radius,
                t=np.array(r["t"]),
                x=np.array(r["x"]).reshape(nT, ag.model.n),
                u=np.array(r["u"]).reshape(nT, ag.model.m),
                u_ref=np.array(r["u_ref"]).reshape(nT, ag.model.m),
                position=np.array(r["position"]).reshape(nT, d),
                h=np.array(r["h"]).reshape(nT, K),
                r=np.array(r["r"]).reshape(nT, K),
                rel_p=np.array(r["rel_p"]).reshape(nT, K, d),
                rel_v=np.array(r["rel_v"]).reshape(nT, K, d),
                clearance=np.array(r["clearance"]).reshape(nT, K),
                status=np.array(r["status"], dtype=str),
                filter_time_s=np.array(r["filter_time_s"]),
                slack=np.array(r["slack"]),
                goal=None if ag.ref.goal is None else ag.ref.goal.copy(),
                obstacle_names=names,
                direction=ag.ref.direction.copy(),
                cruise_speed=float(ag.ref.speed),
                goal_tolerance=float(ag.spec.reference.tolerance),
                h_barrier=ag.h_barrier,
                speed=np.asarray(ag.model.speed(np.array(r["x"]).reshape(nT, ag.model.n)), dtype=float),
                speed_limit=float(ag.model.speed_limit(ag.filter.limits if ag.filter is not None
                                                      and ag.filter.limits is not None else None)),
                limits=bool(ag.filter is not None and ag.filter.limits is not None),
                hold_clearance=hc,
                sampled_margin=float(ag.probe.config.sampled_margin),
            )
        )
    nrow = traces[0].t.shape[0]
    return SimResult(
        scenario=sc.name,
        t=traces[0].t.copy(),
        agents=traces,
        obstacle_centers=np.array(centers[:nrow]).reshape(nrow, M, d),
        obstacles=scripted,
        dt=step,
        control_dt=Tc,
        meta={
            "description": sc.description,
            "expect": dict(sc.expect),
            "tags": list(sc.tags),
            "source": sc.source,
            "barrier": barrier if barrier is not None else sc.barrier,
            "duration": T,
            "control_rate": rate,
            "realism": rl.to_dict(),
            "plant": plant_name,
            "contacts": None if plant_name == "ideal" else {
                ag.name: _contact_check(ag.contacts, tr.clearance[:, :M]) for ag, tr in zip(agents, traces)
            },
        },
        aborted=aborted,
    )


def _motion(ag: _Agent, u: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Reference-point positions and true velocities ``dp_v/dt`` (N + 1, d) along the last hold, or None.

    None when the plant reports no intermediate states (physics plants).  The velocity is the true one
    along the plant's flow (:func:`c3bf.sim.clearance.point_rate`; for the paper's bicycle it is not the
    heading velocity the barrier uses).
    """
    traj = getattr(ag.plant, "trajectory", None)
    if traj is None:
        return None
    return point_rate(ag.plant_model, ag.plant_model.dynamics, np.asarray(traj, dtype=float), u, per_row=True)


def _segment_min(q: np.ndarray, dq: np.ndarray, h: float) -> np.ndarray:
    """Smallest ``|q|`` (K,) over every RK4 step from relative positions/rates ``q``, ``dq`` (N + 1, K, d)."""
    return segment_min_distance(q[:-1], dq[:-1], q[1:], dq[1:], h).min(axis=0)


def _hold_clearance(agents: list[_Agent], scripted: list[Obstacle], t: float, Tc: float) -> list[np.ndarray]:
    """Per agent, the smallest true clearance over the hold ``(t, t + T_c]`` to each obstacle it sees (K,).

    After every RK4 step and, for circles, spheres and the other robots, between the steps
    (module docstring); NaN for a hold whose plant reports no intermediate states.
    """
    motions = [_motion(ag, ag.u) for ag in agents]
    out = []
    for i, ag in enumerate(agents):
        mo = motions[i]
        others = [j for j in range(len(agents)) if j != i]
        K = len(scripted) + len(others)
        if mo is None:
            out.append(np.full(K, np.nan))
            continue
        P, Vp = mo
        N1 = P.shape[0]
        h = Tc / (N1 - 1) if N1 > 1 else Tc
        times = t + h * np.arange(N1)
        cl = np.empty(K)
        for k, ob in enumerate(scripted):
            if ob.kind in ("circle", "sphere"):
                C = ob.center[None, :] + ob.velocity[None, :] * times[:, None]
                q = (C - P)[:, None, :]
                dq = (ob.velocity[None, :] - Vp)[:, None, :]
                cl[k] = float(_segment_min(q, dq, h)[0]) - ob.radius - ag.radius
            else:  # the shape's own clearance after every RK4 step
                cl[k] = min(ob.at(float(tj)).clearance(P[j], ag.radius) for j, tj in enumerate(times) if j > 0)
        for kk, j in enumerate(others):
            mj = motions[j]
            if mj is None:
                cl[len(scripted) + kk] = np.nan
                continue
            q = (mj[0] - P)[:, None, :]
            dq = (mj[1] - Vp)[:, None, :]
            cl[len(scripted) + kk] = float(_segment_min(q, dq, h)[0]) - max(agents[j].radius, 1e-9) - ag.radius
        out.append(cl)
    return out


def _plant_choice(sc: Scenario, plant: Any, options: Any) -> tuple[str, dict]:
    """The plant name and options: the arguments, else the scenario's ``[plant]`` table, else ideal."""
    if plant is None:
        table = dict(getattr(sc, "plant", None) or {})
        plant = table.pop("engine", "ideal")
        if options is None:
            options = table
    if not isinstance(plant, str) or plant not in available_plants():
        raise C3BFInputError(f"simulate plant: expected one of {available_plants()} or None, got {plant!r}")
    if options is None:
        options = {}
    if not isinstance(options, dict):
        raise C3BFInputError(f"simulate plant_options: expected a dict of plant options, got {type(options).__name__}")
    return plant, dict(options)


def _contact_check(contacts: list, clearance: np.ndarray) -> dict:
    """Engine contacts of one robot against the clearance sampled at the control instants.

    ``collided_by_contact``: the engine reported a contact between the robot's
    footprint shell and a scripted obstacle in some physics step;
    ``collided_by_distance``: ``min clearance < 0`` at some control instant.
    They can differ only by a graze shorter than a control period
    (``agree`` says whether they do).
    """
    by_contact = bool(contacts)
    by_distance = bool(clearance.size and np.nanmin(clearance) < 0.0)
    return {
        "count": len(contacts),
        "collided_by_contact": by_contact,
        "collided_by_distance": by_distance,
        "agree": by_contact == by_distance,
        "first_contact_s": float(contacts[0].time) if contacts else None,
        "max_depth_m": float(max(c.depth for c in contacts)) if contacts else None,
        "obstacles": sorted({c.name for c in contacts}),
    }


def _trim(agents: list[_Agent], centers: list) -> None:
    """Make every agent's rows as long as the shortest (an abort can stop mid-row)."""
    n = min(len(a.rows["t"]) for a in agents)
    for a in agents:
        for key in a.rows:
            del a.rows[key][n:]
    del centers[n:]
