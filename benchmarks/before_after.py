"""Before/after timing: ``python benchmarks/before_after.py --old REV [--quick] [--rounds K] [--cases A,B]``.

Checks ``REV`` out into a temporary ``git worktree`` (removed at the end, also on an error, Ctrl-C,
SIGTERM or SIGHUP; a tree left by a killed run is removed by the next run), then runs the same timing script, ``benchmarks/cases.py`` of THIS tree, once per tree in a
subprocess whose ``PYTHONPATH`` is that tree's ``src``, alternating old/new (old-new, new-old, ...) for
``--rounds`` rounds so both sides see the same machine load.  Prints one side-by-side table: for every
case the median over rounds of each side's median time, ``new/old``, the round-to-round spread, and a
flag ``SLOWER`` where ``new/old > 1 + noise`` (``--noise``, default 0.10).  Exit status 1 when some case
is flagged, 0 otherwise.  ``--json`` prints the comparison rows as JSON instead of the table.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator

HERE = Path(__file__).resolve().parent
CASES = HERE / "cases.py"
NOISE = 0.10


def _git(repo: Path, *args: str) -> str:
    return subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True, text=True).stdout


PREFIX = "c3bf-before-after-"
#: the lock reason of a temporary tree names the process that owns it
_REASON = "c3bf before_after pid "
#: signals that unwind through the clean-up (SIGINT already does, as KeyboardInterrupt)
_SIGNALS = tuple(getattr(signal, name) for name in ("SIGTERM", "SIGHUP") if hasattr(signal, name))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def _remove_tree(repo: Path, tree: Path) -> None:
    """Unregister and delete one temporary tree (``--force`` twice: it is locked)."""
    subprocess.run(["git", "-C", str(repo), "worktree", "remove", "--force", "--force", str(tree)],
                   capture_output=True, text=True)
    shutil.rmtree(tree.parent if tree.parent.name.startswith(PREFIX) else tree, ignore_errors=True)


def remove_stale_trees(repo: Path) -> list[Path]:
    """Remove the temporary trees of earlier runs whose process is gone (killed before its clean-up ran,
    e.g. by SIGKILL), and prune registrations whose directory is gone; returns the trees removed.

    Only trees this script made are touched: registered under a ``c3bf-before-after-*`` directory and
    locked with the reason ``c3bf before_after pid N`` of a process ``N`` that no longer runs (a run in
    progress, this one or another, keeps its tree)."""
    subprocess.run(["git", "-C", str(repo), "worktree", "prune"], capture_output=True, text=True)
    out = subprocess.run(["git", "-C", str(repo), "worktree", "list", "--porcelain"], capture_output=True,
                         text=True).stdout
    removed = []
    for block in out.split("\n\n"):
        lines = block.splitlines()
        path = next((Path(ln[len("worktree "):]) for ln in lines if ln.startswith("worktree ")), None)
        reason = next((ln[len("locked "):] for ln in lines if ln.startswith("locked ")), "")
        if path is None or not path.parent.name.startswith(PREFIX) or not reason.startswith(_REASON):
            continue
        pid = reason[len(_REASON):].strip()
        if pid.isdigit() and not _alive(int(pid)):
            _remove_tree(repo, path)
            removed.append(path)
    return removed


@contextmanager
def temporary_worktree(repo: Path, rev: str) -> Iterator[Path]:
    """A detached checkout of ``rev`` in a new temporary directory; removed (and pruned) on exit.

    The tree is locked with this process's id, so that a later run removes it if this process is killed
    before the ``finally`` below runs (:func:`remove_stale_trees`)."""
    remove_stale_trees(repo)
    tmp = Path(tempfile.mkdtemp(prefix=PREFIX))
    tree = tmp / "old"
    main_thread = threading.current_thread() is threading.main_thread()  # signal handlers: main thread only
    previous = {sig: signal.getsignal(sig) for sig in _SIGNALS} if main_thread else {}

    def on_term(signum: int, frame: Any) -> None:  # make SIGTERM / SIGHUP unwind through the finally below
        raise SystemExit(128 + signum)

    for sig in previous:
        signal.signal(sig, on_term)
    try:
        _git(repo, "worktree", "add", "--detach", "--lock", "--reason", f"{_REASON}{os.getpid()}", str(tree), rev)
        yield tree
    finally:
        try:
            _remove_tree(repo, tree)
            shutil.rmtree(tmp, ignore_errors=True)
            subprocess.run(["git", "-C", str(repo), "worktree", "prune"], capture_output=True, text=True)
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)


def run_tree(tree: Path, quick: bool, cases: list[str] | None) -> dict[str, Any]:
    """Run ``cases.py`` with ``PYTHONPATH=<tree>/src``; its parsed JSON output."""
    cmd = [sys.executable, str(CASES)]
    if quick:
        cmd.append("--quick")
    if cases:
        cmd += ["--cases", ",".join(cases)]
    env = {**os.environ, "PYTHONPATH": str(tree / "src")}
    proc = subprocess.run(cmd, env=env, cwd=str(tree), capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"cases.py failed in {tree} (exit {proc.returncode}):\n{proc.stderr[-2000:]}")
    out = json.loads(proc.stdout)
    where = Path(out["c3bf"]).resolve()
    if not where.is_relative_to((tree / "src").resolve()):
        raise RuntimeError(f"cases.py in {tree} imported c3bf from {where}, not from {tree / 'src'}")
    return out["cases"]


def alternate(run: Callable[[str], dict[str, Any]], rounds: int) -> dict[str, list[dict[str, Any]]]:
    """Call ``run("old")`` and ``run("new")`` ``rounds`` times each, order old-new, new-old, ..."""
    results: dict[str, list[dict[str, Any]]] = {"old": [], "new": []}
    for k in range(rounds):
        for side in (("old", "new") if k % 2 == 0 else ("new", "old")):
            results[side].append(run(side))
    return results


def _median(values: list[float]) -> float:
    s = sorted(values)
    n = len(s)
    return s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2])


def compare(
    old_runs: list[dict[str, Any]], new_runs: list[dict[str, Any]], noise: float = NOISE
) -> list[dict[str, Any]]:
    """One row per case: old/new medians (median over rounds), ``ratio = new/old``, spread, flag.

    ``spread`` is the largest (max - min) / median over rounds of either side (None with one round);
    ``flag`` is ``"SLOWER"`` when ``ratio > 1 + noise``, ``"-"`` when a side has no time (its error is in
    ``note``, once when both sides fail alike), else ``""``.
    """
    names: list[str] = []
    for run in old_runs + new_runs:
        names += [n for n in run if n not in names]
    rows = []
    for name in names:
        side: dict[str, Any] = {}
        notes: dict[str, str] = {}
        spread: float | None = None
        for label, runs in (("old", old_runs), ("new", new_runs)):
            vals = [r[name]["median_us"] for r in runs if "median_us" in r.get(name, {})]
            errs = [r[name]["error"] for r in runs if "error" in r.get(name, {})]
            if vals and not errs:
                med = _median(vals)
                side[label] = med
                if len(vals) > 1 and med > 0:
                    spread = max(spread or 0.0, (max(vals) - min(vals)) / med)
            else:
                side[label] = None
                notes[label] = errs[0] if errs else "not run"
        old, new = side["old"], side["new"]
        ratio = new / old if old and new is not None else None
        flag = "-" if ratio is None else ("SLOWER" if ratio > 1.0 + noise else "")
        rows.append({"case": name, "old_median_us": old, "new_median_us": new, "new_over_old": ratio,
                     "spread": spread, "flag": flag, "note": _note(notes)})
    return rows


def _note(notes: dict[str, str]) -> str:
    if len(notes) == 2 and notes["old"] == notes["new"]:
        return f"both: {notes['old']}"
    return "; ".join(f"{side}: {text}" for side, text in notes.items())


def format_comparison(rows: list[dict[str, Any]], old_label: str = "old", new_label: str = "new",
                      noise: float = NOISE) -> str:
    """The side-by-side table (Markdown-compatible) and a one-line summary."""

    def num(v: float | None, fmt: str) -> str:
        return "-" if v is None else format(v, fmt)

    lines = [f"| case | {old_label} median_us | {new_label} median_us | new/old | spread | flag | note |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['case']} | {num(r['old_median_us'], '.3g')} | {num(r['new_median_us'], '.3g')} | "
                     f"{num(r['new_over_old'], '.2f')} | {num(r['spread'], '.0%')} | {r['flag']} | {r['note']} |")
    slower = [r["case"] for r in rows if r["flag"] == "SLOWER"]
    lines.append("")
    lines.append(f"{len(slower)} case(s) slower than {old_label} by more than {noise:.0%}"
                 + (": " + ", ".join(slower) if slower else ""))
    spread = max((r["spread"] for r in rows if r["spread"] is not None), default=0.0)
    if spread > noise:
        lines.append(f"warning: round-to-round spread up to {spread:.0%}, above the {noise:.0%} noise threshold: "
                     "the machine is too busy for this comparison")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", required=True, help="the commit (or branch, tag) to compare against")
    ap.add_argument("--quick", action="store_true", help="fewer repetitions, smaller batches")
    ap.add_argument("--rounds", type=int, default=None, help="old/new alternations (default 3, quick 2)")
    ap.add_argument("--cases", help="comma-separated case names of benchmarks/cases.py (default: all)")
    ap.add_argument("--noise", type=float, default=NOISE, help="flag new/old above 1 + NOISE (default 0.10)")
    ap.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = ap.parse_args(argv)
    rounds = args.rounds if args.rounds is not None else (2 if args.quick else 3)
    if rounds < 1:
        ap.error(f"--rounds: expected an integer >= 1, got {rounds}")
    cases = [c.strip() for c in args.cases.split(",") if c.strip()] if args.cases else None
    try:
        new_tree = Path(_git(HERE, "rev-parse", "--show-toplevel").strip())
        old_rev = _git(new_tree, "rev-parse", "--short", "--verify", f"{args.old}^{{commit}}").strip()
    except subprocess.CalledProcessError as exc:
        ap.error(f"--old: expected a commit of the repository holding {HERE}, got {args.old!r} ({exc.stderr.strip()})")
    head = _git(new_tree, "rev-parse", "--short", "HEAD").strip()
    with temporary_worktree(new_tree, old_rev) as old_tree:
        print(f"old tree: {old_tree} (temporary)", file=sys.stderr)
        trees = {"old": old_tree, "new": new_tree}
        results = alternate(lambda side: run_tree(trees[side], args.quick, cases), rounds)
    rows = compare(results["old"], results["new"], args.noise)
    if args.json:
        print(json.dumps({"old": old_rev, "old_tree": str(old_tree), "new": f"{head} (working tree)",
                          "new_tree": str(new_tree), "rounds": rounds, "rows": rows},
                         indent=1, allow_nan=False))
    else:
        print(f"old = {old_rev}, new = {new_tree} at {head} (working tree), {rounds} round(s), "
              f"{'quick' if args.quick else 'full'}")
        print(format_comparison(rows, f"old {old_rev}", "new", args.noise))
    return 1 if any(r["flag"] == "SLOWER" for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
