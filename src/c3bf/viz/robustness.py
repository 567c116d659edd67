"""Plots of the robustness campaign (:mod:`c3bf.study.robustness`): crash and goal rate against each knob.

matplotlib is imported here only (the core never imports this module).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from c3bf import _io
from c3bf.study.stats import wilson_interval
from c3bf.viz._common import mpl

__all__ = ["plot_robustness"]

_OUTCOMES = (("collided", "crash rate"), ("reached_goal", "goal rate"))


def _rate(rows: Sequence[dict], key: str) -> tuple[float, float, float]:
    k = sum(bool(r[key]) for r in rows)
    p, lo, hi = wilson_interval(k, len(rows))
    return p, p - lo, hi - p


def plot_robustness(rows: Sequence[dict[str, Any]], barriers: Sequence[str], out_dir: Path | str,
                    title: str = "") -> list[Path]:
    """``robustness.png``: per knob, crash rate and goal rate (Wilson 95 % bars) against its value, per barrier.

    The ideal setting (knob ``"none"``) is the first point of every knob's
    curve.  For a margin search (knob ``"margin"``) the curves are per barrier
    and gamma.  Returns the written paths.
    """
    from c3bf.study.robustness import KNOBS

    plt = mpl()
    knobs = [k for k in dict.fromkeys(r["knob"] for r in rows) if k != "none"] or ["none"]
    ideal = [r for r in rows if r["knob"] == "none"]
    fig, axs = plt.subplots(len(knobs), 2, figsize=(10, 2.8 * len(knobs)), squeeze=False)
    for i, knob in enumerate(knobs):
        sel = [r for r in rows if r["knob"] == knob]
        gammas = sorted({float(r["gamma"]) for r in sel})
        for b in barriers:
            for g in gammas:
                pts = [r for r in sel if r["barrier"] == b and float(r["gamma"]) == g]
                if knob in KNOBS:
                    pts = [r for r in ideal if r["barrier"] == b] + pts
                    x0 = KNOBS[knob].grid[0]
                    xs = sorted({float(r["value"]) if r["knob"] == knob else x0 for r in pts})
                    groups = [[r for r in pts if (float(r["value"]) if r["knob"] == knob else x0) == x] for x in xs]
                else:
                    xs = sorted({float(r["value"]) for r in pts})
                    groups = [[r for r in pts if float(r["value"]) == x] for x in xs]
                if not xs:
                    continue
                label = b if len(gammas) == 1 else f"{b}, gamma={g:g}"
                for ax, (key, name) in zip(axs[i], _OUTCOMES):
                    est = np.array([_rate(gp, key) for gp in groups])
                    ax.errorbar(xs, est[:, 0], yerr=[est[:, 1], est[:, 2]], marker="o", ms=3, capsize=2, label=label)
                    ax.set_ylabel(name)
                    ax.set_ylim(-0.03, 1.03)
        label = KNOBS[knob].label if knob in KNOBS else ("safety margin [m]" if knob == "margin" else knob)
        for ax in axs[i]:
            ax.set_xlabel(label)
            ax.grid(alpha=0.3)
    axs[0][0].legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=9)
    return [_io.write_figure(Path(out_dir) / "robustness.png", fig, dpi=100)]
