"""The robustness campaign (``c3bf robustness``): the filters under realism knobs, on the comparison's encounters.

For each of ``samples`` seeded encounters of :mod:`c3bf.study.generators`
(the same ones as ``c3bf compare``), each barrier and each setting of the
knob grid, one run of :func:`c3bf.sim.simulate` on the chosen plant with the
knob set (:mod:`c3bf.sim.realism`); every other knob stays ideal.  Unlike
``c3bf compare`` (the lockstep batch simulator on the ideal plant), each run
is the per-robot loop, so it can use a physics plant: control period 0.05 s,
RK4 step 0.025 s on the ideal plant, the sample's horizon.

Outcomes of a run (``runs.csv``), judged up to the first arrival at the goal
(``|p_v - p_g| <= goal_tol``, where ``c3bf compare`` stops a run):
``collided`` (true clearance < 0 at a control instant: a crash),
``reached_goal`` (arrived without a crash before), ``time_to_goal_s``,
``min_clearance_m``, ``aborted`` (a non-finite state, e.g. a diverged engine)
and, on a physics plant, ``contacts`` (engine contact count over the whole
run) and ``first_contact_s`` (a contact without a sampled overlap is a graze
shorter than a control period, or one after the goal).

The noise of a run is seeded by ``(seed, sample)`` only: every barrier and
every value of a knob meets the same random draws, so the outcomes of C3BF
and a baseline on the same sample and setting are paired.  The summary gives
rates with Wilson 95 % intervals (:func:`c3bf.study.stats.wilson_interval`)
and, for each baseline, McNemar's exact test of the crash outcome against
C3BF: with ``b`` the pairs where only C3BF crashed and ``c`` those where only
the baseline did, ``p = 2 min(P[B <= min(b, c)], 1/2)`` for
``B ~ Binomial(b + c, 1/2)`` (:func:`scipy.stats.binomtest`).

Work is cut into chunks of consecutive samples, independent of the number of
jobs; rows are sorted afterwards, so the same seed gives the same
``runs.csv`` with the local executor (a process pool) and with Ray.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from scipy.stats import binomtest

from c3bf import _io
from c3bf._checks import positive
from c3bf.errors import C3BFInputError
from c3bf.scenarios.loader import AgentSpec, FilterSpec, ReferenceSpec, Scenario
from c3bf.study.compare import check_run_options, csv_cell, execute, index_chunks, read_csv_rows, round9
from c3bf.study.generators import MODEL_SPECS, Sample, generate_sample
from c3bf.study.stats import wilson_interval

__all__ = [
    "KNOBS",
    "Knob",
    "ROBUST_COLUMNS",
    "REALISTIC",
    "DEFAULT_BARRIERS",
    "knob_settings",
    "sample_scenario",
    "run_sample",
    "run_chunk",
    "run_rows",
    "mcnemar_exact",
    "summarize_robustness",
    "format_robustness",
    "write_rows",
    "read_rows",
    "run_robustness",
]

#: control period (s) and RK4 steps per period of the campaign's runs (those of c3bf compare)
CONTROL_DT = 0.05
SUBSTEPS = 2
DEFAULT_BARRIERS = ("c3bf", "hocbf", "ho-sqrt", "ellipse")
DEFAULT_CHUNK = 5
#: "realistic" sensing for the margin search: 1 cm position, 2 degrees heading, one period of latency
REALISTIC = {"position_noise": 0.01, "heading_noise": math.radians(2.0), "latency": 1}


@dataclass(frozen=True)
class Knob:
    """One swept knob: the realism keys it sets, its grid (first value = ideal) and the models it applies to."""

    name: str
    label: str
    grid: tuple[float, ...]
    quick: tuple[float, ...]
    models: tuple[str, ...] | None = None
    #: the realism key the value goes to (default: the knob's name) and fixed extra settings
    key: str | None = None
    extra: tuple[tuple[str, Any], ...] = ()

    def realism(self, value: float) -> dict[str, Any]:
        """The ``realism`` dict of one grid value (``{}`` at the ideal value)."""
        if value == self.grid[0]:
            return {}
        return {self.key or self.name: value, **dict(self.extra)}


#: the knob grids (SI units; the first value is the ideal one)
KNOBS: dict[str, Knob] = {k.name: k for k in (
    Knob("position_noise", "position noise sigma [m]", (0.0, 0.01, 0.03, 0.06), (0.0, 0.03)),
    Knob("heading_noise", "heading noise sigma [rad]", (0.0, math.radians(2), math.radians(5), math.radians(10)),
         (0.0, math.radians(5))),
    Knob("velocity_noise", "speed noise sigma [m/s]", (0.0, 0.02, 0.05, 0.1), (0.0, 0.05)),
    Knob("obstacle_position_noise", "obstacle centre noise sigma [m]", (0.0, 0.01, 0.03, 0.06), (0.0, 0.03)),
    Knob("obstacle_velocity_fd", "obstacle centre noise sigma [m], velocity by differences",
         (0.0, 0.002, 0.005, 0.01), (0.0, 0.005), key="obstacle_position_noise",
         extra=(("obstacle_velocity", "difference"),)),
    Knob("latency", "latency [control periods]", (0, 1, 2, 4), (0, 2)),
    Knob("control_rate", "control rate [Hz]", (20.0, 10.0, 5.0), (20.0, 5.0)),
    Knob("actuator_tau", "actuator lag tau [s]", (0.0, 0.05, 0.1, 0.2), (0.0, 0.1)),
    Knob("mass_ratio", "plant mass / model mass", (1.0, 0.7, 1.5), (1.0, 1.5)),
    Knob("l_ratio", "plant offset l / model l", (1.0, 0.5, 1.5), (1.0, 0.5), models=("unicycle", "quadrotor")),
    Knob("wheelbase_ratio", "plant wheelbase / model wheelbase", (1.0, 0.8, 1.25), (1.0, 1.25),
         models=("bicycle", "bicycle-steer")),
)}

#: outcome columns of runs.csv (the sample's features follow)
ROBUST_COLUMNS = (
    "sample", "knob", "value", "barrier", "gamma", "margin_m", "collided", "reached_goal", "time_to_goal_s",
    "min_clearance_m", "aborted", "contacts", "first_contact_s",
)


def knob_settings(model: str, knobs: Sequence[str] | None = None, quick: bool = False) -> list[tuple[str, float, dict]]:
    """The grid: ``(knob, value, realism)`` triples, the shared ideal point ``("none", 0, {})`` first.

    Knobs that do not apply to ``model`` (``l_ratio`` of a bicycle) are left out
    when ``knobs`` is ``None``; asked for explicitly they are an error.
    """
    names = list(KNOBS) if knobs is None else list(knobs)
    out: list[tuple[str, float, dict]] = [("none", 0.0, {})]
    for n in names:
        if n not in KNOBS:
            raise C3BFInputError(f"robustness --knobs: unknown knob {n!r}; expected some of {sorted(KNOBS)}")
        k = KNOBS[n]
        if k.models is not None and model not in k.models:
            if knobs is None:
                continue
            raise C3BFInputError(f"robustness --knobs: {n} applies to {list(k.models)}, not to the {model} model")
        for v in (k.quick if quick else k.grid)[1:]:
            rl = k.realism(v)
            out.append((n, float(v), rl))
    return out


def sample_scenario(sample: Sample, barrier: str = "c3bf", gamma: float = 1.0, margin: float = 0.0) -> Scenario:
    """A comparison encounter as a :class:`Scenario` for :func:`c3bf.sim.simulate` (goal task, circles)."""
    model = sample.model
    agent = AgentSpec(
        name="robot", model=model, params={}, state=tuple(float(v) for v in sample.x0), radius=None,
        reference=ReferenceSpec("goal", goal=tuple(float(v) for v in sample.goal), tolerance=MODEL_SPECS[model].goal_tol),
        filter=FilterSpec(barrier=barrier, gamma=float(gamma), margin=float(margin)),
    )
    duration = max(1, round(sample.horizon_s / CONTROL_DT)) * CONTROL_DT
    return Scenario(
        name=f"{model}-sample{sample.index}", description="robustness encounter", duration=duration,
        dt=CONTROL_DT / SUBSTEPS, control_rate=1.0 / CONTROL_DT, agents=(agent,), obstacles=tuple(sample.obstacles()),
    )


def _noise_seed(seed: int, index: int) -> int:
    """The realism seed of sample ``index``: the same for every barrier and knob value (paired runs)."""
    return int(np.random.SeedSequence(int(seed), spawn_key=(int(index), 7)).generate_state(1)[0])


def run_sample(sample: Sample, barrier: str, plant: str, realism: dict, gamma: float = 1.0,
               margin: float = 0.0, max_duration: float | None = None) -> dict[str, Any]:
    """Outcomes of one run (see the module docstring); ``max_duration`` (s) caps the sample's horizon."""
    from c3bf.sim import simulate

    sc = sample_scenario(sample, barrier, gamma, margin)
    T = sc.duration if max_duration is None else min(sc.duration, max_duration)
    res = simulate(sc, plant=plant, realism=realism, duration=T)
    tr = res.agents[0]
    dist = np.linalg.norm(tr.position - tr.goal, axis=1)
    hit = np.flatnonzero(dist <= tr.goal_tolerance)
    end = int(hit[0]) + 1 if hit.size else len(tr.t)
    clear = tr.clearance[:end]
    cmin = float(np.nanmin(clear)) if clear.size else math.inf
    collided = bool(cmin < 0.0)
    reached = bool(hit.size) and not collided
    contacts = res.meta.get("contacts")
    return {
        "collided": collided,
        "reached_goal": reached,
        "time_to_goal_s": round9(tr.t[hit[0]]) if reached else math.nan,
        "min_clearance_m": round9(cmin),
        "aborted": res.aborted is not None,
        "contacts": int(contacts["robot"]["count"]) if contacts else 0,
        "first_contact_s": round9(contacts["robot"]["first_contact_s"]) if contacts and contacts["robot"]["count"]
        else math.nan,
    }


def run_chunk(model: str, plant: str, barriers: Sequence[str], seed: int, indices: Sequence[int],
              settings: Sequence[tuple[str, float, dict, float, float]],
              max_duration: float | None = None) -> list[dict[str, Any]]:
    """Rows of ``runs.csv`` for samples ``indices``, every setting ``(knob, value, realism, gamma, margin)`` and barrier."""
    warnings.simplefilter("ignore")  # relative-degree warnings of the ellipse barrier (as in c3bf compare)
    rows: list[dict[str, Any]] = []
    for i in indices:
        s = generate_sample(model, seed, int(i))
        feats = s.features()
        nseed = _noise_seed(seed, int(i))
        for knob, value, rl, gamma, margin in settings:
            for b in barriers:
                out = run_sample(s, b, plant, {**rl, "seed": nseed}, gamma, margin, max_duration)
                rows.append({"sample": s.index, "knob": knob, "value": value, "barrier": b, "gamma": gamma,
                             "margin_m": margin, **out, **feats})
    return rows


def _check(model: str, plant: str, samples: int, jobs: int | None, executor: str,
           barriers: Sequence[str]) -> tuple[int, tuple[str, ...]]:
    from c3bf.barriers import available_barriers
    from c3bf.sim.plants import available_plants

    if model not in MODEL_SPECS:
        raise C3BFInputError(f"robustness --model: expected one of {sorted(MODEL_SPECS)}, got {model!r}")
    if plant not in available_plants():
        raise C3BFInputError(f"robustness --plant: expected one of {available_plants()}, got {plant!r}")
    engines = {"mujoco": ("mujoco", "physics", "MuJoCo"), "pybullet": ("pybullet", "pybullet", "PyBullet")}
    if plant in engines:
        import importlib
        import importlib.util

        module, extra, label = engines[plant]
        if importlib.util.find_spec(module) is None:
            raise C3BFInputError(f"robustness --plant {plant}: expected the optional extra '{extra}' "
                                 f"(pip install 'c3bf[{extra}]'); {module} is not installed")
        supported = importlib.import_module(f"c3bf.sim.plants.{plant}").SUPPORTED_MODELS
        if model not in supported:
            raise C3BFInputError(f"robustness --plant {plant}: expected a model with a {label} robot "
                                 f"{sorted(set(supported) & set(MODEL_SPECS))}, got {model!r}")
    jobs = check_run_options("robustness", samples, jobs, executor)
    bars = tuple(barriers)
    known = set(available_barriers())
    if not bars or len(set(bars)) != len(bars) or any(b not in known for b in bars):
        raise C3BFInputError(f"robustness --barriers: expected distinct names among {sorted(known)}, got {list(bars)}")
    return int(jobs), bars


def run_rows(model: str = "unicycle", plant: str = "ideal", barriers: Sequence[str] = DEFAULT_BARRIERS,
             samples: int = 20, seed: int = 0, knobs: Sequence[str] | None = None, quick: bool = False,
             jobs: int | None = 1, executor: str = "local", address: str | None = None,
             restore: dict | None = None, chunk_size: int = DEFAULT_CHUNK,
             max_duration: float | None = None) -> list[dict[str, Any]]:
    """Simulate the grid and return the rows of ``runs.csv`` (sorted by sample, setting, barrier).

    ``restore``: instead of the knob grid, a margin search at fixed realism,
    ``{"realism": {...}, "margins": [...], "gammas": [...]}`` (knob
    ``"margin"``, value = the margin, one setting per gamma and margin),
    after the ideal setting (knob ``"none"``, margin 0, gamma 1) for reference.
    """
    jobs, bars = _check(model, plant, samples, jobs, executor, barriers)
    if max_duration is not None:
        max_duration = positive(max_duration, "robustness max_duration", unit="s")
    if restore is None:
        settings = [(k, v, rl, 1.0, 0.0) for k, v, rl in knob_settings(model, knobs, quick)]
    else:
        rl = dict(restore.get("realism", REALISTIC))
        settings = [("none", 0.0, {}, 1.0, 0.0)] + [("margin", float(m), rl, float(g), float(m))
                                                    for g in restore.get("gammas", (1.0,))
                                                    for m in restore.get("margins", (0.0,))]
    tasks = [(model, plant, bars, int(seed), idx, settings, max_duration)
             for idx in index_chunks(int(samples), int(chunk_size))]
    chunks = execute(run_chunk, tasks, jobs, executor, address)
    order = {(k, v, g, m): n for n, (k, v, _rl, g, m) in enumerate(settings)}
    border = {b: n for n, b in enumerate(bars)}
    rows = [r for ch in chunks for r in ch]
    rows.sort(key=lambda r: (r["sample"], order[(r["knob"], r["value"], r["gamma"], r["margin_m"])],
                             border[r["barrier"]]))
    return rows


# ------------------------------------------------------------------ statistics
def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value of ``b`` vs ``c`` discordant pairs (1 when there are none)."""
    n = int(b) + int(c)
    return 1.0 if n == 0 else float(binomtest(int(b), n, 0.5).pvalue)


def _settings_of(rows: Sequence[dict]) -> list[tuple]:
    seen: list[tuple] = []
    for r in rows:
        key = (r["knob"], r["value"], r["gamma"], r["margin_m"])
        if key not in seen:
            seen.append(key)
    return seen


def summarize_robustness(rows: Sequence[dict[str, Any]], barriers: Sequence[str],
                         reference: str = "c3bf") -> dict[str, Any]:
    """Per setting and barrier: crash and goal rates (Wilson 95 %), median min clearance; McNemar vs ``reference``.

    ``new_crashes``: among the samples a barrier does not crash in the ideal
    setting (knob ``"none"``), those it crashes in this one: what the knob
    itself costs, apart from the encounters that are lost anyway.
    """
    rates: list[dict] = []
    tests: list[dict] = []
    ideal_ok = {b: {r["sample"] for r in rows if r["knob"] == "none" and r["barrier"] == b and not r["collided"]}
                for b in barriers}
    has_ideal = any(r["knob"] == "none" for r in rows)
    for knob, value, gamma, margin in _settings_of(rows):
        sel = [r for r in rows if (r["knob"], r["value"], r["gamma"], r["margin_m"]) == (knob, value, gamma, margin)]
        by_b = {b: {r["sample"]: r for r in sel if r["barrier"] == b} for b in barriers}
        for b in barriers:
            rs = list(by_b[b].values())
            n = len(rs)
            rec: dict[str, Any] = {"knob": knob, "value": value, "gamma": gamma, "margin_m": margin, "barrier": b, "n": n}
            for key in ("collided", "reached_goal"):
                k = sum(bool(r[key]) for r in rs)
                p, lo, hi = wilson_interval(k, n)
                rec[key] = {"k": k, "n": n, "est": p, "lo": lo, "hi": hi}
            if has_ideal:
                base = [r for r in rs if r["sample"] in ideal_ok[b]]
                k = sum(bool(r["collided"]) for r in base)
                p, lo, hi = wilson_interval(k, len(base))
                rec["new_crashes"] = {"k": k, "n": len(base), "est": p, "lo": lo, "hi": hi}
            cl = np.array([float(r["min_clearance_m"]) for r in rs], dtype=float)
            rec["min_clearance_median_m"] = float(np.median(cl)) if cl.size else math.nan
            rec["aborted"] = sum(bool(r["aborted"]) for r in rs)
            rates.append(rec)
        if reference in by_b:
            ref = by_b[reference]
            for b in barriers:
                if b == reference:
                    continue
                common = sorted(set(ref) & set(by_b[b]))
                only_ref = sum(bool(ref[s]["collided"]) and not bool(by_b[b][s]["collided"]) for s in common)
                only_b = sum(bool(by_b[b][s]["collided"]) and not bool(ref[s]["collided"]) for s in common)
                tests.append({"knob": knob, "value": value, "gamma": gamma, "margin_m": margin, "reference": reference,
                              "baseline": b, "pairs": len(common), "only_reference_crashed": only_ref,
                              "only_baseline_crashed": only_b, "p_value": mcnemar_exact(only_ref, only_b)})
    return {"rates": rates, "mcnemar": tests}


def _pct(v: dict) -> str:
    return f"{100 * v['est']:.0f} [{100 * v['lo']:.0f}, {100 * v['hi']:.0f}]"


def format_robustness(summary: dict[str, Any], title: str = "") -> str:
    """The summary as Markdown: one row per setting, crash and goal rate per barrier, McNemar p-values."""
    rates = summary["rates"]
    bars = list(dict.fromkeys(r["barrier"] for r in rates))  # in order of first appearance
    tests = {(t["knob"], t["value"], t["gamma"], t["margin_m"], t["baseline"]): t for t in summary["mcnemar"]}
    new = all("new_crashes" in r for r in rates)
    head = ["knob", "value", "gamma", "margin m", "n"] + [f"{b} crash %" for b in bars] + [f"{b} goal %" for b in bars]
    head += [f"{b} new crashes" for b in bars] if new else []
    head += [f"McNemar p c3bf vs {b}" for b in bars if b != "c3bf"]
    lines = ([title, ""] if title else []) + ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for knob, value, gamma, margin in _settings_of(rates):
        recs = {r["barrier"]: r for r in rates if (r["knob"], r["value"], r["gamma"], r["margin_m"])
                == (knob, value, gamma, margin)}
        cells = [knob, f"{value:g}", f"{gamma:g}", f"{margin:g}", str(recs[bars[0]]["n"])]
        cells += [_pct(recs[b]["collided"]) for b in bars] + [_pct(recs[b]["reached_goal"]) for b in bars]
        if new:
            cells += [f"{recs[b]['new_crashes']['k']}/{recs[b]['new_crashes']['n']}" for b in bars]
        for b in bars:
            if b != "c3bf":
                t = tests.get((knob, value, gamma, margin, b))
                cells.append("n/a" if t is None else f"{t['p_value']:.3g} ({t['only_reference_crashed']}/"
                             f"{t['only_baseline_crashed']})")
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "crash = true clearance < 0 before reaching the goal; rates in % with Wilson 95 % intervals; "
              "new crashes = crashes among the samples the barrier does not crash in the ideal setting; "
              "McNemar: exact two-sided p (pairs where only c3bf / only the baseline crashed)."]
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------- CSV
def write_rows(rows: Sequence[dict[str, Any]], path: Path | str) -> Path:
    """``runs.csv`` (booleans as 0/1, NaN empty), atomically."""
    cols = list(ROBUST_COLUMNS) + ([k for k in rows[0] if k not in ROBUST_COLUMNS] if rows else [])
    return _io.write_csv(path, cols, rows, csv_cell)


def read_rows(path: Path | str) -> list[dict[str, Any]]:
    """Read ``runs.csv`` back (numbers as float, flags as bool, empty cells as NaN)."""
    return read_csv_rows(path, ("knob", "barrier", "approach"), _robust_number)


def _robust_number(key: str, cell: str) -> float | int | bool:
    """A number cell of the robustness ``runs.csv``: flags as bool, counts as int, anything else as float."""
    if key in _FLAG_COLUMNS or key.startswith("start_safe_"):
        return bool(int(float(cell)))
    if key in ("sample", "contacts", "n_obstacles"):
        return int(float(cell))
    return float(cell)


_FLAG_COLUMNS = {"collided", "reached_goal", "aborted", "start_safe_all"}


# ------------------------------------------------------------------- driver
def run_robustness(model: str = "unicycle", plant: str = "ideal", samples: int = 20, seed: int = 0,
                   out_dir: Path | str = "out/robustness", barriers: Sequence[str] = DEFAULT_BARRIERS,
                   knobs: Sequence[str] | None = None, quick: bool = False, jobs: int | None = 1,
                   executor: str = "local", address: str | None = None, restore: dict | None = None,
                   plots: bool = True, output: _io.RunOutput | None = None,
                   max_duration: float | None = None) -> str:
    """Run the campaign and write ``runs.csv``, ``summary.json``, ``summary.md`` and the plots into ``out_dir``.

    Parameters
    ----------
    model : {"unicycle", "bicycle", "point2d"}
    plant : {"ideal", "mujoco", ...}
    samples, seed : int
        Encounters ``0 .. samples-1`` of ``seed`` (those of ``c3bf compare``).
    barriers : sequence of str
        C3BF (``"c3bf"``, the reference of the paired tests) and the baselines.
    knobs : sequence of str, optional
        Names of :data:`KNOBS` (default: every knob that applies to the model).
    quick : bool
        Two values per knob (the ideal one and one other).
    jobs, executor, address
        Worker processes; ``"local"`` (a process pool) or ``"ray"``. Results do not depend on them.
    restore : dict, optional
        A margin search instead of the knob grid (see :func:`run_rows`).
    output : RunOutput, optional
        Record the files in this run folder's manifest (the CLI's).
    max_duration : float, optional
        Cap on each run's simulated time, s (default: the sample's horizon).

    Returns
    -------
    str
        The summary (Markdown) and the files written.
    """
    t0 = time.perf_counter()
    rows = run_rows(model, plant, barriers, samples, seed, knobs, quick, jobs, executor, address, restore,
                    max_duration=max_duration)
    wall = time.perf_counter() - t0
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rec = output.record if output is not None else (lambda p: p)
    files = [str(rec(write_rows(rows, out / "runs.csv")))]
    bars = tuple(barriers)
    summary = summarize_robustness(rows, bars)
    meta = {"model": model, "plant": plant, "samples": int(samples), "seed": int(seed), "barriers": list(bars),
            "knobs": sorted({r["knob"] for r in rows}), "quick": bool(quick), "executor": executor,
            "restore": restore, "max_duration_s": max_duration, "wall_time_s": round(wall, 1)}
    files.append(str(rec(_io.write_json(out / "summary.json", {"meta": meta, **summary}))))
    title = f"## c3bf robustness: model={model}, plant={plant}, {samples} samples, seed={seed}"
    table = format_robustness(summary, title)
    files.append(str(rec(_io.write_text(out / "summary.md", table + f"\nwall time {wall:.0f} s\n"))))
    note = ""
    if plots:
        from c3bf.viz.robustness import plot_robustness  # matplotlib is imported inside, only here

        try:
            files += [str(rec(p)) for p in plot_robustness(rows, bars, out, title.lstrip("# "))]
        except ImportError:
            note = "\n(plots skipped: matplotlib is not installed; pip install 'c3bf[viz]')"
    return table + f"\nwall time {wall:.0f} s\nwritten: " + ", ".join(files) + note
