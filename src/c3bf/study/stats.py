"""Confidence intervals and the summary table of a comparison.

* Rates ``k / n``: the Wilson score interval

  .. math::

      \\frac{\\hat p + z^2/2n \\pm z\\sqrt{\\hat p(1-\\hat p)/n + z^2/4n^2}}{1 + z^2/n},

  ``z = 1.959964`` (95 %), computed by :func:`scipy.stats.binomtest`
  (``proportion_ci(method="wilson")``); always inside ``[0, 1]`` and sensible at ``k = 0``.
* Means and quantiles: the percentile bootstrap (``B = 2000`` resamples,
  :func:`scipy.stats.bootstrap`) with a fixed seed, so the same data give the same interval.

The summary is data first (a list of dicts, written to ``summary.json``);
:func:`format_summary` renders it as a Markdown table.
"""

from __future__ import annotations

import math
from typing import Any, Iterable, Sequence

import numpy as np
from scipy.stats import binomtest, bootstrap, norm

from c3bf._checks import finite_number, integer_at_least, positive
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

    Parameters
    ----------
    k, n : int
        Successes and trials, ``0 <= k <= n``.
    z : float
        Two-sided normal quantile of the interval (``Z95``: 95 %).

    Returns
    -------
    (p, lo, hi) : tuple of float
        ``(nan, 0, 1)`` for ``n = 0``.
    """
    k = integer_at_least(k, 0, "wilson_interval k")
    n = integer_at_least(n, 0, "wilson_interval n")
    z = positive(z, "wilson_interval z")
    if k > n:
        raise C3BFInputError(f"wilson_interval: expected 0 <= k <= n, got k={k}, n={n}")
    if n == 0:
        return math.nan, 0.0, 1.0
    level = 1.0 - 2.0 * float(norm.sf(z))
    ci = binomtest(k, n).proportion_ci(confidence_level=level, method="wilson")
    return k / n, float(ci.low), float(ci.high)


def bootstrap_interval(
    x: Sequence[float] | np.ndarray,
    stat: str | float = "mean",
    seed: int = 0,
    n_boot: int = 2000,
    level: float = 0.95,
) -> tuple[float, float, float]:
    """Statistic of ``x`` and its percentile-bootstrap interval (:func:`scipy.stats.bootstrap`).

    Parameters
    ----------
    x : array_like
        Values; NaN and infinities are dropped.
    stat : "mean" or float
        The mean, or the quantile of that level in ``(0, 1)``.
    seed : int
        Seed of the resampling (the interval is a deterministic function of ``x`` and ``seed``).
    n_boot : int
        Number of resamples ``B``.
    level : float
        Confidence level in ``(0, 1)``.

    Returns
    -------
    (est, lo, hi) : tuple of float
        ``(nan, nan, nan)`` without finite values; ``(v, v, v)`` for a single value ``v``.
    """
    if stat == "mean":
        q = None
    else:
        q = finite_number(stat, "bootstrap_interval stat", expected="'mean' or a quantile level in (0, 1)")
        if not 0.0 < q < 1.0:
            raise C3BFInputError(f"bootstrap_interval stat: expected 'mean' or a quantile level in (0, 1), got {stat!r}")
    n_boot = integer_at_least(n_boot, 1, "bootstrap_interval n_boot")
    level = finite_number(level, "bootstrap_interval level", expected="a confidence level in (0, 1)")
    if not 0.0 < level < 1.0:
        raise C3BFInputError(f"bootstrap_interval level: expected a confidence level in (0, 1), got {level!r}")
    a = np.asarray(x, dtype=float).reshape(-1)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return math.nan, math.nan, math.nan

    def statistic(sample: np.ndarray, axis: int = -1) -> np.ndarray:
        return np.mean(sample, axis=axis) if q is None else np.quantile(sample, q, axis=axis)

    est = float(statistic(a))
    if a.size == 1 or np.all(a == a[0]):  # every resample equals the data
        return est, est, est
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(0xB007,)))
    res = bootstrap(
        (a,), statistic, n_resamples=n_boot, confidence_level=level, method="percentile", vectorized=True, rng=rng
    )
    return est, float(res.confidence_interval.low), float(res.confidence_interval.high)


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
    splits = list(dict.fromkeys(rec["split"] for rec in summary))  # in order of first appearance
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
