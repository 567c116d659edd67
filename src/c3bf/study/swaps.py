"""Antipodal swaps from rest, with and without the tie-breaker (issue 9 item 2).

``n`` identical robots at rest on a circle of radius ``R`` each drive to the antipode of their start, every one
running its own filter and seeing the others as constant-velocity discs.  Exactly symmetric: the scene where
barriers deadlock.  For every barrier and ``n`` the study runs the scene with the tie-breaker off and on
(:mod:`c3bf.filter.tie_break`) and reports the robots that reached their goal, whether any pair collided (true
clearance < 0 at a control instant), the smallest clearance and the time the last robot arrived.

Run ``python -m c3bf.study.swaps [--model unicycle|point2d] [--agents 2,4,8] [--barriers ...]``; it prints the
table of docs/validity.md ("Symmetric encounters").
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import warnings
from typing import Any, Sequence

__all__ = ["swap_scene", "run_swap", "run_swaps", "format_table", "SWAP_MODELS", "main"]

#: per model: (circle radius for n <= 4, radius for n > 4 (m), cruise speed (m/s), duration (s),
#: integration step (s), control rate (Hz), filter options)
SWAP_MODELS: dict[str, tuple[float, float, float, float, float, float, dict]] = {
    "unicycle": (1.5, 2.0, 0.2, 40.0, 0.025, 20.0, {"weights": [10.0, 0.1]}),
    "point2d": (3.0, 3.0, 1.0, 18.0, 0.02, 25.0, {}),
}
BARRIERS = ("c3bf", "c3bf-horizon", "hocbf", "ho-sqrt", "ellipse")


def swap_scene(n: int, model: str = "unicycle", barrier: str = "c3bf", tie_break: bool | dict = False) -> dict:
    """The scenario table of an ``n``-robot antipodal swap from rest (a dict for
    :func:`c3bf.scenarios.loader.parse_scenario`)."""
    r_small, r_large, speed, duration, dt, rate, filt = SWAP_MODELS[model]
    radius = r_small if n <= 4 else r_large
    agents = []
    for k in range(n):
        a = 2.0 * math.pi * k / n
        x, y = radius * math.cos(a), radius * math.sin(a)
        state = [x, y, a + math.pi, 0.0, 0.0] if model == "unicycle" else [x, y, 0.0, 0.0]
        agents.append((f"a{k}", state, {"type": "goal", "goal": [-x, -y], "speed": speed}))
    return {
        "name": f"swap{n}_{model}", "description": f"{n} robots at rest swap to the antipodes",
        "duration": duration, "dt": dt, "control_rate": rate,
        "robot": {"name": agents[0][0], "model": model, "state": agents[0][1]}, "reference": agents[0][2],
        "filter": {"barrier": barrier, "gamma": 1.0, "margin": 0.02, "tie_break": tie_break, **filt},
        "agents": [{"name": nm, "state": st, "reference": ref} for nm, st, ref in agents[1:]],
    }


def run_swap(n: int, model: str = "unicycle", barrier: str = "c3bf", tie_break: bool | dict = False) -> dict:
    """One swap: ``{"agents", "reached", "collided", "min_clearance_m", "time_s", "tie_break_steps"}``."""
    import numpy as np

    from c3bf.scenarios.loader import parse_scenario
    from c3bf.sim import simulate
    from c3bf.sim.metrics import compute_metrics

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the ellipse CBF's relative-degree warning: it is in the table
        res = simulate(parse_scenario(swap_scene(n, model, barrier, tie_break)))
    m = compute_metrics(res)
    agents = m.get("agents", [m])
    times = [a.get("time_to_goal_s") for a in agents]
    return {
        "agents": n, "barrier": barrier, "tie_break": bool(tie_break),
        "reached": int(sum(bool(a["reached_goal"]) for a in agents)),
        "collided": bool(m["collided"]), "min_clearance_m": float(m["min_clearance_m"]),
        "time_s": max(times) if all(t is not None for t in times) else None,
        "peak_speed": float(max(a["peak_speed"] or 0.0 for a in agents)),
        "infeasible_steps": int(sum(a["infeasible_steps"] for a in agents)),
        "steps": int(sum(np.size(tr.t) for tr in res.agents)),
    }


def run_swaps(model: str = "unicycle", agents: Sequence[int] = (2, 4, 8),
              barriers: Sequence[str] = BARRIERS) -> list[dict]:
    """Every barrier x agent count, tie-breaker off and on (rows of :func:`run_swap`)."""
    return [run_swap(n, model, b, tb) for b in barriers for n in agents for tb in (False, True)]


def format_table(rows: Sequence[dict]) -> str:
    """The rows as the markdown table of docs/validity.md."""
    out = ["| barrier | agents | tie-break | reached | collision | min clearance (m) | all arrived (s) |",
           "|---|---|---|---|---|---|---|"]
    for r in rows:
        t = "-" if r["time_s"] is None else f"{r['time_s']:.1f}"
        out.append(f"| {r['barrier']} | {r['agents']} | {'on' if r['tie_break'] else 'off'} | "
                   f"{r['reached']}/{r['agents']} | {'yes' if r['collided'] else 'no'} | "
                   f"{r['min_clearance_m']:.3f} | {t} |")
    return "\n".join(out)


def main(argv: Sequence[str] | None = None) -> int:
    """Print the swap table (``python -m c3bf.study.swaps --help``)."""
    from c3bf.barriers import available_barriers

    ap = argparse.ArgumentParser(prog="python -m c3bf.study.swaps", description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", choices=sorted(SWAP_MODELS), default="unicycle")
    ap.add_argument("--agents", default="2,4,8", help="comma-separated robot counts (>= 2)")
    ap.add_argument("--barriers", default=",".join(BARRIERS), help="comma-separated barrier names")
    args = ap.parse_args(argv)
    try:
        counts = [int(a) for a in args.agents.split(",") if a.strip()]
    except ValueError:
        ap.error(f"--agents: expected comma-separated integers >= 2, got {args.agents!r}")
    if not counts or min(counts) < 2:
        ap.error(f"--agents: expected comma-separated integers >= 2, got {args.agents!r}")
    bars = [b.strip() for b in args.barriers.split(",") if b.strip()]
    unknown = [b for b in bars if b not in available_barriers()]
    if unknown or not bars:
        ap.error(f"--barriers: expected names among {', '.join(available_barriers())}, got {args.barriers!r}")
    t0 = time.perf_counter()
    rows = run_swaps(args.model, counts, bars)
    print(format_table(rows))
    print(f"\n({args.model}, {len(rows)} runs, {time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
