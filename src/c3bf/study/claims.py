"""The claims study (``c3bf claims``): every claim of the paper and of the project, with its statistic and verdict.

One command runs the experiments of issue 12 (:mod:`c3bf.study.claims_tasks`) and
writes ``claims.json``: a list of records with exactly the keys :data:`RECORD_KEYS`.

Settings
--------
Primary setting of every simulated experiment: ``W = I``, ``gamma = 1``, margin 0,
the model's speed and state limits on (the real-robot setting, as ``SafetyFilter``'s
default).  Secondary rows: limits off (the paper's bare QP), the scenarios' weights
``diag(10, 0.1)`` and ``gamma = 2``.  Baseline gains: HOCBF ``k1`` (its second gain
is the QP's ``gamma``) and HO-sqrt ``k`` on grids; the defaults ``k1 = 1``,
``k = 1 m/s`` are the project's choice (the paper gives none).

Statistics
----------
* Rates: Wilson 95 % intervals (:func:`c3bf.study.stats.wilson_interval`).
* Paired comparisons of barriers ``A`` and ``B`` on the same encounters: the rate
  difference ``p_A - p_B`` with Newcombe's hybrid-score 95 % interval for paired
  proportions (:func:`newcombe_paired`), and McNemar's exact test: with ``n_10`` encounters where
  only ``A`` has the event and ``n_01`` where only ``B`` has it, the two-sided
  ``p = binomtest(n_10, n_10 + n_01, 1/2)`` (:func:`mcnemar`).
* Start-safe splits use EACH barrier's own safe set (``h_b(x_0) >= 0`` with its options).

Verdict rule (:func:`verdict`)
------------------------------
Each claim is cast as an effect in a stated direction with a null value and a
smallest effect of interest ``delta`` (5 percentage points for rates):

* ``reproduced``: the 95 % interval excludes the null in the claimed direction;
* ``refuted``: the interval excludes any effect of ``delta`` or more in the claimed
  direction (this includes a significant effect the other way);
* ``partly``: the primary setting and the secondary settings disagree (one
  reproduced where another is refuted, or reproduced only in some settings);
* ``not-tested``: not run (a missing optional part), or an interval too wide to decide.

"No crash" claims (a guarantee: starting in the barrier's safe set, every QP
feasible) use :func:`safety_verdict`: ``reproduced`` with no crash and a Wilson
upper bound below ``delta``; ``refuted`` with a crash in a run whose every QP was
feasible; ``partly`` when the only crashes follow an infeasible step.

Reproducibility: every task is a pure function of its arguments (seeded encounters),
results are gathered in task order, so ``--executor local`` (joblib) and ``ray`` give
the same ``claims.json`` for a seed.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
from scipy.stats import binomtest

from c3bf import _io
from c3bf._checks import integer_at_least
from c3bf.errors import C3BFInputError
from c3bf.study import claims_tasks as T
from c3bf.study.claims_tasks import Setting
from c3bf.study.compare import progress_callback
from c3bf.study.stats import wilson_interval

__all__ = [
    "RECORD_KEYS",
    "VERDICTS",
    "Scale",
    "QUICK",
    "FULL",
    "TINY",
    "scaled",
    "mcnemar",
    "newcombe_paired",
    "paired",
    "verdict",
    "safety_verdict",
    "run_claims",
    "build_records",
    "format_claims",
    "CLAIMS_OUTPUTS",
]

RECORD_KEYS = ("claim", "command", "n", "statistic", "value", "ci_low", "ci_high", "p_value", "verdict", "note")
VERDICTS = ("reproduced", "partly", "refuted", "not-tested")
#: smallest effect of interest of a rate (verdict rule)
DELTA = 0.05
#: files ``c3bf claims`` writes directly in its folder
CLAIMS_OUTPUTS = ("claims.json", "claims.md", "timing.json", "results.json")
PRIMARY = Setting()
BARE = Setting(limits=False)
PLANAR = ("unicycle", "bicycle", "point2d")
MC_MODELS = PLANAR + ("quadrotor",)
MC_BARRIERS = ("c3bf", "hocbf", "ho-sqrt", "c3bf-horizon")
CYL_BARRIERS = ("c3bf-projection", "hocbf", "ho-sqrt", "c3bf")
SWAP_BARRIERS = ("c3bf", "hocbf", "ho-sqrt", "c3bf-horizon")
GRID_BARRIERS = ("c3bf", "hocbf", "ho-sqrt", "c3bf-horizon")
GRID_SPEEDS = {"unicycle": (0.5, 1.0, 1.5), "point2d": (2.0, 3.0, 4.0), "quadrotor": (0.5, 1.0, 1.5)}
SCENARIO_WEIGHTS = (10.0, 0.1)  # unicycle_fast_oncoming's [filter] weights
ORACLE_MODELS = ("unicycle", "point2d")
#: relative CPU cost of one Monte-Carlo run per model (measured; orders the tasks only)
MC_COST = {"unicycle": 1.0, "bicycle": 1.0, "point2d": 1.0, "quadrotor": 6.0}


@dataclass(frozen=True)
class Scale:
    """How much of every experiment to run."""

    name: str
    mc_samples: dict = field(default_factory=dict)
    chunk: int = 20
    mc_batch: int = 1000
    mc_secondary: tuple = (BARE,)
    #: encounters per model in every secondary setting (the first ones of the primary's; default all)
    mc_secondary_samples: dict = field(default_factory=dict)
    gain_models: tuple = ("unicycle",)
    gain_samples: int = 40
    hocbf_k1: tuple = (0.25, 1.0, 4.0)
    hocbf_gamma: tuple = (1.0, 2.0)
    hosqrt_k: tuple = (0.25, 0.5, 1.0)
    grid_offsets: int = 7
    grid_models: tuple = ("unicycle", "point2d", "quadrotor")
    cylinders: int = 12
    swaps: tuple = (2, 4, 8, 16)
    validity_samples: int = 300
    #: search a constructed state on {L_g h = 0} for every Table I row
    degenerate: bool = True
    oracle_samples: int = 40
    oracle_models: tuple = ("unicycle", "point2d")


QUICK = Scale("quick", {"unicycle": 40, "bicycle": 40, "point2d": 60, "quadrotor": 16}, hocbf_gamma=(1.0,),
              hosqrt_k=(0.25, 1.0), gain_samples=30, grid_offsets=5, cylinders=8)
#: the full study: 10,000 encounters per model and barrier in the primary setting (every model), the same
#: 10,000 in both secondary settings for the planar models and the first 2,500 for the quadrotor (its numpy
#: simulation is the cost), gain grids on the first 1,000 planar encounters, the oracle on the first 1,000 of
#: every model (docs/claims.md: "How long it takes")
FULL = Scale(
    "full", {m: 10_000 for m in MC_MODELS}, chunk=100, mc_secondary=(BARE, Setting(gamma=2.0)),
    mc_secondary_samples={"quadrotor": 2500},
    gain_models=PLANAR, gain_samples=1000, hocbf_k1=(0.25, 0.5, 1.0, 2.0, 4.0), hocbf_gamma=(0.5, 1.0, 2.0),
    hosqrt_k=(0.25, 0.5, 0.75, 1.0), grid_offsets=19, cylinders=400, validity_samples=2000, oracle_samples=1000,
    oracle_models=MC_MODELS,
)
#: a few encounters of everything (tests: executors agree)
TINY = Scale("tiny", {"unicycle": 4, "bicycle": 2, "point2d": 4, "quadrotor": 2}, chunk=2, gain_samples=2,
             hocbf_k1=(1.0, 4.0), hocbf_gamma=(1.0,), hosqrt_k=(0.5, 1.0), grid_offsets=2,
             grid_models=("point2d",), cylinders=2, swaps=(2,), validity_samples=20, oracle_samples=0)


def scaled(base: Scale, samples: int) -> Scale:
    """``base`` with ``samples`` Monte-Carlo encounters per planar model and barrier (quadrotor a quarter),
    half as many per gain setting, a fifth as many cylinders (at least 4), the oracle on up to ``samples``."""
    samples = integer_at_least(samples, 1, "claims --samples")
    mc = {m: samples for m in PLANAR}
    mc["quadrotor"] = max(samples // 4, 1)
    return replace(base, name=f"{base.name}, {samples} samples", mc_samples=mc, gain_samples=max(samples // 2, 1),
                   cylinders=max(samples // 5, 4), oracle_samples=min(samples, max(base.oracle_samples, samples)))


# ----------------------------------------------------------------------------- statistics
def mcnemar(a: Sequence[bool], b: Sequence[bool]) -> tuple[int, int, float]:
    """McNemar's exact test of paired binary outcomes: ``(n_10, n_01, p)``.

    ``n_10``: pairs with ``a`` true and ``b`` false; ``n_01`` the reverse; ``p`` the
    two-sided exact binomial p-value of ``n_10`` out of ``n_10 + n_01`` under ``1/2``
    (1.0 without discordant pairs).
    """
    x, y = np.asarray(a, dtype=bool), np.asarray(b, dtype=bool)
    if x.shape != y.shape:
        raise C3BFInputError(f"mcnemar: expected paired outcomes of one length, got {x.shape} and {y.shape}")
    n10, n01 = int(np.sum(x & ~y)), int(np.sum(~x & y))
    p = float(binomtest(n10, n10 + n01, 0.5).pvalue) if n10 + n01 else 1.0
    return n10, n01, p


def newcombe_paired(n11: int, n10: int, n01: int, n00: int) -> tuple[float, float, float]:
    """Difference of paired proportions ``p_A - p_B = (n_10 - n_01) / n`` and its 95 % interval.

    Newcombe's hybrid score interval for paired data (method 10 of Newcombe 1998): with the
    Wilson intervals ``(l_1, u_1)`` of ``p_A = (n_11 + n_10)/n`` and ``(l_2, u_2)`` of
    ``p_B = (n_11 + n_01)/n`` and the continuity-corrected correlation ``phi`` of the 2 x 2 table,

    .. math::

        L = D - \\sqrt{(p_A - l_1)^2 - 2\\phi (p_A - l_1)(u_2 - p_B) + (u_2 - p_B)^2},\\quad
        U = D + \\sqrt{(u_1 - p_A)^2 - 2\\phi (u_1 - p_A)(p_B - l_2) + (p_B - l_2)^2}.

    ``phi = (n_11 n_00 - n_10 n_01 - n/2)_+ / sqrt(...)`` when ``n_11 n_00 > n_10 n_01``, else without
    the ``n/2``; 0 when a margin is empty.  Unlike a bootstrap it is not degenerate with few
    discordant pairs (0 of 2 gives about [-0.66, 0.66]).
    """
    n = n11 + n10 + n01 + n00
    if n == 0:
        return math.nan, math.nan, math.nan
    pa, la, ua = wilson_interval(n11 + n10, n)
    pb, lb, ub = wilson_interval(n11 + n01, n)
    d = pa - pb
    den = math.sqrt(float(n11 + n10) * (n01 + n00) * (n11 + n01) * (n10 + n00))
    num = float(n11) * n00 - float(n10) * n01
    if den == 0.0:
        phi = 0.0
    else:
        phi = (max(num - n / 2.0, 0.0) if num > 0 else num) / den
    dl = math.sqrt(max((pa - la) ** 2 - 2 * phi * (pa - la) * (ub - pb) + (ub - pb) ** 2, 0.0))
    du = math.sqrt(max((ua - pa) ** 2 - 2 * phi * (ua - pa) * (pb - lb) + (pb - lb) ** 2, 0.0))
    return d, max(d - dl, -1.0), min(d + du, 1.0)


def paired(a: Sequence[bool], b: Sequence[bool], seed: int = 0) -> dict[str, Any]:
    """Rate difference ``p_a - p_b`` on paired outcomes, Newcombe's interval and McNemar's exact p.

    ``seed`` is unused (kept for a bootstrap alternative); the result is a function of the counts.
    """
    x, y = np.asarray(a, dtype=bool), np.asarray(b, dtype=bool)
    n10, n01, p = mcnemar(x, y)
    if x.size == 0:
        return {"n": 0, "value": math.nan, "lo": math.nan, "hi": math.nan, "p": math.nan, "n10": 0, "n01": 0,
                "ka": 0, "kb": 0}
    n11 = int(np.sum(x & y))
    est, lo, hi = newcombe_paired(n11, n10, n01, int(x.size) - n11 - n10 - n01)
    return {"n": int(x.size), "value": est, "lo": lo, "hi": hi, "p": p, "n10": n10, "n01": n01,
            "ka": int(x.sum()), "kb": int(y.sum())}


def _single(direction: int, lo: float, hi: float, null: float, delta: float) -> str:
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return "not-tested"
    if direction > 0:
        return "reproduced" if lo > null else ("refuted" if hi < null + delta else "not-tested")
    if direction < 0:
        return "reproduced" if hi < null else ("refuted" if lo > null - delta else "not-tested")
    # direction 0: the claim is that there is NO effect of delta or more (in either direction)
    if lo > -delta and hi < delta:
        return "reproduced"
    return "refuted" if (lo > null or hi < null) and (lo >= delta or hi <= -delta) else "not-tested"


def verdict(direction: int, lo: float, hi: float, null: float = 0.0, delta: float = DELTA,
            secondary: Sequence[tuple[float, float]] = ()) -> str:
    """The verdict rule of the module docstring for the primary interval and the secondary ones.

    ``direction`` +1: the claim is ``value > null``; -1: ``value < null``; 0: ``|value| < delta``.
    """
    first = _single(direction, lo, hi, null, delta)
    others = [_single(direction, a, b, null, delta) for a, b in secondary]
    if not others:
        return first
    if first == "reproduced" and "refuted" in others or first != "reproduced" and "reproduced" in others:
        return "partly"
    return first


def safety_verdict(k_feasible: int, k_all: int, n: int, delta: float = DELTA) -> str:
    """Verdict of a "never crashes" claim: crashes in runs with every QP feasible ``k_feasible``, all ``k_all``."""
    if n == 0:
        return "not-tested"
    if k_feasible > 0:
        return "refuted"
    if k_all > 0:
        return "partly"
    return "reproduced" if wilson_interval(0, n)[2] < delta else "not-tested"


def _rec(claim: str, command: str, n: int, statistic: str, value: float, lo: float, hi: float,
         p: float | None, verdict_: str, note: str) -> dict[str, Any]:
    assert verdict_ in VERDICTS

    def num(x: float | None) -> float | None:  # undefined statistics are null (no "nulls" key: exact keys)
        return None if x is None or not math.isfinite(x) else float(x)

    return dict(zip(RECORD_KEYS, (claim, command, int(n), statistic, num(value), num(lo), num(hi), num(p), verdict_,
                                  note)))


def _crash_rec(claim: str, command: str, runs: list[dict], statistic: str,
               note: str | Callable[[int, int], str]) -> dict[str, Any]:
    """The record of a "never crashes" claim on ``runs``: the crash rate ``k / n`` (Wilson 95 %) and
    :func:`safety_verdict` of the crashes ``k`` and those with every QP feasible ``k_f``.

    ``note`` is the record's note, or ``note(k, k_f)`` makes it.
    """
    kf = sum(1 for r in runs if r["crash"] and not r["any_infeasible"])
    ka = sum(_col(runs, "crash"))
    p_, lo, hi = wilson_interval(ka, len(runs))
    return _rec(claim, command, len(runs), statistic, p_, lo, hi, None, safety_verdict(kf, ka, len(runs)),
                note if isinstance(note, str) else note(ka, kf))


def _pct(x: float) -> str:
    return "n/a" if not math.isfinite(x) else f"{100 * x:.1f} %"


# ----------------------------------------------------------------------------- tasks
def _grid_settings(model: str) -> list[Setting]:
    """Primary first, then the secondary settings of the fast-oncoming grid (limits off, gamma 2, weights)."""
    out = [PRIMARY, BARE, Setting(gamma=2.0)]
    if model != "quadrotor":  # four rotor thrusts: no steering-favouring weights to speak of
        out += [Setting(weights=SCENARIO_WEIGHTS), Setting(2.0, SCENARIO_WEIGHTS)]
    return out


def _tasks(scale: Scale, seed: int) -> list[tuple[str, str, tuple]]:
    """``(key, function name, args)`` of every simulation task, in a fixed order."""
    out: list[tuple[str, str, tuple]] = []

    def chunks(n: int) -> list[tuple[int, ...]]:
        return [tuple(range(a, min(a + scale.chunk, n))) for a in range(0, n, scale.chunk)]

    # Monte Carlo and gain grids: one task per model and block of encounters runs EVERY barrier and
    # setting on that block (the encounters are drawn once; each run is one big batch)
    heavy: list[tuple[float, int, tuple[str, str, tuple]]] = []
    for m in MC_MODELS:
        n = scale.mc_samples.get(m, 0)
        n_sec = min(scale.mc_secondary_samples.get(m, n), n)
        mc_runs = [(f"mc|{m}|{b}|{PRIMARY.key}", b, PRIMARY) for b in MC_BARRIERS]
        sec_runs = [(f"mc|{m}|{b}|{st.key}", b, st) for st in scale.mc_secondary for b in MC_BARRIERS]
        gain_runs: list[tuple[str, str, Setting]] = []
        gs = scale.gain_samples if m in scale.gain_models else 0
        if gs:
            for k1 in scale.hocbf_k1:
                for g in scale.hocbf_gamma:
                    st = Setting(gamma=g, barrier_params=(("k1", k1),))
                    gain_runs.append((f"gain|{m}|hocbf|{st.key}", "hocbf", st))
            for k in scale.hosqrt_k:
                st = Setting(barrier_params=(("k", k),))
                gain_runs.append((f"gain|{m}|ho-sqrt|{st.key}", "ho-sqrt", st))
        cuts = sorted({0, n, n_sec, gs} | set(range(0, max(n, gs), scale.mc_batch)))
        for a, b in zip(cuts[:-1], cuts[1:]):
            runs = (mc_runs if a < n else []) + (sec_runs if a < n_sec else []) + (gain_runs if a < gs else [])
            if runs and b > a:
                weight = (b - a) * len(runs) * MC_COST.get(m, 1.0)
                heavy.append((weight, len(heavy), (f"mc|{m}", "mc_runs_task", (m, tuple(runs), seed, tuple(range(a, b))))))
    # the largest tasks first (a better packing on few workers); the results do not depend on the order
    out += [t for _w, _i, t in sorted(heavy, key=lambda h: (-h[0], h[1]))]
    if scale.validity_samples:
        from c3bf.study.validity import ROWS as VROWS

        out.append(("validity|table", "validity_task", (scale.validity_samples, seed)))
        out.append(("validity|own", "validity_own_task", (scale.validity_samples, seed)))
        for i in range(sum(1 for spec in VROWS if not spec.extra) if scale.degenerate else 0):
            out.append(("validity|degenerate", "degenerate_task", (seed, i)))
    offsets = tuple(float(v) for v in np.round(np.linspace(-0.45, 0.45, scale.grid_offsets), 6))
    for m in scale.grid_models:
        for st in _grid_settings(m):
            for b in GRID_BARRIERS:
                out.append((f"grid|{m}|{b}|{st.key}", "grid_task", (m, b, st, offsets, GRID_SPEEDS[m])))
    for b in CYL_BARRIERS:
        for c in chunks(scale.cylinders):
            out.append((f"cyl|{b}|{PRIMARY.key}", "cylinder_task", (b, PRIMARY, seed, c)))
    for nag in scale.swaps:
        for b in SWAP_BARRIERS:
            out.append((f"swap|{nag}|{b}|{PRIMARY.key}", "swap_task", (nag, b, PRIMARY, seed)))
    for m in scale.oracle_models:
        for c in chunks(min(scale.oracle_samples, scale.mc_samples.get(m, 0))):
            out.append((f"oracle|{m}", "oracle_task", (m, seed, c, True)))
    return out


def _call(fn: str, args: tuple) -> dict[str, Any]:
    """Run one task; an ImportError (a missing optional part) is returned, not raised."""
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        rows = getattr(T, fn)(*args)
        err = None
    except ImportError as exc:
        rows, err = [], f"{type(exc).__name__}: {exc}"
    return {"rows": rows, "error": err, "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0}


def _execute(tasks: list[tuple[str, str, tuple]], executor: str, jobs: int, address: str | None,
             progress: Callable[[int], None]) -> list[dict[str, Any]]:
    if executor == "ray":
        try:
            import ray
        except ImportError:
            raise C3BFInputError("claims --executor ray: expected the optional dependency ray "
                                 "(pip install 'c3bf[ray]'); it is not installed") from None
        started = not ray.is_initialized()
        if started:
            kw: dict[str, Any] = {"ignore_reinit_error": True, "log_to_driver": False}
            kw.update({"address": address} if address else {"num_cpus": jobs})
            ray.init(**kw)
        try:
            remote = ray.remote(_call)
            refs = [remote.remote(fn, args) for _k, fn, args in tasks]
            out = []
            for ref in refs:  # in task order
                out.append(ray.get(ref))
                progress(1)
            return out
        finally:
            if started:
                ray.shutdown()
    if jobs <= 1:
        out = []
        for _k, fn, args in tasks:
            out.append(_call(fn, args))
            progress(1)
        return out
    try:
        from joblib import Parallel, delayed
    except ImportError:
        raise C3BFInputError("claims --jobs > 1: expected the optional dependency joblib "
                             "(pip install 'c3bf[study]'), or --jobs 1") from None
    out = []
    for res in Parallel(n_jobs=jobs, return_as="generator")(delayed(_call)(fn, args) for _k, fn, args in tasks):
        out.append(res)
        progress(1)
    return out


# ----------------------------------------------------------------------------- records
def _gather(tasks, results) -> tuple[dict[str, list[dict]], dict[str, str], dict[str, float]]:
    rows: dict[str, list[dict]] = {}
    errors: dict[str, str] = {}
    cpu: dict[str, float] = {}
    for (key, _fn, _a), res in zip(tasks, results):
        got = res["rows"]
        for k, rr in (got.items() if isinstance(got, dict) else ((key, got),)):  # a task may fill several keys
            rows.setdefault(k, []).extend(rr)
        if res["error"]:
            errors[key] = res["error"]
        exp = key.split("|")[0]
        cpu[exp] = cpu.get(exp, 0.0) + res["cpu_s"]
    return rows, errors, cpu


def _col(rows: list[dict], key: str) -> list[bool]:
    return [bool(r[key]) for r in rows]


def _paired_rec(claim, cmd, a_rows, b_rows, key, direction, statistic, seed, note, secondary=(), delta=DELTA):
    pr = paired(_col(a_rows, key), _col(b_rows, key), seed)
    sec = [(s["lo"], s["hi"]) for s in secondary]
    v = verdict(direction, pr["lo"], pr["hi"], 0.0, delta, sec)
    full = (f"{pr['ka']}/{pr['n']} vs {pr['kb']}/{pr['n']}; discordant {pr['n10']} vs {pr['n01']}. " + note).strip()
    return _rec(claim, cmd, pr["n"], statistic, pr["value"], pr["lo"], pr["hi"], pr["p"], v, full), pr


def _pair_records(where: str, cmd: str, barriers: Sequence[str], runs: Callable[..., list[dict]],
                  secondary: Sequence[str], seed: int) -> list[dict]:
    """One McNemar record per pair of ``barriers`` on the same encounters (crashes, > 1 mm).

    The claim of pair ``(A, B)`` (in the order of ``barriers``, C3BF first): "A crashes less often
    than B"; the statistic ``p_A - p_B`` with Newcombe's interval, ``p_value`` McNemar's exact
    two-sided p on the discordant pairs.  ``runs(b)`` gives barrier ``b``'s rows of the primary
    setting sorted by encounter, ``runs(b, key)`` those of the secondary setting ``key`` (their
    intervals decide "partly").  The note adds the paired goal-reached counts.
    """
    out = []
    for i, a in enumerate(barriers):
        for b in barriers[i + 1:]:
            ra, rb = runs(a), runs(b)
            if not ra or len(ra) != len(rb):
                continue
            sec = [paired(_col(runs(a, k), "crash"), _col(runs(b, k), "crash"), seed) for k in secondary
                   if runs(a, k) and len(runs(a, k)) == len(runs(b, k))]
            g = paired(_col(ra, "reached_goal"), _col(rb, "reached_goal"), seed)
            note = (f"goals {g['ka']} vs {g['kb']} (discordant {g['n10']} vs {g['n01']}, McNemar p={g['p']:.3g})"
                    + ("; secondary crash differences: " + "; ".join(
                        f"{k}: {s['ka']} vs {s['kb']}, p={s['p']:.3g}" for k, s in zip(secondary, sec)) if sec else ""))
            rec, _ = _paired_rec(f"McNemar: {a} crashes less often than {b} ({where}, same encounters)", cmd, ra, rb,
                                 "crash", -1, f"paired crash-rate difference {a} - {b} (> 1 mm); p: McNemar's exact "
                                 "test on the discordant pairs", seed, note, sec)
            out.append(rec)
    return out


def _validity_records(rows: dict[str, list[dict]], cmd: str, scale: Scale) -> list[dict]:
    """Table I records from the validity tasks: on D, on the barrier's own safe set, and the constructed
    state on ``{L_g h = 0}`` of every row (:func:`c3bf.study.validity.degenerate_states`)."""
    table = [r for r in rows.get("validity|table", []) if not r["extra"]]
    if scale.validity_samples == 0 or not table:
        return [_rec("Table I (every row)", cmd, 0, "fraction of sampled states violating the CBF condition",
                     math.nan, math.nan, math.nan, None, "not-tested", "not run at this scale")]
    own_rows = rows.get("validity|own", [])
    degs = {d["row"]: d for d in rows.get("validity|degenerate", [])}
    out = []
    for i, r in enumerate(table):
        own = own_rows[i] if i < len(own_rows) else None
        n = int(r["n"])
        k = int(round(r["fail_unbounded"] * n))
        p, lo, hi = wilson_interval(k, n)
        agrees = r["agrees"]
        deg = degs.get(f"{r['barrier']} / {r['model']} / {r['obstacle']}")
        if deg is None:
            dnote = "constructed state on {L_g h = 0}: not searched at this scale"
        elif deg["found"]:
            dnote = (f"constructed state on {{L_g h = 0}} (|L_g h| rel. {deg['residual']:.1g}, h = {deg['h']:.3g}): "
                     f"min Lf h + gamma h = {deg['value']:.3g} over {deg['starts']} searches")
            if deg["value"] < -1e-9 and r["paper"].startswith("Not a valid"):
                agrees = "yes"
            elif deg["value"] < -1e-9 and r["paper"].startswith("Valid"):
                agrees = "no"
        else:
            dnote = ("{L_g h = 0} " + (deg["reason"] if deg["empty"] else
                                      f"not reached by {deg['starts']} searches (no state constructed)"))
        v = {"yes": "reproduced", "partly": "partly", "no": "refuted"}.get(agrees, "not-tested")
        old = r["degenerate_counterexample"]
        note = (f"on D: {k}/{n} states fail with u free, fail fraction with the input box {r['fail_bounded']:.3f}; "
                + (f"on its own safe set (h >= 0): {own['fail_unbounded']:.3f} free, {own['fail_bounded']:.3f} boxed "
                   f"(n={own['n']}); " if own else "") + dnote
                + (f"; hand-built degenerate state: Lf h + gamma h = {old['Lf_h + gamma h']:.3g}" if old else "")
                + (f"; {r['note']}" if r["note"] else ""))
        out.append(_rec(f"Table I: {r['barrier']} / {r['model']} / {r['obstacle']} obstacle is '{r['paper']}'",
                        cmd, n, "fraction of sampled states in D with sup_u (Lf h + Lg h u + gamma h) < 0 (u free)",
                        p, lo, hi, None, v, note))
    return out


def build_records(rows: dict[str, list[dict]], errors: dict[str, str], scale: Scale, seed: int,
                  command: str) -> list[dict[str, Any]]:
    """The claim records from the gathered task rows (module docstring: statistics and verdict rule)."""
    cmd = command
    recs: list[dict[str, Any]] = []
    P, B = PRIMARY.key, BARE.key

    def mc(m: str, b: str, st: str = P) -> list[dict]:
        return sorted(rows.get(f"mc|{m}|{b}|{st}", []), key=lambda r: r["sample"])

    # (4) Table I ------------------------------------------------------------
    recs += _validity_records(rows, cmd, scale)

    # (1) fast oncoming obstacle -------------------------------------------
    for m in scale.grid_models:
        def grid(b: str, st: Setting) -> list[dict]:
            return rows.get(f"grid|{m}|{b}|{st.key}", [])

        sec_settings = _grid_settings(m)[1:]
        secondary, parts = [], []
        for st in sec_settings:
            s = paired(_col(grid("hocbf", st), "crash"), _col(grid("c3bf", st), "crash"), seed)
            secondary.append(s)
            parts.append(f"{st.key}: HOCBF {s['ka']} vs C3BF {s['kb']} crashes")
        h, c = grid("hocbf", PRIMARY), grid("c3bf", PRIMARY)
        inf_h = sum(_col(h, "any_infeasible"))
        num = sum(_col(h, "numerical")) + sum(_col(h, "overlap")) - sum(_col(h, "crash"))
        rec, _ = _paired_rec(
            f"HOCBF fails against a fast oncoming obstacle where C3BF does not ({m})", cmd, h, c, "crash", +1,
            "paired crash-rate difference HOCBF - C3BF over the offset x obstacle-speed grid (W = I, gamma = 1, "
            "limits on)", seed,
            f"speeds {GRID_SPEEDS[m]} m/s, {scale.grid_offsets} offsets in +-0.45 m. HOCBF: {inf_h} runs with an "
            f"infeasible step, {num} shallow overlaps (< 1 mm, not crashes). Secondary: " + "; ".join(parts),
            secondary)
        recs.append(rec)
        recs += _pair_records(f"{m}, fast-oncoming grid", cmd, GRID_BARRIERS,
                              lambda b, k=P, m=m: rows.get(f"grid|{m}|{b}|{k}", []), [st.key for st in sec_settings],
                              seed)
        hz = grid("c3bf-horizon", PRIMARY)
        if hz:
            rec, _ = _paired_rec(f"c3bf-horizon vs c3bf on the fast oncoming grid ({m}): no more crashes", cmd, hz,
                                 c, "crash", 0, "paired crash-rate difference c3bf-horizon - c3bf (primary)", seed,
                                 f"ho-sqrt crashes {sum(_col(grid('ho-sqrt', PRIMARY), 'crash'))}/{len(c)}.")
            recs.append(rec)

    # (3) long obstacles: quadrotor and cylinders ---------------------------
    cyl = {b: sorted(rows.get(f"cyl|{b}|{P}", []), key=lambda r: r["sample"]) for b in CYL_BARRIERS}
    proj = cyl["c3bf-projection"]
    if proj:
        recs += _pair_records("quadrotor, long cylinders", cmd, CYL_BARRIERS,
                              lambda b, k=P: cyl[b] if k == P else [], [], seed)
        rec, _ = _paired_rec(
            "HOCBF cannot avoid long obstacles (quadrotor, cylinders)", cmd, cyl["hocbf"], proj, "crash", +1,
            "paired crash-rate difference projected HOCBF - c3bf-projection over random cylinders (length 0.5-3 m, "
            "vertical / across / random axis, offset, static or moving)", seed,
            f"HO-sqrt crashes {sum(_col(cyl['ho-sqrt'], 'crash'))}, sphere-enclosed c3bf "
            f"{sum(_col(cyl['c3bf'], 'crash'))}; goals: projection {sum(_col(proj, 'reached_goal'))}, HOCBF "
            f"{sum(_col(cyl['hocbf'], 'reached_goal'))}, HO-sqrt {sum(_col(cyl['ho-sqrt'], 'reached_goal'))}, "
            f"enclosed {sum(_col(cyl['c3bf'], 'reached_goal'))} of {len(proj)}.")
        recs.append(rec)
        rec, _ = _paired_rec(
            "Quadrotor: projection C3BF is less conservative than sphere-enclosed C3BF on long cylinders", cmd, proj,
            cyl["c3bf"], "reached_goal", +1, "paired goal-reached-rate difference c3bf-projection - c3bf (enclosing "
            "sphere)", seed, "")
        recs.append(rec)
        recs.append(_crash_rec("Quadrotor: c3bf-projection never crashes into a cylinder", cmd, proj,
                               "crash rate (> 1 mm) of c3bf-projection on the random cylinders",
                               lambda ka, kf: f"{ka} crashes ({kf} with every QP feasible), "
                               f"{sum(_col(proj, 'overlap'))} overlaps > 1 um, "
                               f"{sum(_col(proj, 'numerical'))} numerical grazes"))

    # (2) Monte Carlo: conservativeness, safety, baselines -------------------
    for m in MC_MODELS:
        c, h = mc(m, "c3bf"), mc(m, "hocbf")
        if not c:
            continue
        sec = [paired(_col(mc(m, "c3bf", st.key), "reached_goal"), _col(mc(m, "hocbf", st.key), "reached_goal"),
                      seed) for st in scale.mc_secondary]
        rec, _ = _paired_rec(
            f"C3BF is less conservative than HOCBF ({m}, Monte Carlo)", cmd, c, h, "reached_goal", +1,
            "paired goal-reached-rate difference C3BF - HOCBF (W = I, gamma = 1, limits on)", seed,
            "Secondary (" + ", ".join(st.key for st in scale.mc_secondary) + "): " +
            "; ".join(f"{_pct(s['value'])} [{_pct(s['lo'])}, {_pct(s['hi'])}]" for s in sec), sec)
        recs.append(rec)
        # the project's headline: "less conservative, not safer"; with limits C3BF crashes less (issue 12)
        for st, label in ((BARE, "without state limits (the paper's QP)"), (PRIMARY, "with the state limits on")):
            cc, hh = mc(m, "c3bf", st.key), mc(m, "hocbf", st.key)
            if not cc:
                continue
            rec, _ = _paired_rec(
                f"C3BF is not safer than HOCBF {label} ({m})", cmd, hh, cc, "crash", 0,
                "paired crash-rate difference HOCBF - C3BF (> 1 mm); the claim: no difference of 5 points or more",
                seed, f"overlaps > 1 um: HOCBF {sum(_col(hh, 'overlap'))}, C3BF {sum(_col(cc, 'overlap'))}; numerical "
                f"grazes (< 1 um): HOCBF {sum(_col(hh, 'numerical'))}, C3BF {sum(_col(cc, 'numerical'))}")
            recs.append(rec)
        hz = mc(m, "c3bf-horizon")
        rec, _ = _paired_rec(f"c3bf-horizon crashes no more than c3bf ({m}, Monte Carlo)", cmd, hz, c, "crash", 0,
                             "paired crash-rate difference c3bf-horizon - c3bf", seed, "")
        recs.append(rec)
        rec, _ = _paired_rec(f"c3bf-horizon has fewer runs with an infeasible step than c3bf ({m})", cmd, c, hz,
                             "any_infeasible", +1, "paired infeasible-run-rate difference c3bf - c3bf-horizon", seed,
                             "")
        recs.append(rec)
        # every pair of barriers on the same encounters: McNemar's exact test on crashes, one record each
        recs += _pair_records(f"{m}, Monte Carlo", cmd, MC_BARRIERS, lambda b, st=P: mc(m, b, st),
                              [st.key for st in scale.mc_secondary], seed)
        # start-safe by each barrier's own safe set, every QP feasible: the guarantee
        for b in MC_BARRIERS:
            rr = mc(m, b)
            safe = [r for r in rr if r["start_safe_own"]]
            multi = [r for r in safe if r["n_obstacles"] >= 2]
            recs.append(_crash_rec(
                f"{b} never crashes when it starts in its own safe set ({m}, 1-20 moving obstacles)", cmd, safe,
                "crash rate (> 1 mm) of runs starting in the barrier's own safe set",
                lambda ka, kf:
                f"{len(safe)}/{len(rr)} start in its safe set; crashes {ka} ({kf} with every QP feasible); overlaps "
                f"> 1 um {sum(1 for r in safe if r['overlap'])}, numerical {sum(1 for r in safe if r['numerical'])}; "
                f"{len(multi)} of these with >= 2 obstacles. Whole sample: crashes {sum(_col(rr, 'crash'))}, goals "
                f"{sum(_col(rr, 'reached_goal'))}."))
        # multiple obstacles (paper): C3BF with >= 2 obstacles
        safe = [r for r in c if r["start_safe_own"] and r["n_obstacles"] >= 2]
        recs.append(_crash_rec(f"Multiple obstacles: C3BF avoids several moving obstacles at once ({m})", cmd, safe,
                               "crash rate of C3BF runs with >= 2 obstacles starting outside every cone",
                               lambda ka, kf: f"{ka} crashes, {kf} with every QP feasible"))

    # baseline gains: best vs default (the project's choice) -----------------
    for m in scale.gain_models:
        for b, default in (("hocbf", Setting(barrier_params=(("k1", 1.0),))), ("ho-sqrt", Setting(
                barrier_params=(("k", 1.0),)))):
            keys = sorted(k for k in rows if k.startswith(f"gain|{m}|{b}|"))
            if not keys:
                continue
            scored = []
            for k in keys:
                rr = sorted(rows[k], key=lambda r: r["sample"])
                scored.append((sum(_col(rr, "crash")), -sum(_col(rr, "reached_goal")), k, rr))
            scored.sort(key=lambda t: (t[0], t[1], t[2]))
            best = scored[0]
            dflt = next(t for t in scored if t[2] == f"gain|{m}|{b}|{default.key}")
            table = "; ".join(f"{t[2].split('|')[3]}: {t[0]} crashes, {-t[1]} goals" for t in scored)
            rec, _ = _paired_rec(
                f"The default {b} gains (the project's choice) are within 5 points of its best setting ({m})", cmd,
                dflt[3], best[3], "crash", 0, "paired crash-rate difference default - best gain setting", seed,
                f"best: {best[2].split('|')[3]}. Grid: {table}")
            recs.append(rec)

    # (5) multi-agent swaps ---------------------------------------------------
    for b in SWAP_BARRIERS:
        per = [(nag, rows.get(f"swap|{nag}|{b}|{P}", [])) for nag in scale.swaps]
        allr = [r for _n, rr in per for r in rr]
        if not allr:
            continue
        detail = "; ".join(f"N={n}: {sum(_col(rr, 'crash'))} crashed, {sum(_col(rr, 'overlap'))} overlaps > 1 um, "
                           f"{sum(_col(rr, 'reached_goal'))} at goal, "
                           f"min clearance {min(r['min_clearance_m'] for r in rr):.3g} m" for n, rr in per if rr)
        recs.append(_crash_rec(f"Multiple agents: {b} swaps {'/'.join(str(n) for n, _ in per)} point masses "
                               "without a crash", cmd, allr, "fraction of agents that crash (> 1 mm) in the swaps",
                               detail))

    # avoidability ------------------------------------------------------------
    for m in scale.oracle_models:
        key = f"oracle|{m}"
        orc = {r["sample"]: r["verdict"] for r in rows.get(key, [])}
        if key in errors or not orc:
            why = errors.get(key, "no encounters given to the oracle at this scale")
            recs.append(_rec(f"Crash rates on avoidable encounters, start inside / outside the cone ({m})", cmd, 0,
                             "crash rate on encounters the oracle proves avoidable", math.nan, math.nan, math.nan,
                             None, "not-tested", f"avoidability oracle not available: {why}"))
            continue
        for b in MC_BARRIERS:
            rr = [r for r in mc(m, b) if orc.get(r["sample"]) == "avoidable"]
            out_ = [r for r in rr if r["start_in_cone"]]
            in_ = [r for r in rr if not r["start_in_cone"]]
            counts = {v: list(orc.values()).count(v) for v in ("avoidable", "unavoidable", "unknown")}
            note = f"oracle verdicts {counts}; inside the cone at start: {sum(_col(in_, 'crash'))}/{len(in_)} crash"
            recs.append(_crash_rec(
                f"{b} does not crash on avoidable encounters that start outside every cone ({m})", cmd, out_,
                "crash rate on oracle-avoidable encounters starting outside every collision cone",
                note))
    return recs


# ----------------------------------------------------------------------------- output
def _fmt(v: Any) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def format_claims(records: Sequence[dict[str, Any]], title: str = "") -> str:
    """The records as a Markdown table (and the verdict counts)."""
    lines = [title, ""] if title else []
    counts = {v: sum(r["verdict"] == v for r in records) for v in VERDICTS}
    lines.append("Verdicts: " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    lines.append("")
    lines.append("| claim | verdict | n | statistic | value [95 % CI] | p | note |")
    lines.append("|---|---|---|---|---|---|---|")
    for r in records:
        ci = f"{_fmt(r['value'])} [{_fmt(r['ci_low'])}, {_fmt(r['ci_high'])}]"
        note = str(r["note"]).replace("|", "/")
        lines.append(f"| {r['claim']} | **{r['verdict']}** | {r['n']} | {r['statistic']} | {ci} | "
                     f"{_fmt(r['p_value'])} | {note} |")
    return "\n".join(lines) + "\n"


def run_claims(
    quick: bool = False,
    out_dir: Path | str = "out/claims",
    executor: str = "local",
    seed: int = 0,
    jobs: int | None = None,
    address: str | None = None,
    progress: bool = False,
    scale: Scale | None = None,
    command: str | None = None,
    run: Any = None,
    samples: int | None = None,
    oracle_samples: int | None = None,
) -> list[dict[str, Any]]:
    """Run the claims study; write ``claims.json``, ``claims.md``, ``results.json`` and ``timing.json``.

    The plots are drawn by the CLI (:func:`c3bf.viz.claims.plot_claims` on the records and
    ``results.json``): the study never imports the viz package.

    Parameters
    ----------
    quick : bool
        :data:`QUICK` (a few minutes on 2 cores) instead of :data:`FULL`.
    out_dir : path
    executor : {"local", "ray"}
        joblib worker processes, or Ray tasks (at ``address``, else a local Ray).
    seed : int
        Seed of every encounter and bootstrap.
    jobs : int, optional
        Workers (default: all cores); the results do not depend on it.
    scale : Scale, optional
        Overrides ``quick`` (e.g. :data:`TINY`).
    command : str, optional
        The command recorded in every record (default the equivalent ``c3bf claims`` line).
    run : c3bf._io.RunOutput, optional
        The locked output folder of the CLI (files are recorded in its manifest).
    samples : int, optional
        Monte-Carlo encounters per model and barrier instead of the scale's (:func:`scaled`).
    oracle_samples : int, optional
        Encounters per model given to the avoidability oracle (the first ones of the Monte
        Carlo; 0: none) instead of the scale's.

    Returns
    -------
    list of dict
        The records (keys :data:`RECORD_KEYS`).
    """
    if executor not in ("local", "ray"):
        raise C3BFInputError(f"claims --executor: expected 'local' or 'ray', got {executor!r}")
    seed = integer_at_least(seed, 0, "claims --seed")
    jobs = integer_at_least(os.cpu_count() or 1 if jobs is None else jobs, 1, "claims --jobs")
    sc = scale or (QUICK if quick else FULL)
    if samples is not None:
        sc = scaled(sc, samples)
    if oracle_samples is not None:
        sc = replace(sc, oracle_samples=integer_at_least(oracle_samples, 0, "claims --oracle-samples"))
    if command is None:
        command = "c3bf claims" + (" --quick" if quick else "") + (f" --samples {samples}" if samples else "") + \
            (f" --oracle-samples {oracle_samples}" if oracle_samples is not None else "") + \
            f" --seed {seed}"
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    tasks = _tasks(sc, seed)
    results = _execute(tasks, executor, jobs, address, progress_callback(len(tasks), progress, "claims", "task"))
    rows, errors, wall = _gather(tasks, results)
    t_sim = time.perf_counter() - t0

    def write_json(name: str, obj: Any) -> None:
        (run.write_json if run is not None else lambda n, o: _io.write_json(out / n, o))(name, obj)

    def write_text(name: str, text: str) -> None:
        (run.write_text if run is not None else lambda n, t: _io.write_text(out / n, t))(name, text)

    # the data first: a long run keeps its rows even if the records could not be built
    write_json("results.json", {"scale": sc.name, "seed": seed, "rows": rows, "errors": errors})
    records = build_records(rows, errors, sc, seed, command)
    total = time.perf_counter() - t0
    write_json("claims.json", records)
    timing = {"scale": sc.name, "executor": executor, "jobs": jobs, "tasks": len(tasks),
              "wall_s": round(total, 1), "simulation_wall_s": round(t_sim, 1),
              "task_cpu_s_by_experiment": {k: round(v, 1) for k, v in wall.items()},
              "load_average_1min": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None}
    write_json("timing.json", timing)
    md = format_claims(records, f"## c3bf claims ({sc.name}, seed {seed})")
    md += (f"\nCommand: `{command}`; executor {executor}, {jobs} jobs; wall {total:.0f} s "
           f"(task CPU by experiment: " + ", ".join(f"{k} {v:.0f} s" for k, v in wall.items()) + "; load average "
           f"{timing['load_average_1min']} at the end).\n")
    if errors:
        md += "\nParts not run: " + "; ".join(f"{k}: {v}" for k, v in sorted(errors.items())) + "\n"
    write_text("claims.md", md)
    return records
