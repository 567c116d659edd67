"""The ``c3bf ros`` and ``c3bf ros-demo`` sub-commands (parsers and handlers; no ``rclpy`` at import).

::

    c3bf ros --config FILE.toml [--stats FILE.json] [--ros-args ...]
    c3bf ros-demo [--scenario NAME] [--duration S] [--time-scale X] [--kill-odometry-at S]
                  [--plant ideal|mujoco] [--out DIR] [--json]
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from c3bf import _io

__all__ = ["add_ros_parsers", "DEMO_OUTPUTS", "DEMO_KEYS"]

#: files ``c3bf ros-demo --out DIR`` writes directly into DIR (``ros/`` holds the processes' logs)
DEMO_OUTPUTS = ("metrics.json",)
#: the metrics the text output of ``c3bf ros-demo`` shows
DEMO_KEYS = ("goal_reached", "collided", "min_clearance_m", "time_to_goal_s", "latency_p50_ms", "latency_p99_ms",
             "commands_published", "stops", "stop_reasons", "modified_steps", "wall_time_s")


def demo_scenarios(items: Any) -> list[str]:
    """Names of the built-in scenarios ``ros-demo`` can replay (unicycle or bicycle; one robot checked at run)."""
    return [s.name for s in items if s.model in ("unicycle", "bicycle")]


def _positive_float(text: str) -> float:
    from c3bf import _checks as checks

    try:
        return checks.positive(float(text), "value")
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}") from None


def _cmd_ros(args: argparse.Namespace) -> int:
    from c3bf.deploy.ros import main as node_main

    argv = ["--config", args.config]
    if args.stats:
        argv += ["--stats", args.stats]
    if args.ros_args is not None:
        argv += ["--ros-args", *args.ros_args]
    return node_main(argv)


def _cmd_ros_demo(args: argparse.Namespace) -> int:
    from c3bf.deploy.ros_demo import run_ros_demo
    from c3bf.errors import C3BFInputError

    def run(workdir: Any) -> dict:
        try:
            return run_ros_demo(args.scenario, args.duration, time_scale=args.time_scale,
                                kill_odometry_at=args.kill_odometry_at, plant=args.plant, workdir=workdir)
        except ImportError as exc:  # the extra "ros" is missing
            raise C3BFInputError(str(exc)) from None

    if args.out:
        command = ["c3bf", *getattr(args, "argv", [])]
        with _io.RunOutput(Path(args.out), command, DEMO_OUTPUTS) as out:
            metrics = run(Path(args.out) / "ros")
            out.write_json("metrics.json", metrics)
    else:
        metrics = run(None)
    if args.json:
        print(_io.dumps_strict(metrics))
    else:
        print(f"ros-demo {metrics['scenario']} ({metrics['plant']} plant, x{metrics['time_scale']:g} real time)")
        for k in DEMO_KEYS:
            print(f"  {k:<20} {metrics.get(k)}")
    return 0


def add_ros_parsers(sub: Any) -> None:
    """Add ``ros`` and ``ros-demo`` to the ``c3bf`` sub-parsers (choices from the registries)."""
    from c3bf.scenarios.loader import list_scenarios
    from c3bf.sim.plants import available_plants

    s = sub.add_parser("ros", help="run the safety filter as a ROS 2 node (extra c3bf[ros]; docs/deploy.md)")
    s.add_argument("--config", required=True, help="node configuration TOML (robot, filter, topics, safety)")
    s.add_argument("--stats", default=None, help="write latency and stop statistics (JSON) here at shutdown")
    s.add_argument("--ros-args", nargs=argparse.REMAINDER, default=None,
                   help="everything after it goes to ROS (e.g. --ros-args -p filter.gamma:=2.0)")
    s.set_defaults(func=_cmd_ros)

    s = sub.add_parser("ros-demo", help="the ROS 2 node against a simulated TurtleBot, five processes on loopback")
    s.add_argument("--scenario", default="unicycle_crossing",
                   help="a planar unicycle or bicycle scenario: a built-in name "
                   f"with one robot ({', '.join(demo_scenarios(list_scenarios()))}) or a "
                   ".toml file (default unicycle_crossing)")
    s.add_argument("--duration", type=_positive_float, default=None,
                   help="sim time, s (default: the scenario's; the run ends 1 s after the goal)")
    s.add_argument("--time-scale", type=_positive_float, default=1.0,
                   help="sim time per wall time (default 1: real time)")
    s.add_argument("--kill-odometry-at", type=_positive_float, default=None,
                   help="kill the odometry publisher at this sim time, s (the robot must stop)")
    s.add_argument("--plant", choices=available_plants(), default="ideal", help="the simulated robot's plant")
    s.add_argument("--out", default=None, help="write metrics.json (and the processes' logs in ros/) here")
    s.add_argument("--json", action="store_true", help="print the metrics as JSON")
    s.set_defaults(func=_cmd_ros_demo)

