"""Confidence intervals and the summary table of a comparison.

* Rates ``k / n``: the Wilson score interval

  .. math::

      \\frac{\\hat p + z^2/2n \\pm z\\sqrt{\\hat p(1-\\hat p)/n + z^2/4n^2}}{1 + z^2/n},

  ``z = 1.959964`` (95 %); always inside ``[0, 1]`` and sensible at ``k = 0``.
* Means and quantiles: the percentile bootstrap (``B = 2000`` resamples) with
  a fixed seed, so the same data give the same interval.

The summary is data first (a list of dicts, written to ``summary.json``);
:func:`format_summary` renders it as a Markdown table.
"""

from __future__ import annotations

import math
from typing import Any, Iterable, Sequence

import numpy as np

from c3bf.errors import C3BFInputError

__all__ = [
    "Z95",
    "wilson_interval",
    "bootstrap_interval",
    "summarize",
    "format_summary",
    "RATE_METRICS",
    "MEAN_METRICS",
    "CLEARANCE_QUANTILES",
]

#: two-sided 95 % normal quantile
Z95 = 1.959963984540054
#: (column of runs.csv, label) of the rate metrics
RATE_METRICS = (
    ("collided", "collision rate"),
    ("crashed", "crash rate (> 1 mm overlap)"),
    ("any_infeasible", "runs with an infeasible step"),
    ("reached_goal", "goal-reached rate"),
)
#: (column, label, restricted to runs that reached the goal)
MEAN_METRICS = (
    ("infeasible_step_frac", "infeasible-step fraction", False),
    ("time_to_goal_s", "time to goal [s] (reached)", True),
    ("path_length_ratio", "path-length ratio (reached)", True),
)
CLEARANCE_QUANTILES = (0.05, 0.25, 0.5)


def wilson_interval(k: int, n: int, z: float = Z95) -> tuple[float, float, float]:
    """Point estimate ``k/n`` and the Wilson score interval (see module docstring).

    Returns ``(nan, 0, 1)`` for ``n = 0``.
    """
    k, n = int(k), int(n)
    if n < 0 or k < 0 or k > n:
        raise C3BFInputError(f"wilson_interval: expected 0 <= k <= n, got k={k}, n={n}")
    if n == 0:
        return math.nan, 0.0, 1.0
    p = k / n
    z2 = z * z
    den = 1.0 + z2 / n
    mid = (p + z2 / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / den
    lo, hi = max(0.0, mid - half), min(1.0, mid + half)
    # guard rounding: the interval contains p
    return p, min(lo, p), max(hi, p)


def bootstrap_interval(
    x: Sequence[float] | np.ndarray,
    stat: str | float = "mean",
    seed: int = 0,
    n_boot: int = 2000,
    level: float = 0.95,
) -> tuple[float, float, float]:
    """Statistic of ``x`` and its percentile-bootstrap interval.

    Parameters
    ----------
    x : array_like
        Finite values (NaN are dropped).
    stat : "mean" or float
        The mean, or the quantile of that level in ``(0, 1)``.
    seed : int
        Seed of the resampling (the interval is a deterministic function of ``x`` and ``seed``).
    """
    a = np.asarray(x, dtype=float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return math.nan, math.nan, math.nan
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(0xB007,)))
    idx = rng.integers(0, a.size, size=(int(n_boot), a.size))
    res = a[idx]
    if stat == "mean":
        est = float(a.mean())
        boots = res.mean(axis=1)
    else:
        q = float(stat)
        if not 0.0 < q < 1.0:
            raise C3BFInputError(f"bootstrap_interval stat: expected 'mean' or a level in (0, 1), got {stat!r}")
        est = float(np.quantile(a, q))
        boots = np.quantile(res, q, axis=1)
    alpha = (1.0 - level) / 2.0
    lo, hi = np.quantile(boots, [alpha, 1.0 - alpha])
    return est, float(min(lo, est)), float(max(hi, est))


def _col(rows: Sequence[dict], key: str) -> np.ndarray:
    return np.array([float(r[key]) for r in rows], dtype=float)


def summarize(
    rows: Sequence[dict[str, Any]],
    barriers: Iterable[str],
    seed: int = 0,
    splits: Sequence[tuple[str, Any]] = (("all", None), ("start safe", True), ("start unsafe", False)),
) -> list[dict[str, Any]]:
    """One record per (split, barrier) with every metric, its estimate and 95 % interval.

    Parameters
    ----------
    rows : list of dict
        Rows of ``runs.csv`` (see :mod:`c3bf.study.compare`).
    barriers : iterable of str
    seed : int
        Seed of the bootstrap.
    splits : sequence of (label, value)
        ``value`` ``None`` keeps every row, otherwise rows with ``start_safe_all == value``.
    """
    out: list[dict[str, Any]] = []
    for label, val in splits:
        for b in barriers:
            sel = [r for r in rows if r["barrier"] == b and (val is None or bool(r["start_safe_all"]) == val)]
            rec: dict[str, Any] = {"split": label, "barrier": b, "n": len(sel)}
            for key, _lab in RATE_METRICS:
                k = int(sum(bool(r[key]) for r in sel))
                p, lo, hi = wilson_interval(k, len(sel))
                rec[key] = {"k": k, "n": len(sel), "est": p, "lo": lo, "hi": hi}
            for key, _lab, reached_only in MEAN_METRICS:
                sub = [r for r in sel if bool(r["reached_goal"])] if reached_only else sel
                est, lo, hi = bootstrap_interval(_col(sub, key) if sub else [], "mean", seed)
                rec[key] = {"n": len(sub), "est": est, "lo": lo, "hi": hi}
            sub = [r for r in sel if bool(r["reached_goal"])]
            est, lo, hi = bootstrap_interval(_col(sub, "path_length_ratio") if sub else [], 0.5, seed)
            rec["path_length_ratio_median"] = {"n": len(sub), "est": est, "lo": lo, "hi": hi}
            est, lo, hi = bootstrap_interval(_col(sel, "max_speed_mps") if sel else [], "mean", seed)
            rec["max_speed_mps"] = {"n": len(sel), "est": est, "lo": lo, "hi": hi}
            cl = _col(sel, "min_clearance_m") if sel else np.array([])
            for q in CLEARANCE_QUANTILES:
                est, lo, hi = bootstrap_interval(cl, q, seed)
                rec[f"min_clearance_q{int(round(q * 100)):02d}"] = {"n": int(cl.size), "est": est, "lo": lo, "hi": hi}
            out.append(rec)
    return out


def _fmt(v: dict, pct: bool, digits: int = 3) -> str:
    if v["est"] is None or not math.isfinite(v["est"]):
        return "n/a"
    if pct:
        return f"{100 * v['est']:.1f} [{100 * v['lo']:.1f}, {100 * v['hi']:.1f}]"
    return f"{v['est']:.{digits}g} [{v['lo']:.{digits}g}, {v['hi']:.{digits}g}]"


def format_summary(summary: Sequence[dict[str, Any]], title: str = "") -> str:
    """The summary as Markdown tables (one per split); rates in %, 95 % intervals in brackets."""
    lines: list[str] = []
    if title:
        lines += [title, ""]
    splits: list[str] = []
    for rec in summary:
        if rec["split"] not in splits:
            splits.append(rec["split"])
    head = (
        ["barrier", "n", "collision %", "crash (>1 mm) %", "runs w/ infeasible step %", "goal reached %"]
        + ["infeasible steps %", "time to goal s", "path-length ratio mean", "path-length ratio median"]
        + ["max speed m/s"]
        + [f"min clearance q{int(round(q * 100)):02d} m" for q in CLEARANCE_QUANTILES]
    )
    for sp in splits:
        recs = [r for r in summary if r["split"] == sp]
        lines.append(f"**{sp}** (n = samples in this split per barrier)")
        lines.append("")
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "---|" * len(head))
        for r in recs:
            cells = [r["barrier"], str(r["n"])]
            cells += [_fmt(r[k], True) for k, _ in RATE_METRICS]
            ifs = dict(r["infeasible_step_frac"])
            cells.append(_fmt(ifs, True))
            cells.append(_fmt(r["time_to_goal_s"], False))
            cells.append(_fmt(r["path_length_ratio"], False))
            cells.append(_fmt(r["path_length_ratio_median"], False))
            cells.append(_fmt(r["max_speed_mps"], False))
            cells += [_fmt(r[f"min_clearance_q{int(round(q * 100)):02d}"], False) for q in CLEARANCE_QUANTILES]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)
