"""The ``c3bf`` command line: a thin layer over the library.

Sub-commands::

    c3bf list [--json]
    c3bf run SCENARIO|FILE.toml [--barrier B] [--plant ideal|mujoco|pybullet] [--out DIR] [--animate] [--json]
             [--allow-long]
    c3bf paper [--out DIR] [--jobs J] [--no-animate] [--quick] [--progress|--no-progress]
    c3bf validity [--samples N] [--seed S]
    c3bf compare [--model M] [--barriers ...] [--samples N] [--seed S] [--jobs J] [--executor local|ray] [--bare] ...
    c3bf sweep [--model M] [--gammas 0.5,1,2] [--margins 0,0.05] [--samples N] [--bare] ...
    c3bf claims [--quick] [--out DIR] [--executor local|ray] [--jobs J] [--seed S]     (c3bf.study.claims_cli)
    c3bf robustness --model M --plant P --samples N --seed S [--out DIR] [--quick]   (c3bf.cli_robustness)
    c3bf bench [--json] [--quick]
    c3bf ros --config FILE.toml [--ros-args ...]                (c3bf.deploy.ros_cli, extra ros)
    c3bf ros-demo --scenario NAME --duration S [--json]        (c3bf.deploy.ros_cli)
    c3bf crazyflie-demo --fake-link [--json]                   (c3bf.deploy.crazyflie_demo)

Errors in user input (scenario files, names, options, output folders) print
one line ``c3bf: error: ...`` to stderr and exit with status 2, without a
traceback, before any simulation starts.

Outputs (``docs/reliability.md``): every file is written atomically
(:mod:`c3bf._io`), the output folder is locked for the run (a second run into
the same ``--out`` is refused), and ``manifest.json`` is written last with
status ``"complete"``.
"""

from __future__ import annotations

import argparse
import json
import re
import socket
import sys
import warnings
from pathlib import Path
from typing import Any, Callable, Sequence

from c3bf import _checks as checks
from c3bf import _io
from c3bf.errors import C3BFInputError

#: the barrier name that runs the reference controller unfiltered
UNFILTERED = "none"


def barrier_choices() -> list[str]:
    """Every registered barrier (:func:`c3bf.barriers.available_barriers`) and ``"none"``."""
    from c3bf.barriers import available_barriers

    return [*available_barriers(), UNFILTERED]


def study_models() -> list[str]:
    """Registered models the Monte-Carlo study has scene scales for (:data:`c3bf.study.generators.MODEL_SPECS`)."""
    from c3bf.models import available_models
    from c3bf.study.generators import MODEL_SPECS

    return [m for m in available_models() if m in MODEL_SPECS]


def _names_arg(text: str, what: str, choices: Sequence[str]) -> tuple[str, ...]:
    """A comma-separated list of names, each among ``choices``."""
    names = tuple(b.strip() for b in text.split(",") if b.strip())
    if not names:
        raise C3BFInputError(f"{what}: expected comma-separated names among {', '.join(choices)}, got {text!r}")
    for b in names:
        if b not in choices:
            raise C3BFInputError(f"{what}: unknown name {b!r}; expected some of {', '.join(choices)}")
    return names


def _int_at_least(k: int):
    """An argparse ``type`` for integers >= ``k`` (the message of c3bf._checks on bad input)."""

    def parse(text: str) -> int:
        try:
            return checks.integer_at_least(int(text), k, "value")
        except ValueError:  # int() or the check (C3BFInputError is a ValueError)
            raise argparse.ArgumentTypeError(f"expected an integer >= {k}, got {text!r}") from None

    parse.__name__ = f"integer >= {k}"
    return parse


def _progress(args: argparse.Namespace) -> bool:
    """``--progress`` forces the bar, ``--no-progress`` turns it off, otherwise on when stderr is a terminal."""
    if args.progress is not None:
        return bool(args.progress)
    return sys.stderr.isatty()


def _print_records(records: Any, as_json: bool, formatter: Callable[[Any], str]) -> int:
    """Print ``records`` as strict JSON (NaN/inf -> null) or as ``formatter(records)``; exit status 0."""
    print(_io.dumps_strict(records) if as_json else formatter(records))
    return 0


def _cmd_list(args: argparse.Namespace) -> int:
    from c3bf.scenarios import list_scenarios

    items = list_scenarios()
    if args.json:
        print(json.dumps([{"name": s.name, "model": s.model, "description": s.description} for s in items], indent=2))
    else:
        width = max(len(s.name) for s in items)
        for s in items:
            print(f"{s.name:<{width}}  {s.model:<10}  {s.description}")
    return 0


#: files ``c3bf run`` writes into its output folder (checked before the simulation)
RUN_OUTPUTS = ("metrics.json", "trajectory.png", "timeseries.png", "3d.png", "animation.gif", "animation.mp4")


def _command(args: argparse.Namespace) -> list[str]:
    return ["c3bf", *getattr(args, "argv", [])]


def _cmd_run(args: argparse.Namespace) -> int:
    from c3bf.scenarios import load_scenario
    from c3bf.sim import simulate
    from c3bf.sim.metrics import compute_metrics

    scenario = load_scenario(args.scenario, allow_long=args.allow_long)
    # without --out the scenario's free-form name becomes ONE safe component under out/
    out = Path(args.out) if args.out else _io.inside(Path("out"), scenario.name)
    with _io.RunOutput(out, _command(args), RUN_OUTPUTS) as run:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            # progress None: the engine shows a bar for long runs on a terminal
            result = simulate(scenario, barrier=args.barrier, allow_long=args.allow_long, progress=args.progress,
                              plant=args.plant)
        metrics = compute_metrics(result)
        metrics["warnings"] = sorted({str(w.message) for w in caught})
        run.write_json("metrics.json", metrics)
        images: list[str] = []
        if not args.no_plots:
            try:
                from c3bf.viz import plot_run
            except ImportError as exc:  # matplotlib is the optional extra "viz"
                print(f"c3bf: note: pictures skipped ({exc}); install c3bf[viz]", file=sys.stderr)
            else:
                images = [str(run.record(p)) for p in plot_run(result, out, animate=args.animate)]
    if args.json:
        print(_io.dumps_strict(metrics))
    else:
        _print_metrics(scenario.name, args.barrier or "(scenario's)", metrics)
        print(f"wrote {out / 'metrics.json'}" + (f" and {len(images)} picture(s)" if images else ""))
    _print_situation_warnings(metrics)
    return 0


def _print_situation_warnings(metrics: dict) -> None:
    """One stderr line per situation the barrier does not cover (issue 9 item 6) and per filter warning."""
    if metrics.get("started_inside"):
        print(f"c3bf: warning: the robot overlaps {', '.join(metrics['started_inside'])} at t = 0: no barrier "
              "guarantee holds from the start (metrics.json: started_inside)", file=sys.stderr)
    for message in metrics.get("warnings", ()):
        print(f"c3bf: warning: {message}", file=sys.stderr)


def _print_metrics(name: str, barrier: str, metrics: dict) -> None:
    keys = (
        "collided",
        "min_clearance_m",
        "min_h",
        "reached_goal",
        "time_to_goal_s",
        "path_length_m",
        "control_deviation",
        "infeasible_steps",
        "slack_max",
        "steps",
    )
    print(f"scenario {name}, barrier {barrier}")
    for k in keys:
        if k in metrics:
            print(f"  {k:<18} {metrics[k]}")
    if "filter_time_us" in metrics:
        print(f"  {'filter_time_us':<18} {metrics['filter_time_us']}")


def _cmd_paper(args: argparse.Namespace) -> int:
    from c3bf.paper import run_paper
    from c3bf.scenarios.loader import scenario_names

    names = list(_names_arg(args.scenarios, "--scenarios", scenario_names())) if args.scenarios is not None else None
    report = run_paper(
        Path(args.out),
        jobs=args.jobs,
        animate=not args.no_animate,
        quick=args.quick,
        progress=_progress(args),
        scenarios=names,
        command=_command(args),
    )
    print(f"report: {report.with_suffix('.html')} (and {report.name})")
    return 0


def _cmd_validity(args: argparse.Namespace) -> int:
    from c3bf.study.validity import format_validity, validity_table

    return _print_records(validity_table(samples=args.samples, seed=args.seed), args.json, format_validity)


#: ``ray.init`` addresses that need no host (``auto``: a running local cluster; ``local``: start one)
RAY_KEYWORDS = ("auto", "local")


def check_ray_address(address: str | None, executor: str, timeout: float = 3.0) -> None:
    """Refuse a bad ``--address`` in one line before any work.

    Accepted: none, ``auto``, ``local``, ``HOST:PORT`` or ``ray://HOST:PORT``
    (port 1-65535) whose host answers a TCP connection within ``timeout`` s;
    only with ``--executor ray``.
    """
    if address is None:
        return
    if executor != "ray":
        raise C3BFInputError(f"--address: expected only with --executor ray, got --executor {executor}")
    if address in RAY_KEYWORDS:
        return
    m = re.fullmatch(r"(?:ray://)?(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9._-]+):([0-9]{1,5})", address)
    if not m or not 1 <= int(m.group(2)) <= 65535:
        raise C3BFInputError(
            f"--address: expected 'auto', 'local', HOST:PORT or ray://HOST:PORT, got {address!r}"
        )
    host, port = m.group(1).strip("[]"), int(m.group(2))
    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except OSError as exc:
        reason = exc.strerror or str(exc) or type(exc).__name__
        raise C3BFInputError(f"--address {address}: no Ray cluster answers there ({reason})") from None


#: files ``c3bf compare`` / ``c3bf sweep`` write directly into their folder
COMPARE_OUTPUTS = ("runs.csv", "summary.json", "summary.md")
SWEEP_OUTPUTS = ("sweep.csv", "sweep.png", "sweep_meta.txt")


def _cmd_compare(args: argparse.Namespace) -> int:
    from c3bf.study.compare import run_compare

    study = _study_options(args)
    check_ray_address(args.address, args.executor)
    with _io.RunOutput(Path(args.out), _command(args), COMPARE_OUTPUTS, scan=True):
        try:
            summary = run_compare(**study, executor=args.executor, address=args.address)
        except ConnectionError as exc:  # ray.init(address="auto") without a cluster
            raise C3BFInputError(f"--executor ray: cannot connect to a Ray cluster ({exc})") from None
    print(summary)
    return 0


def _study_options(args: argparse.Namespace) -> dict[str, Any]:
    """The keyword options of ``run_compare`` and ``sweep`` from the flags they share
    (:func:`_add_study_args`, ``--out``, ``--progress``); ``--barriers`` checked against the registry."""
    return dict(model=args.model, barriers=_names_arg(args.barriers, "--barriers", barrier_choices()),
                samples=args.samples, seed=args.seed, jobs=args.jobs, out_dir=Path(args.out),
                progress=_progress(args), bare=args.bare)


def _floats_arg(text: str, what: str) -> tuple[float, ...]:
    """Comma-separated finite numbers (at least one)."""
    try:
        values = tuple(checks.number(float(t), what) for t in text.split(",") if t.strip())
    except ValueError:  # float() or the finiteness check
        values = ()
    if not values:
        raise C3BFInputError(f"{what}: expected comma-separated finite numbers, got {text!r}")
    return values


def _cmd_sweep(args: argparse.Namespace) -> int:
    from c3bf.study.sweep import sweep

    study = _study_options(args)
    gammas = _floats_arg(args.gammas, "--gammas")
    margins = _floats_arg(args.margins, "--margins")
    with _io.RunOutput(Path(args.out), _command(args), SWEEP_OUTPUTS, scan=True):
        records = sweep(**study, gammas=gammas, margins=margins)
    print(f"wrote {Path(args.out) / 'sweep.csv'} ({len(records)} grid points) and sweep.png")
    for r in records:
        print(
            f"  {r['barrier']:<8} gamma={r['gamma']:<5g} margin={r['margin_m']:<5g} m  "
            f"collision {r['collision_rate']:.3f} [{r['collision_lo']:.3f}, {r['collision_hi']:.3f}]  "
            f"goal {r['goal_rate']:.3f}"
        )
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from c3bf.bench import format_table, run_benchmarks

    # with --json, NaN/inf become null, named in each record's "nulls"
    return _print_records(run_benchmarks(quick=args.quick), args.json, format_table)


def _add_progress(s: argparse.ArgumentParser) -> None:
    g = s.add_mutually_exclusive_group()
    g.add_argument("--progress", dest="progress", action="store_true", default=None,
                   help="show a progress bar on stderr (default: only when stderr is a terminal)")
    g.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")


def _add_study_args(s: argparse.ArgumentParser, models: Sequence[str], barriers: Sequence[str], *, default_barriers: str,
                    samples_help: str | None, jobs_help: str | None) -> None:
    """The options ``compare`` and ``sweep`` share: model, barriers, samples, seed, jobs, bare."""
    s.add_argument("--model", choices=models, default="unicycle", help="default unicycle")
    s.add_argument("--barriers", default=default_barriers,
                   help=f"comma-separated barrier names among {', '.join(barriers)}")
    s.add_argument("--samples", type=_int_at_least(1), default=200, help=samples_help)
    s.add_argument("--seed", type=_int_at_least(0), default=0)
    s.add_argument("--jobs", type=_int_at_least(1), default=None, help=jobs_help)
    s.add_argument("--bare", action="store_true",
                   help="the paper's filter: no speed/state limits, no sampled-data margin (default: both on)")


def build_parser() -> argparse.ArgumentParser:
    """The ``c3bf`` argument parser; barrier, model and scenario choices come from the registries."""
    from c3bf.scenarios.loader import scenario_names
    from c3bf.sim.plants import available_plants

    barriers = barrier_choices()
    models = study_models()
    count = _int_at_least(1)
    seed = _int_at_least(0)
    p = argparse.ArgumentParser(
        prog="c3bf",
        description="Collision-cone CBF safety filters: run the paper's scenarios, comparisons and checks.",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("list", help="list the built-in scenarios")
    s.add_argument("--json", action="store_true", help="print a JSON list of {name, model, description}")
    s.set_defaults(func=_cmd_list)

    s = sub.add_parser("run", help="run one scenario (built-in name or a TOML file)")
    s.add_argument(
        "scenario",
        help=f"built-in scenario name ({', '.join(scenario_names())}) or path to a .toml file",
    )
    s.add_argument(
        "--barrier",
        choices=barriers,
        default=None,
        help=f"override the scenario's barrier; '{UNFILTERED}' runs the reference controller unfiltered",
    )
    s.add_argument(
        "--plant",
        choices=available_plants(),
        default=None,
        help="what the robot is simulated on: 'ideal' (the model's own dynamics, RK4) or a physics engine "
        "(e.g. 'mujoco', extra c3bf[physics]); default: the scenario's [plant] table, else ideal",
    )
    s.add_argument("--out", default=None, help="output directory (default: out/SCENARIO)")
    s.add_argument("--animate", action="store_true", help="also write an animation (GIF; MP4 if ffmpeg is available)")
    s.add_argument("--json", action="store_true", help="print the metrics object to stdout")
    s.add_argument("--no-plots", action="store_true", help="write metrics.json only")
    s.add_argument("--allow-long", action="store_true",
                   help=f"run scenarios of more than {checks.MAX_STEPS:,} integration steps (duration / dt)")
    _add_progress(s)
    s.set_defaults(func=_cmd_run)

    s = sub.add_parser("paper", help="reproduce the paper: every scenario with C3BF and the baselines, with a report")
    s.add_argument("--out", default="out/paper", help="output directory (default: out/paper)")
    s.add_argument("--jobs", type=count, default=None, help="worker processes (default: all cores)")
    s.add_argument("--no-animate", action="store_true", help="skip the animations")
    s.add_argument("--quick", action="store_true", help="fewer samples in the comparison and validity sections")
    _add_progress(s)
    s.add_argument("--scenarios", default=None, help="comma-separated subset of the built-in scenarios")
    s.set_defaults(func=_cmd_paper)

    s = sub.add_parser("validity", help="check the paper's Table I numerically")
    s.add_argument("--samples", type=count, default=2000, help="sampled states per row (default 2000)")
    s.add_argument("--seed", type=seed, default=0)
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=_cmd_validity)

    s = sub.add_parser("compare", help="Monte-Carlo comparison of barriers on randomised scenarios")
    _add_study_args(s, models, barriers, default_barriers="c3bf,hocbf,ho-sqrt,ellipse", samples_help=None,
                    jobs_help="worker processes (default: all cores)")
    s.add_argument("--executor", choices=("local", "ray"), default="local")
    s.add_argument("--address", default=None, help="Ray cluster address (with --executor ray)")
    s.add_argument("--out", default="out/compare")
    _add_progress(s)
    s.set_defaults(func=_cmd_compare)

    s = sub.add_parser("sweep", help="safety vs conservativeness over a grid of gamma and margin")
    _add_study_args(s, models, barriers, default_barriers="c3bf,hocbf", samples_help="encounters per grid point",
                    jobs_help=None)
    s.add_argument("--gammas", default="0.25,0.5,1,2,4", help="comma-separated class-K gains, 1/s")
    s.add_argument("--margins", default="0,0.05,0.1", help="comma-separated safety margins, m")
    s.add_argument("--out", default="out/sweep")
    _add_progress(s)
    s.set_defaults(func=_cmd_sweep)

    # -- c3bf robustness (issue 11): the parser and the command live in c3bf.cli_robustness
    from c3bf.cli_robustness import add_parser as add_robustness

    add_robustness(sub, models=models, barriers=barriers, command=_command)

    s = sub.add_parser("bench", help="benchmark the filter against cvxpy / OSQP, single and batched")
    s.add_argument("--json", action="store_true", help="print a JSON list of records")
    s.add_argument("--quick", action="store_true", help="fewer repetitions")
    s.set_defaults(func=_cmd_bench)

    # -- crazyflie-demo: parser and dispatch live in c3bf.deploy.crazyflie_demo (imports no cflib) --
    from c3bf.deploy.crazyflie_demo import add_cli_parser as _add_crazyflie_demo

    _add_crazyflie_demo(sub)
    # -- deployment on a robot: ROS 2 (c3bf ros, c3bf ros-demo; c3bf.deploy.ros_cli, extra "ros") --
    from c3bf.deploy.ros_cli import add_ros_parsers

    add_ros_parsers(sub)
    # --- c3bf claims (issue 12): parser and command live in c3bf.study.claims_cli ---
    from c3bf.study.claims_cli import add_parser as _add_claims_parser

    _add_claims_parser(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``c3bf`` console script."""
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    args.argv = argv
    try:
        return int(args.func(args) or 0)
    except C3BFInputError as exc:  # includes ScenarioError and UnsupportedObstacleError
        print(f"c3bf: error: {exc}", file=sys.stderr)
        return 2
    except FileNotFoundError as exc:
        print(f"c3bf: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # e.g. the disk filled up while writing (the destination keeps its old content)
        print(f"c3bf: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("c3bf: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
