"""Safety against conservativeness over the class-K gain ``gamma`` and the safety margin.

For every pair ``(gamma, margin)`` the same seeded encounters of
:mod:`c3bf.study.generators` are simulated (:func:`c3bf.study.compare.run_rows`)
with each barrier, and summarised as

* safety: collision rate and crash rate (Wilson 95 % intervals);
* conservativeness: goal-reached rate, mean time to goal and mean path-length
  ratio over the runs that reached the goal (seeded bootstrap 95 % intervals).

A larger ``margin`` (m) inflates every obstacle (``r = a + w/2 + margin``); a
smaller ``gamma`` (1/s) makes ``L_f h + L_g h u >= -gamma h`` act earlier.
Note that the encounters themselves use the margin only for the start-safety
flags, so the same scenes are compared across the sweep.
"""

from __future__ import annotations

import csv
import math
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from c3bf import _checks as checks
from c3bf import _io
from c3bf.errors import C3BFInputError
from c3bf.study.compare import effective_margin, finish_figure, run_rows
from c3bf.study.stats import bootstrap_interval, wilson_interval

__all__ = ["sweep", "SWEEP_COLUMNS", "plot_sweep"]

SWEEP_COLUMNS = (
    "barrier",
    "gamma",
    "margin_m",
    "n",
    "collision_rate",
    "collision_lo",
    "collision_hi",
    "crash_rate",
    "crash_lo",
    "crash_hi",
    "n_start_safe",
    "collision_start_safe_rate",
    "collision_start_safe_lo",
    "collision_start_safe_hi",
    "infeasible_run_rate",
    "goal_rate",
    "goal_lo",
    "goal_hi",
    "time_to_goal_s",
    "time_to_goal_lo",
    "time_to_goal_hi",
    "path_length_ratio",
    "path_length_ratio_lo",
    "path_length_ratio_hi",
    "path_length_ratio_median",
    "min_clearance_median_m",
)


def _check_list(values: Sequence[float], what: str, positive: bool) -> list[float]:
    """A non-empty list of finite numbers > 0 (``positive``) or >= 0; bools and strings are refused."""
    if isinstance(values, (str, bytes)) or not hasattr(values, "__iter__"):
        raise checks.fail(f"sweep {what}", "a list of numbers", values)
    check = checks.positive if positive else checks.non_negative
    out = [check(v, f"sweep {what}[{i}]") for i, v in enumerate(values)]
    if not out:
        raise C3BFInputError(f"sweep {what}: expected at least one value, got none")
    return out


def sweep(
    model: str = "unicycle",
    gammas: Sequence[float] = (0.25, 0.5, 1.0, 2.0, 4.0),
    margins: Sequence[float] = (0.0, 0.05, 0.1),
    samples: int = 200,
    seed: int = 0,
    barriers: Sequence[str] = ("c3bf",),
    jobs: int | None = None,
    executor: str = "local",
    address: str | None = None,
    out_dir: Path | str = "out/sweep",
    progress: bool = False,
    sample_options: dict | None = None,
    plot: bool = True,
    bare: bool = False,
) -> list[dict[str, Any]]:
    """Run the grid ``gammas x margins``; write ``sweep.csv`` (and ``sweep.png``); return the records.

    Parameters
    ----------
    model : {"unicycle", "bicycle", "point2d"}
    gammas : sequence of float
        Class-K gains (> 0), 1/s.
    margins : sequence of float
        Safety margins (>= 0), m.
    samples, seed : int
        Encounters per grid point (the same for every point).
    barriers : sequence of str
    jobs, executor, address, progress, sample_options
        As :func:`c3bf.study.compare.run_compare`.
    out_dir : path
    plot : bool
        Draw ``sweep.png`` (skipped with a note in the return value's records if matplotlib is missing).
    bare : bool
        The paper's filter (no limit rows, no sampled-data margin); default: both on, as in
        :func:`c3bf.study.compare.run_compare`.  The grid's margins add to the sampled-data margin.

    Returns
    -------
    list of dict
        One record per (barrier, gamma, margin) with the columns :data:`SWEEP_COLUMNS`.
    """
    gs = _check_list(gammas, "gammas", positive=True)
    ms = _check_list(margins, "margins", positive=False)
    with _io.folder_lock(out_dir, "sweep out_dir") as out:  # one run per folder (issue 10)
        return _sweep(model, gs, ms, samples, seed, barriers, jobs, executor, address, out, progress, sample_options,
                      plot, bare)


def _sweep(model, gs, ms, samples, seed, barriers, jobs, executor, address, out, progress, sample_options,
           plot, bare) -> list[dict[str, Any]]:
    """:func:`sweep` in the locked folder ``out``."""
    records: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    for g in gs:
        for m in ms:
            rows = run_rows(
                model, barriers, samples, seed, jobs, executor, address, progress, g, m, sample_options=sample_options,
                bare=bare,
            )
            for b in barriers:
                sel = [r for r in rows if r["barrier"] == b]
                n = len(sel)
                c, clo, chi = wilson_interval(sum(bool(r["collided"]) for r in sel), n)
                k, klo, khi = wilson_interval(sum(bool(r["crashed"]) for r in sel), n)
                gr, glo, ghi = wilson_interval(sum(bool(r["reached_goal"]) for r in sel), n)
                inf_rate = sum(bool(r["any_infeasible"]) for r in sel) / n
                safe = [r for r in sel if r["start_safe_all"]]
                cs, cslo, cshi = wilson_interval(sum(bool(r["collided"]) for r in safe), len(safe))
                reached = [r for r in sel if r["reached_goal"]]
                t, tlo, thi = bootstrap_interval([r["time_to_goal_s"] for r in reached], "mean", seed)
                p, plo, phi = bootstrap_interval([r["path_length_ratio"] for r in reached], "mean", seed)
                records.append(
                    {
                        "barrier": b,
                        "gamma": g,
                        "margin_m": m,
                        "n": n,
                        "collision_rate": c,
                        "collision_lo": clo,
                        "collision_hi": chi,
                        "crash_rate": k,
                        "crash_lo": klo,
                        "crash_hi": khi,
                        "n_start_safe": len(safe),
                        "collision_start_safe_rate": cs,
                        "collision_start_safe_lo": cslo,
                        "collision_start_safe_hi": cshi,
                        "infeasible_run_rate": inf_rate,
                        "goal_rate": gr,
                        "goal_lo": glo,
                        "goal_hi": ghi,
                        "time_to_goal_s": t,
                        "time_to_goal_lo": tlo,
                        "time_to_goal_hi": thi,
                        "path_length_ratio": p,
                        "path_length_ratio_lo": plo,
                        "path_length_ratio_hi": phi,
                        "path_length_ratio_median": float(np.median([r["path_length_ratio"] for r in reached]))
                        if reached
                        else math.nan,
                        "min_clearance_median_m": float(np.median([r["min_clearance_m"] for r in sel])),
                    }
                )
    with _io.atomic_open(out / "sweep.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(SWEEP_COLUMNS), lineterminator="\n")
        w.writeheader()
        for r in records:
            w.writerow({k: (f"{r[k]:.6g}" if isinstance(r[k], float) else r[k]) for k in SWEEP_COLUMNS})
    wall = time.perf_counter() - t0
    meta = (
        f"model={model} samples={samples} seed={seed} barriers={','.join(barriers)} "
        f"gammas={gs} margins={ms} wall_time_s={wall:.1f} "
        + ("bare (no limits, no sampled-data margin)\n" if bare
           else f"limits on, sampled-data margin {effective_margin(model) * 1e3:.3f} mm added to each margin\n")
    )
    if plot:
        try:
            plot_sweep(records, out / "sweep.png", f"{model}: {samples} samples per point, seed {seed}")
        except ImportError:
            meta += "plot skipped: matplotlib is not installed\n"
    _io.write_text(out / "sweep_meta.txt", meta)
    return records


def plot_sweep(records: Sequence[dict[str, Any]], path: Path | str, title: str = "") -> str:
    """Trade-off figure against ``gamma``, one line per (barrier, margin).

    Panels: collision rate (all samples and start-safe samples, Wilson 95 %), goal-reached
    rate, mean time to goal of the reached runs (bootstrap 95 %), and the trade-off
    collision rate against time to goal.
    """
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, 4, figsize=(19, 4.3))
    barriers = list(dict.fromkeys(r["barrier"] for r in records))
    margins = sorted({r["margin_m"] for r in records})
    gammas = sorted({r["gamma"] for r in records})
    styles = {b: ls for b, ls in zip(barriers, ("-", "--", ":", "-."))}
    colors = {m: c for m, c in zip(margins, ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple"))}

    def err(sel, key, lo, hi):
        return [[r[key] - r[lo] for r in sel], [r[hi] - r[key] for r in sel]]

    for b in barriers:
        for m in margins:
            sel = sorted((r for r in records if r["barrier"] == b and r["margin_m"] == m), key=lambda r: r["gamma"])
            kw = dict(ls=styles[b], color=colors.get(m), marker="o", ms=4, capsize=2)
            lab = f"{b}, margin {m:g} m"
            g = [r["gamma"] for r in sel]
            axs[0].errorbar(g, [r["collision_rate"] for r in sel], yerr=err(sel, "collision_rate", "collision_lo",
                            "collision_hi"), label=lab, **kw)
            axs[0].plot(g, [r["collision_start_safe_rate"] for r in sel], ls=styles[b], color=colors.get(m),
                        marker="x", alpha=0.6)
            axs[1].errorbar(g, [r["goal_rate"] for r in sel], yerr=err(sel, "goal_rate", "goal_lo", "goal_hi"), **kw)
            axs[2].errorbar(g, [r["time_to_goal_s"] for r in sel],
                            yerr=err(sel, "time_to_goal_s", "time_to_goal_lo", "time_to_goal_hi"), **kw)
            axs[3].plot([r["time_to_goal_s"] for r in sel], [r["collision_rate"] for r in sel], ls=styles[b],
                        color=colors.get(m), marker="o", ms=4)
            for r in sel:
                axs[3].annotate(f"{r['gamma']:g}", (r["time_to_goal_s"], r["collision_rate"]), fontsize=7,
                                textcoords="offset points", xytext=(3, 2))
    for ax in axs[:3]:
        ax.set_xscale("log")
        ax.set_xticks(gammas)
        ax.set_xticklabels([f"{g:g}" for g in gammas])
        ax.minorticks_off()
        ax.set_xlabel("gamma [1/s]")
    axs[0].set_ylabel("collision rate (o: all samples, x: start-safe samples)")
    axs[1].set_ylabel("goal-reached rate")
    axs[2].set_ylabel("mean time to goal [s] (reached runs)")
    axs[3].set_xlabel("mean time to goal [s] (reached runs)")
    axs[3].set_ylabel("collision rate (labels: gamma)")
    finish_figure(fig, axs[0], title, path, legend_size=7, title_size=10)
    return str(path)
