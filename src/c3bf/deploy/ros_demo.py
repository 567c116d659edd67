"""``c3bf ros-demo``: the filter node and a simulated TurtleBot graph, five processes on loopback.

:func:`run_ros_demo` starts, each in its own process (:mod:`c3bf.deploy.ros_sim`), the
simulated robot (the graph's ``/clock``), the odometry relay, the obstacle replay, the planner, and
the filter node (:mod:`c3bf.deploy.ros`, configured from the scenario's robot and ``[filter]``
table), all with ``use_sim_time``, on a ROS domain of their own
(``ROS_DOMAIN_ID`` drawn per run, ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``: nothing leaves the
machine). It waits for the robot to reach its goal (or the duration), optionally kills the odometry
relay on the way, stops the processes and returns the metrics.

Every wait is bounded: the graph must connect within ``startup_timeout`` s (wall), the run must end
within ``duration / time_scale + 60`` s; a process that dies early fails the run with its log.
"""

from __future__ import annotations

import json
import math
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from c3bf import _io
from c3bf.errors import C3BFInputError

__all__ = ["run_ros_demo", "demo_config", "toml_dumps"]


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        if not math.isfinite(v):
            raise C3BFInputError(f"config value: expected a finite number, got {v!r}")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(e) for e in v) + "]"
    raise C3BFInputError(f"config value: expected a number, string or list, got {type(v).__name__}")


def toml_dumps(data: dict[str, dict[str, Any]]) -> str:
    """A node configuration mapping (sections of tables, one nested table level) as TOML text."""
    lines: list[str] = []
    for section, table in data.items():
        lines.append(f"[{section}]")
        nested = {k: v for k, v in table.items() if isinstance(v, dict)}
        for k, v in table.items():
            if not isinstance(v, dict):
                lines.append(f"{k} = {_toml_value(v)}")
        for k, sub in nested.items():
            lines.append(f"[{section}.{k}]")
            lines += [f"{pk} = {_toml_value(pv)}" for pk, pv in sub.items()]
        lines.append("")
    return "\n".join(lines)


def demo_config(scenario: Any):
    """The filter node's :class:`~c3bf.deploy.ros_core.RosConfig` for a loaded scenario's first robot."""
    from c3bf.deploy.ros_core import RosConfig

    agent = scenario.agents[0]
    params = dict(agent.params)
    if agent.radius is not None:
        params["radius"] = agent.radius
    return RosConfig.from_mapping({
        "robot": {"model": agent.model, "params": params},
        "filter": {"barrier": agent.filter.barrier, "gamma": agent.filter.gamma, "margin": agent.filter.margin,
                   **({} if agent.filter.weights is None else {"weights": list(agent.filter.weights)})},
        "control": {"rate": scenario.control_rate},
    }, f"scenario {scenario.name}")


def _tail(path: Path, n: int = 25) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return "(no log)"


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def run_ros_demo(
    scenario: str = "unicycle_crossing",
    duration: float | None = None,
    *,
    time_scale: float = 1.0,
    kill_odometry_at: float | None = None,
    stop_at_goal: bool = True,
    plant: str = "ideal",
    workdir: str | os.PathLike | None = None,
    startup_timeout: float = 45.0,
    domain_id: int | None = None,
) -> dict[str, Any]:
    """Run the loopback graph and return its metrics.

    Parameters
    ----------
    scenario : str
        A planar unicycle or bicycle scenario (built-in name or TOML file).
    duration : float, optional
        Sim time to run, s (default: the scenario's); the run ends 1 s after the goal is reached
        when ``stop_at_goal``.
    time_scale : float
        Sim time per wall time (2: twice as fast as real time).
    kill_odometry_at : float, optional
        Sim time at which the odometry relay is killed (SIGKILL), s.
    plant : str
        Plant of the simulated robot (``"ideal"`` or ``"mujoco"``).
    workdir : path, optional
        Where configs, logs and the processes' JSON go (default: a temporary folder, removed).
    startup_timeout : float
        Wall seconds the graph may take to connect.
    domain_id : int, optional
        ``ROS_DOMAIN_ID`` (default: drawn from 1-100).

    Returns
    -------
    dict
        ``goal_reached``, ``collided``, ``min_clearance_m``, ``time_to_goal_s``, ``latency_p50_ms``,
        ``latency_p99_ms``, ``commands_published``, ``stops`` (stop events), ``stop_reasons``,
        ``statuses``, ``modified_steps``, and with ``kill_odometry_at``: ``odometry_killed_at_s``,
        ``speed_at_kill``, ``stopped_after_kill_s`` (sim time from the kill until the robot stood still
        with zero commands, None if it did not); ``final_speed``.
    """
    from c3bf import _checks as checks
    from c3bf.deploy.ros import require_rclpy
    from c3bf.deploy.ros_sim import check_demo_scenario
    from c3bf.scenarios import load_scenario

    require_rclpy()
    time_scale = checks.positive(time_scale, "ros-demo time_scale")
    sc = load_scenario(scenario)
    if duration is not None:
        duration = checks.positive(duration, "ros-demo --duration", unit="s")
    if kill_odometry_at is not None:
        kill_odometry_at = checks.non_negative(kill_odometry_at, "ros-demo kill_odometry_at", unit="s")
    check_demo_scenario(sc)
    config = demo_config(sc)
    if workdir is None:
        with tempfile.TemporaryDirectory(prefix="c3bf-ros-") as tmp:
            return run_ros_demo(scenario, duration, time_scale=time_scale, kill_odometry_at=kill_odometry_at,
                                stop_at_goal=stop_at_goal, plant=plant, workdir=tmp,
                                startup_timeout=startup_timeout, domain_id=domain_id)
    work = Path(workdir)
    work.mkdir(parents=True, exist_ok=True)
    cfg_path = _io.write_text(work / "filter.toml", toml_dumps(config.to_mapping()))
    domain = domain_id if domain_id is not None else random.SystemRandom().randint(1, 100)
    env = dict(os.environ)
    src = str(Path(__file__).resolve().parents[2])  # the folder holding the c3bf package
    env["PYTHONPATH"] = os.pathsep.join([src, *filter(None, [env.get("PYTHONPATH")])])
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_LOG_DIR=str(work / "ros_log"), RCUTILS_COLORIZED_OUTPUT="0", PYTHONUNBUFFERED="1")
    env.pop("ROS_LOCALHOST_ONLY", None)  # superseded by the discovery range (and warned about) in kilted
    sim = [sys.executable, "-m", "c3bf.deploy.ros_sim"]
    common = ["--scenario", str(sc.source or scenario)]
    t_run = duration if duration is not None else sc.duration
    procs: dict[str, subprocess.Popen] = {}
    logs: dict[str, Any] = {}

    def start(name: str, cmd: list[str]) -> None:
        logs[name] = open(work / f"{name}.log", "wb")
        procs[name] = subprocess.Popen(cmd, env=env, stdout=logs[name], stderr=subprocess.STDOUT,
                                       stdin=subprocess.DEVNULL, start_new_session=True)

    started = work / "started.json"
    plant_json = work / "plant.json"
    filter_json = work / "filter.json"
    kill_wall = None
    wall0 = time.monotonic()
    try:
        start("filter", [sys.executable, "-m", "c3bf.deploy.ros", "--config", str(cfg_path), "--stats",
                         str(filter_json), "--ros-args", "-p", "use_sim_time:=true"])
        ready = {name: work / f"ready-{name}.json" for name in ("relay", "obstacles", "reference")}
        for name, path in ready.items():
            start(name, [*sim, name, *common, "--ready", str(path)])
        plant_cmd = [*sim, "plant", *common, "--plant", plant, "--duration", repr(t_run), "--time-scale",
                     repr(time_scale), "--out", str(plant_json), "--started", str(started),
                     "--startup-timeout", repr(startup_timeout), "--wait-for", *map(str, ready.values())]
        if stop_at_goal:
            plant_cmd.append("--stop-at-goal")
        start("plant", plant_cmd)

        def check_alive() -> None:
            for name, p in procs.items():
                if name == "relay" and kill_wall is not None:
                    continue
                if p.poll() is not None and not (name == "plant" and p.returncode == 0):
                    raise RuntimeError(f"ros-demo: process {name} exited with {p.returncode}; its log:\n"
                                       f"{_tail(work / f'{name}.log')}")

        deadline = time.monotonic() + startup_timeout + 15.0
        while not started.exists():
            check_alive()
            if time.monotonic() > deadline:
                raise RuntimeError(f"ros-demo: the graph did not start within {startup_timeout} s; plant log:\n"
                                   f"{_tail(work / 'plant.log')}")
            time.sleep(0.05)
        start_wall = json.loads(started.read_text())["wall"]
        end_deadline = time.monotonic() + t_run / time_scale + 60.0
        while procs["plant"].poll() is None:
            check_alive()
            if kill_odometry_at is not None and kill_wall is None and \
                    time.time() >= start_wall + kill_odometry_at / time_scale:
                procs["relay"].kill()
                kill_wall = time.time()
            if time.monotonic() > end_deadline:
                raise RuntimeError("ros-demo: the simulated robot did not finish in time")
            time.sleep(0.01)
        check_alive()
    finally:
        for name, p in procs.items():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for name, p in procs.items():
            try:
                p.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5.0)
        for f in logs.values():
            f.close()
    rec = _read_json(plant_json)
    stats = _read_json(filter_json)
    if rec is None or stats is None:
        raise RuntimeError(f"ros-demo: missing results (plant {rec is not None}, filter {stats is not None});"
                           f" filter log:\n{_tail(work / 'filter.log')}")
    lat = stats["latency"]
    out: dict[str, Any] = {
        "scenario": sc.name,
        "plant": plant,
        "goal_reached": rec["goal_reached"],
        "collided": rec["collided"],
        "min_clearance_m": rec["min_clearance_m"],
        "time_to_goal_s": rec["time_to_goal_s"],
        "sim_time_s": rec["sim_time_s"],
        "wall_time_s": time.monotonic() - wall0,
        "time_scale": time_scale,
        "latency_p50_ms": lat["p50_ms"],
        "latency_p99_ms": lat["p99_ms"],
        "latency_max_ms": lat["max_ms"],
        "commands_published": stats["commands_published"],
        "commands_received": rec["commands_received"],
        "stops": stats["stop_events"],
        "stop_steps": stats["stop_steps"],
        "stop_reasons": stats["stop_reasons"],
        "statuses": stats["statuses"],
        "modified_steps": stats["modified_steps"],
        "min_h": stats["min_h"],
        "final_speed": abs(rec["final_state"][3]),
        "ros_domain_id": domain,
    }
    if kill_wall is not None:
        samples = rec["samples"]
        after = [s for s in samples if s[0] >= kill_wall]
        t_kill = after[0][1] if after else rec["sim_time_s"]
        stopped_at = None
        for i, s in enumerate(after):
            if all(abs(q[2]) < 1e-3 and q[3] == 0.0 and q[4] == 0.0 for q in after[i:]):
                stopped_at = s[1]
                break
        out.update(odometry_killed_at_s=t_kill, speed_at_kill=abs(after[0][2]) if after else None,
                   stopped_after_kill_s=None if stopped_at is None else stopped_at - t_kill)
    return out
