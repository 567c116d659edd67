"""Metrics of a simulated run (JSON-serialisable) and the behaviour checks of ``[expect]``.

Per agent, with samples ``t_j`` at the control rate (``T_c`` apart) and the
held input ``u_j`` on ``[t_j, t_{j+1})``:

* ``collided``: the smallest true clearance (true shapes, not the inflated circle) is below
  zero, checked at the control instants *and along every hold* (after each RK4 step and between
  them, ``AgentTrace.hold_clearance``, :mod:`c3bf.sim.engine`);
* ``min_clearance_m`` (over the instants and the holds), ``min_clearance_at_instants_m``, ``min_h``;
* ``sampled_margin_m``: the sampled-data margin the filter added to every radius (0: none);
* ``control_deviation = sum_j |u_j - u_ref,j|^2 T_c`` (the exact integral of the held signals);
* ``path_length_m = sum_j |p_{j+1} - p_j|``;
* ``reached_goal`` / ``time_to_goal_s``: first ``t_j`` with ``|p_j - p_g| <= tol``;
* ``infeasible_steps`` (status ``infeasible`` or ``error``), ``slack_max``,
  ``filter_time_us`` (median, p95) over the filtered steps, ``steps``.

Behaviour metrics, in the frame of the nominal direction ``d`` (unit vector
from the start to the goal, or of the target velocity) and the start ``p_0``:

* ``min_forward_speed_mps = min_j <v_v,j, d>`` (< 0: the robot backs away), with
  ``v_v`` the finite-difference velocity of the reference point;
  ``min_forward_speed_en_route_mps``: the same over the samples before the robot
  first comes within ``max(0.5 m, 0.2 |p_g - p_0|)`` of its goal (where the
  reference itself slows down), the whole run without a goal;
* ``max_lateral_deviation_m = max_j |(p_j - p_0) - <p_j - p_0, d> d|``;
* per scripted obstacle ``k``, the along-track coordinate ``s_jk = <p_j - c_jk, d>``:
  ``passed`` when ``s_0k < 0`` and ``s_Tk > 0`` (started behind it, ended beyond it);
  ``overtook`` when it is also moving with ``<c_dot_k, d> > 0``;
* ``stopped_short``: the robot ends slower than 10 % of its cruise speed, away from
  its goal, behind every obstacle it started behind, and never passed one;
* ``final_speed_mps``, ``final_goal_distance_m``.
* ``peak_speed``: the largest speed the model's speed limit bounds
  (:meth:`~c3bf.models.base.Model.speed`: ``|v|`` of the unicycle and the cars,
  ``|v|`` of the point masses, ``|p_dot|`` of the quadrotor) over the control
  instants, m/s, against ``speed_limit`` (the limit the filter enforced, or the
  model's when ``limits`` is false); the top level of a multi-agent run shows
  the largest peak and the smallest limit.

Situations the barrier's guarantee does not cover (issue 9 item 6), as lists of
obstacle names (empty when there are none):

* ``started_inside``: obstacles (scripted ones and the other robots) whose true
  shape overlaps the robot at ``t = 0`` (``clearance < 0`` at the first sample;
  no barrier can then keep ``h >= 0`` from the start);
* ``enclosed_obstacles``: scripted obstacles the filter's barrier sees only
  through a much larger enclosing sphere (a cylinder under a barrier that does
  not project it, :meth:`c3bf.barriers.Barrier.encloses`; per step the filter
  flags them ``"enclosed"`` in ``info.flags``).

For several agents the top level holds worst-case aggregates (any collision,
smallest clearance and ``h``, all goals reached, sums of infeasible steps, ...)
and ``agents`` the per-agent dictionaries; with one agent the top level equals
its dictionary (plus ``agents``).
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from c3bf.sim.result import AgentTrace, SimResult

__all__ = ["compute_metrics", "agent_metrics", "check_expectations"]

#: thresholds of the behaviour checks
REVERSE_SPEED = -0.01  # m/s, min forward speed below this counts as reversing
TURN_LATERAL = 0.10  # m, lateral deviation counted as turning
SLOW_FRACTION = 0.8  # min forward speed below this fraction of cruise counts as slowing
STOP_FRACTION = 0.1  # final speed below this fraction of cruise counts as stopped


def _f(v: Any) -> Any:
    """JSON-safe float (inf/nan -> None)."""
    v = float(v)
    return v if math.isfinite(v) else None


def agent_metrics(tr: AgentTrace, obstacle_centers: np.ndarray, obstacles: list, control_dt: float) -> dict:
    """Metrics of one agent (module docstring)."""
    T = tr.t.shape[0]
    pos = tr.position
    M = obstacle_centers.shape[1]
    clear = tr.clearance
    min_inst = float(clear.min()) if clear.size else math.inf
    hold = tr.hold_clearance
    if hold is not None and hold.shape == clear.shape and np.any(np.isfinite(hold)):
        clear = np.fmin(clear, hold)  # per instant and obstacle: the instant or the hold after it
    min_clear = float(clear.min()) if clear.size else math.inf
    min_h = float(np.nanmin(tr.h)) if tr.h.size else math.inf
    du = tr.u[:-1] - tr.u_ref[:-1]
    dev = float(np.sum(du * du) * control_dt)
    path = float(np.sum(np.linalg.norm(np.diff(pos, axis=0), axis=1))) if T > 1 else 0.0
    filtered = tr.status != "none"
    ft = tr.filter_time_s[filtered][:-1] * 1e6 if np.any(filtered) else np.zeros(0)
    infeas = int(np.sum(np.isin(tr.status[:-1], ("infeasible", "error"))))
    # speed of the reference point: finite differences are robust for every model
    if T > 1:
        vel = np.gradient(pos, tr.t, axis=0)
    else:
        vel = np.zeros_like(pos)
    dvec = tr.direction if tr.direction is not None else np.eye(pos.shape[1])[0]
    fwd = vel @ dvec
    rel0 = pos - pos[0]
    along = rel0 @ dvec
    lateral = np.linalg.norm(rel0 - along[:, None] * dvec[None, :], axis=1)
    speed = np.linalg.norm(vel, axis=1)
    if tr.goal is not None:
        gdist = np.linalg.norm(pos - tr.goal[None, :], axis=1)
        near = np.nonzero(gdist < max(0.5, 0.2 * float(gdist[0])))[0]
        en_route = fwd[: max(int(near[0]), 1)] if near.size else fwd
    else:
        en_route = fwd
    out: dict[str, Any] = {
        "name": tr.name,
        "model": tr.model,
        "barrier": tr.barrier,
        "collided": bool(min_clear < 0.0),
        "min_clearance_m": _f(min_clear),
        "min_clearance_at_instants_m": _f(min_inst),
        "sampled_margin_m": float(tr.sampled_margin),
        "min_h": _f(min_h),
        "control_deviation": dev,
        "path_length_m": path,
        "infeasible_steps": infeas,
        "slack_max": float(tr.slack.max()) if tr.slack.size else 0.0,
        "filter_time_us": {
            "median": _f(np.median(ft)) if ft.size else None,
            "p95": _f(np.percentile(ft, 95)) if ft.size else None,
        },
        "steps": int(T - 1),
        "min_forward_speed_mps": float(fwd.min()),
        "min_forward_speed_en_route_mps": float(en_route.min()),
        "max_forward_speed_mps": float(fwd.max()),
        "final_speed_mps": float(speed[-1]),
        "max_lateral_deviation_m": float(lateral.max()),
        "final_along_track_m": float(along[-1]),
        "cruise_speed_mps": _f(tr.cruise_speed),
        "peak_speed": _f(float(np.max(tr.speed))) if tr.speed is not None and tr.speed.size else None,
        "speed_limit": _f(tr.speed_limit),
        "limits": tr.limits,
    }
    if tr.goal is not None:
        gd = np.linalg.norm(pos - tr.goal[None, :], axis=1)
        hit = np.nonzero(gd <= tr.goal_tolerance)[0]
        out["reached_goal"] = bool(hit.size > 0)
        out["time_to_goal_s"] = float(tr.t[hit[0]]) if hit.size else None
        out["final_goal_distance_m"] = float(gd[-1])
    else:
        out["reached_goal"] = None
        out["time_to_goal_s"] = None
        out["final_goal_distance_m"] = None
    passed, overtook, behind0 = [], [], []
    for k in range(M):
        s = (pos - obstacle_centers[:T, k, :]) @ dvec
        b0 = bool(s[0] < 0.0)
        p = bool(b0 and s[-1] > 0.0)
        behind0.append(b0)
        passed.append(p)
        overtook.append(bool(p and float(np.asarray(obstacles[k].velocity) @ dvec) > 1e-9))
    out["passed_obstacles"] = passed
    out["overtook_obstacles"] = overtook
    out["passed_all"] = bool(all(p for p, b in zip(passed, behind0) if b)) if any(behind0) else None
    cruise = tr.cruise_speed if math.isfinite(tr.cruise_speed) and tr.cruise_speed > 0 else max(speed.max(), 1e-9)
    away = out["reached_goal"] is not True
    out["stopped_short"] = bool(
        speed[-1] < STOP_FRACTION * cruise and away and any(behind0) and not any(passed)
    )
    out["min_clearance_obstacle"] = (
        tr.obstacle_names[int(np.unravel_index(np.argmin(clear), clear.shape)[1])]
        if clear.size and tr.obstacle_names
        else None
    )
    out["started_inside"] = (
        [tr.obstacle_names[k] if k < len(tr.obstacle_names) else f"obstacle{k}" for k in np.flatnonzero(tr.clearance[0] < 0.0)]
        if clear.size else []
    )
    out["enclosed_obstacles"] = _enclosed(tr, obstacles)
    return out


def _enclosed(tr: AgentTrace, obstacles: list) -> list[str]:
    """Names of the scripted obstacles the agent's filter barrier encloses (none without a filter)."""
    if tr.barrier == "none":
        return []
    from c3bf.barriers import make_barrier

    barrier = make_barrier(tr.barrier)
    return [tr.obstacle_names[k] if k < len(tr.obstacle_names) else f"obstacle{k}"
            for k, ob in enumerate(obstacles) if barrier.encloses(ob)]


def compute_metrics(result: SimResult) -> dict:
    """JSON-serialisable metrics of a run: worst case on top, per agent under ``agents``.

    Parameters
    ----------
    result : SimResult

    Returns
    -------
    dict
        See the module docstring for the keys.
    """
    per = [agent_metrics(tr, result.obstacle_centers, result.obstacles, result.control_dt) for tr in result.agents]
    if len(per) == 1:
        top = dict(per[0])
    else:
        ft = np.concatenate(
            [tr.filter_time_s[tr.status != "none"][:-1] * 1e6 for tr in result.agents]
        ) if result.agents else np.zeros(0)
        goals = [m["reached_goal"] for m in per if m["reached_goal"] is not None]
        clears = [m["min_clearance_m"] for m in per if m["min_clearance_m"] is not None]
        hs = [m["min_h"] for m in per if m["min_h"] is not None]
        top = {
            "collided": any(m["collided"] for m in per),
            "min_clearance_m": min(clears) if clears else None,
            "min_clearance_at_instants_m": min((m["min_clearance_at_instants_m"] for m in per
                                                if m["min_clearance_at_instants_m"] is not None), default=None),
            "sampled_margin_m": min(m["sampled_margin_m"] for m in per),
            "min_h": min(hs) if hs else None,
            "reached_goal": all(goals) if goals else None,
            "time_to_goal_s": (
                max(m["time_to_goal_s"] for m in per) if goals and all(goals) else None
            ),
            "path_length_m": sum(m["path_length_m"] for m in per),
            "control_deviation": sum(m["control_deviation"] for m in per),
            "infeasible_steps": sum(m["infeasible_steps"] for m in per),
            "slack_max": max(m["slack_max"] for m in per),
            "filter_time_us": {
                "median": _f(np.median(ft)) if ft.size else None,
                "p95": _f(np.percentile(ft, 95)) if ft.size else None,
            },
            "steps": max(m["steps"] for m in per),
            "min_forward_speed_mps": min(m["min_forward_speed_mps"] for m in per),
            "max_lateral_deviation_m": max(m["max_lateral_deviation_m"] for m in per),
            "stopped_short": any(m["stopped_short"] for m in per),
            "started_inside": [f"{m['name']}: {o}" for m in per for o in m["started_inside"]],
            "enclosed_obstacles": sorted({o for m in per for o in m["enclosed_obstacles"]}),
            "peak_speed": max((m["peak_speed"] for m in per if m["peak_speed"] is not None), default=None),
            "speed_limit": min((m["speed_limit"] for m in per if m["speed_limit"] is not None), default=None),
        }
    top["scenario"] = result.scenario
    top["barrier"] = result.meta.get("barrier", result.agents[0].barrier if result.agents else None)
    top["n_agents"] = len(per)
    top["aborted"] = result.aborted
    top["plant"] = result.meta.get("plant", "ideal")
    # the realism knobs of the run (c3bf.sim.realism; all defaults: an ideal run)
    top["realism"] = result.meta.get("realism")
    if result.meta.get("contacts") is not None:  # a physics plant: engine contacts vs clearance, per robot
        top["contacts"] = result.meta["contacts"]
    top["agents"] = per
    return top


def _num(value, digits: int) -> str:
    """A float with ``digits`` decimals for messages; anything else as ``str``."""
    return f"{value:.{digits}f}" if isinstance(value, float) else str(value)


def check_expectations(metrics: Mapping[str, Any], expect: Mapping[str, bool]) -> dict[str, tuple[bool, str]]:
    """Evaluate an ``[expect]`` table against the metrics of a *filtered* run.

    Returns ``{key: (ok, explanation)}`` for every behavioural key
    (``collides_without_filter`` and ``hocbf_fails`` concern other runs and are
    skipped). ``false`` values ask for the behaviour to be absent.  A collision
    always fails (key ``no_collision``).
    """
    out: dict[str, tuple[bool, str]] = {}
    m = metrics
    agents = m.get("agents", [m])
    out["no_collision"] = (not m["collided"], f"min clearance {_num(m['min_clearance_m'], 4)} m")
    checks = {
        "reverse": lambda a: (a["min_forward_speed_mps"] < REVERSE_SPEED,
                              f"min forward speed {a['min_forward_speed_mps']:.4f} m/s"),
        "stops_short": lambda a: (a["stopped_short"],
                                  f"final speed {a['final_speed_mps']:.4f} m/s, passed {a['passed_obstacles']}"),
        "overtakes": lambda a: (any(a["overtook_obstacles"]), f"overtook {a['overtook_obstacles']}"),
        "turns": lambda a: (a["max_lateral_deviation_m"] > TURN_LATERAL,
                            f"max lateral deviation {a['max_lateral_deviation_m']:.3f} m"),
        "slows": lambda a: (a["min_forward_speed_en_route_mps"] < SLOW_FRACTION * _cruise(a, m),
                            f"min forward speed en route {a['min_forward_speed_en_route_mps']:.3f} m/s"),
        "passes": lambda a: (bool(a["passed_all"]), f"passed {a['passed_obstacles']}"),
        "reaches_goal": lambda a: (bool(a["reached_goal"]),
                                   f"final goal distance {_num(a['final_goal_distance_m'], 3)} m"),
    }
    for key, want in expect.items():
        if key not in checks:
            continue
        results = [checks[key](a) for a in agents]
        if key in ("reaches_goal", "passes") or not want:
            ok = all(r[0] for r in results) if want else not any(r[0] for r in results)
        else:  # behaviour shown by at least the first agent (ego)
            ok = results[0][0]
        out[key] = (bool(ok), "; ".join(r[1] for r in results))
    return out


def _cruise(a: Mapping[str, Any], m: Mapping[str, Any]) -> float:
    c = a.get("cruise_speed_mps")
    return float(c) if c else float(a.get("max_forward_speed_mps", 1.0))
