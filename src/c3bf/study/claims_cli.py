"""The ``c3bf claims`` subcommand: parser and command (kept out of :mod:`c3bf.cli` so that one block adds it)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from c3bf import _io
from c3bf.errors import C3BFInputError

__all__ = ["add_parser", "cmd_claims"]


def _count(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return v


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add ``claims`` to the ``c3bf`` subcommands."""
    s = sub.add_parser("claims", help="settle the paper's claims: every experiment, paired statistics, verdicts")
    s.add_argument("--quick", action="store_true", help="the quick scale (minutes on 2 cores) instead of the full study")
    s.add_argument("--out", default="out/claims", help="output directory (default: out/claims)")
    s.add_argument("--executor", choices=("local", "ray"), default="local",
                   help="local: joblib worker processes; ray: Ray tasks (same claims.json for a seed)")
    s.add_argument("--address", default=None, help="Ray cluster address (with --executor ray)")
    s.add_argument("--jobs", type=_count, default=None, help="workers (default: all cores)")
    s.add_argument("--seed", type=_count, default=0)
    s.add_argument("--samples", type=_count, default=None,
                   help="Monte-Carlo encounters per model and barrier (quadrotor a quarter; gain grid half; "
                   "cylinders a fifth) instead of the scale's")
    s.add_argument("--oracle-samples", type=_count, default=None,
                   help="encounters per model given to the avoidability oracle (the first ones of the Monte Carlo; "
                   "0: none) instead of the scale's")
    s.add_argument("--no-plots", action="store_true", help="skip the pictures")
    g = s.add_mutually_exclusive_group()
    g.add_argument("--progress", dest="progress", action="store_true", default=None)
    g.add_argument("--no-progress", dest="progress", action="store_false")
    s.set_defaults(func=cmd_claims)
    return s


def cmd_claims(args: argparse.Namespace) -> int:
    """Run :func:`c3bf.study.claims.run_claims` into a locked ``--out`` (manifest last) and draw the plots."""
    import sys

    from c3bf.study.claims import CLAIMS_OUTPUTS, format_claims, run_claims

    if args.jobs == 0:
        raise C3BFInputError("claims --jobs: expected an integer >= 1, got 0")
    if args.samples == 0:
        raise C3BFInputError("claims --samples: expected an integer >= 1, got 0")
    command = ["c3bf", *getattr(args, "argv", [])]
    progress = sys.stderr.isatty() if args.progress is None else bool(args.progress)
    out = Path(args.out)
    with _io.RunOutput(out, command, CLAIMS_OUTPUTS, scan=True) as run:
        try:
            records = run_claims(quick=args.quick, out_dir=out, executor=args.executor, seed=args.seed,
                                 jobs=args.jobs, address=args.address, progress=progress,
                                 command=" ".join(command), run=run, samples=args.samples,
                                 oracle_samples=args.oracle_samples)
        except ConnectionError as exc:
            raise C3BFInputError(f"--executor ray: cannot connect to a Ray cluster ({exc})") from None
        if not args.no_plots:
            try:
                from c3bf.viz.claims import plot_claims

                rows = json.loads((out / "results.json").read_text())["rows"]
                for p in plot_claims(records, rows, out):
                    run.record(p)
            except ImportError:
                print("(plots skipped: matplotlib is not installed; pip install 'c3bf[viz]')", file=sys.stderr)
    print(format_claims(records))
    return 0
