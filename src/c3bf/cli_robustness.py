"""``c3bf robustness``: the parser and the command (the campaign itself is :mod:`c3bf.study.robustness`)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any, Callable, Sequence

from c3bf import _checks as checks
from c3bf import _io
from c3bf.errors import C3BFInputError

__all__ = ["add_parser", "ROBUSTNESS_OUTPUTS"]

#: files ``c3bf robustness`` writes directly into its folder (checked before any work)
ROBUSTNESS_OUTPUTS = ("runs.csv", "summary.json", "summary.md", "robustness.png")


def _names(text: str | None, what: str, choices: Sequence[str]) -> tuple[str, ...] | None:
    """None, or the comma-separated names of ``text``, each among ``choices`` (the CLI's one parser of lists)."""
    if text is None:
        return None
    from c3bf.cli import _names_arg

    return _names_arg(text, what, choices)


def _floats(text: str, what: str, nonneg: bool = False, positive: bool = False) -> tuple[float, ...]:
    try:
        vals = tuple(float(t) for t in text.split(",") if t.strip())
    except ValueError:
        vals = ()
    if not vals:
        raise C3BFInputError(f"{what}: expected comma-separated numbers, got {text!r}")
    check = checks.positive if positive else checks.non_negative if nonneg else checks.number
    return tuple(check(v, what) for v in vals)


def _run(args: argparse.Namespace, command: Callable[[argparse.Namespace], list[str]]) -> int:
    from c3bf.study.robustness import KNOBS, REALISTIC, _check, knob_settings, run_robustness

    barriers = _names(args.barriers, "--barriers", args.barrier_choices) or ()
    knobs = _names(args.knobs, "--knobs", sorted(KNOBS))
    _check(args.model, args.plant, args.samples, args.jobs, args.executor, barriers)  # before any work
    if args.max_duration is not None:
        checks.positive(args.max_duration, "--max-duration", unit="s")
    restore = None
    if args.restore:
        restore = {"realism": dict(REALISTIC), "margins": list(_floats(args.margins, "--margins", nonneg=True)),
                   "gammas": list(_floats(args.gammas, "--gammas", positive=True))}
    else:
        knob_settings(args.model, knobs, args.quick)
    if args.address is not None and args.executor != "ray":
        raise C3BFInputError(f"--address: expected only with --executor ray, got --executor {args.executor}")
    with _io.RunOutput(Path(args.out), command(args), ROBUSTNESS_OUTPUTS, scan=True) as run:
        try:
            text = run_robustness(model=args.model, plant=args.plant, samples=args.samples, seed=args.seed,
                                  out_dir=Path(args.out), barriers=barriers, knobs=knobs, quick=args.quick,
                                  jobs=args.jobs, executor=args.executor, address=args.address, restore=restore,
                                  plots=not args.no_plots, output=run, max_duration=args.max_duration)
        except ConnectionError as exc:  # ray.init(address=...) without a cluster
            raise C3BFInputError(f"--executor ray: cannot connect to a Ray cluster ({exc})") from None
    print(text)
    return 0


def add_parser(sub: Any, *, models: Sequence[str], barriers: Sequence[str],
               command: Callable[[argparse.Namespace], list[str]]) -> argparse.ArgumentParser:
    """Add ``robustness`` to the ``c3bf`` sub-parsers; choices come from the registries."""
    from c3bf.sim.plants import available_plants
    from c3bf.study.robustness import DEFAULT_BARRIERS, KNOBS

    from c3bf.cli import _int_at_least  # the argparse integer types of the other commands

    count, seed = _int_at_least(1), _int_at_least(0)

    bars = [b for b in barriers if b != "none"]
    s = sub.add_parser("robustness", help="the filters under sensor noise, latency, lag and model mismatch")
    s.add_argument("--model", choices=list(models), default="unicycle", help="default unicycle")
    s.add_argument("--plant", choices=available_plants(), default="ideal", help="default ideal")
    s.add_argument("--samples", type=count, default=20, help="encounters (those of c3bf compare), default 20")
    s.add_argument("--seed", type=seed, default=0)
    s.add_argument("--barriers", default=",".join(DEFAULT_BARRIERS),
                   help=f"comma-separated barriers among {', '.join(bars)} (c3bf is the paired tests' reference)")
    s.add_argument("--knobs", default=None,
                   help=f"comma-separated knobs among {', '.join(KNOBS)} (default: all that apply to the model)")
    s.add_argument("--quick", action="store_true", help="two values per knob (the ideal one and one other)")
    s.add_argument("--restore", action="store_true",
                   help="instead of the knob grid: crash and goal rate against --margins and --gammas at realistic "
                   "noise (1 cm, 2 degrees, one period of latency)")
    s.add_argument("--margins", default="0,0.02,0.05,0.1", help="with --restore: safety margins, m")
    s.add_argument("--gammas", default="1", help="with --restore: class-K gains, 1/s")
    s.add_argument("--jobs", type=count, default=1, help="worker processes (default 1; results do not depend on it)")
    s.add_argument("--executor", choices=("local", "ray"), default="local")
    s.add_argument("--address", default=None, help="Ray cluster address (with --executor ray)")
    s.add_argument("--out", default="out/robustness")
    s.add_argument("--max-duration", type=float, default=None,
                   help="cap on each run's simulated time, s (default: the encounter's horizon)")
    s.add_argument("--no-plots", action="store_true", help="write the CSV and the summary only")
    s.set_defaults(func=lambda args: _run(args, command), barrier_choices=bars)
    return s
