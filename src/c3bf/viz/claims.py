"""Pictures of the claims study (:mod:`c3bf.study.claims`): matplotlib is imported inside the functions only.

* ``claims_forest.png``: every record with a finite estimate, its 95 % interval, coloured by verdict
  (the pairwise McNemar records apart, in ``claims_pairs.png``);
* ``claims_grid_<model>.png``: the fast-oncoming grid, minimum true clearance per (offset, speed)
  for each barrier (primary setting), crashes (< -1 mm) marked with a cross.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from c3bf._io import write_figure
from c3bf.viz._common import mpl

__all__ = ["plot_claims"]

_COLOURS = {"reproduced": "tab:green", "partly": "tab:orange", "refuted": "tab:red", "not-tested": "tab:gray"}


def _forest(records: Sequence[dict[str, Any]], path: Path) -> Path:
    plt = mpl()
    recs = [r for r in records if isinstance(r["value"], (int, float)) and math.isfinite(r["value"])
            and r["ci_low"] is not None and math.isfinite(r["ci_low"])]
    fig, ax = plt.subplots(figsize=(11, 0.26 * len(recs) + 1.2))
    for i, r in enumerate(recs):
        y = len(recs) - 1 - i
        ax.errorbar([r["value"]], [y], xerr=[[r["value"] - r["ci_low"]], [r["ci_high"] - r["value"]]], fmt="o",
                    ms=3, capsize=2, color=_COLOURS[r["verdict"]])
    ax.set_yticks(range(len(recs)))
    ax.set_yticklabels([r["claim"][:95] for r in reversed(recs)], fontsize=6)
    ax.axvline(0.0, color="k", lw=0.7)
    ax.set_xlabel("estimate and 95 % interval (rates and paired rate differences)")
    for v, c in _COLOURS.items():
        ax.plot([], [], "o", color=c, label=v)
    ax.legend(fontsize=7, loc="lower right")
    if not recs:
        ax.set_title("no record with a finite estimate", fontsize=8)
    fig.tight_layout()
    return write_figure(path, fig, dpi=110)


def _grid(rows: dict[str, list[dict]], model: str, key: str, path: Path) -> Path | None:
    plt = mpl()
    sel = {k.split("|")[2]: v for k, v in rows.items() if k.startswith(f"grid|{model}|") and k.endswith(key) and v}
    if not sel:
        return None
    fig, axs = plt.subplots(1, len(sel), figsize=(3.6 * len(sel) + 1.0, 3.4), squeeze=False)
    for ax, (b, rr) in zip(axs[0], sorted(sel.items())):
        offs = sorted({r["offset_m"] for r in rr})
        spds = sorted({r["speed_mps"] for r in rr})
        Z = np.full((len(spds), len(offs)), np.nan)
        for r in rr:
            Z[spds.index(r["speed_mps"]), offs.index(r["offset_m"])] = r["min_clearance_m"]
        ax.imshow(np.clip(Z, -0.05, 0.3), origin="lower", aspect="auto", cmap="RdYlGn", vmin=-0.05, vmax=0.3)
        for r in rr:
            if r["crash"]:
                ax.plot(offs.index(r["offset_m"]), spds.index(r["speed_mps"]), "kx", ms=6)
        ax.set_xticks(range(len(offs)), [f"{o + 0.0:g}" for o in offs], fontsize=7)
        ax.set_yticks(range(len(spds)), [f"{v:g}" for v in spds], fontsize=7)
        ax.set_title(b, fontsize=9)
        ax.set_xlabel("lateral offset [m]")
    axs[0][0].set_ylabel("obstacle speed [m/s]")
    fig.suptitle(f"fast oncoming obstacle, {model}, {key}: colour = min true clearance, red <= 0 m, green >= 0.3 m "
                 "(RdYlGn on [-0.05, 0.3] m); x = crash (> 1 mm)", fontsize=9)
    return write_figure(path, fig, dpi=110)


def plot_claims(records: Sequence[dict[str, Any]], rows: dict[str, list[dict]], out_dir: Path | str,
                primary_key: str = "gamma=1,W=I,limits=on") -> list[Path]:
    """Write the claims pictures into ``out_dir``; return their paths (ImportError without matplotlib)."""
    out = Path(out_dir)
    pairs = [r for r in records if r["claim"].startswith("McNemar:")]
    paths = [_forest([r for r in records if not r["claim"].startswith("McNemar:")], out / "claims_forest.png")]
    if pairs:
        paths.append(_forest(pairs, out / "claims_pairs.png"))
    for model in sorted({k.split("|")[1] for k in rows if k.startswith("grid|")}):
        p = _grid(rows, model, primary_key, out / f"claims_grid_{model}.png")
        if p is not None:
            paths.append(p)
    return paths
