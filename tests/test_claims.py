"""The claims study (issue 12): statistics, verdict rule, outcome classes, own safe sets, executors, CLI."""

from __future__ import annotations

import json
import math
import sys

import numpy as np
import pytest
from scipy.stats import binomtest

from c3bf.errors import C3BFInputError
from c3bf.geometry import Obstacle
from c3bf.models import make_model
from c3bf.barriers import make_barrier
from c3bf.study import claims as CL
from c3bf.study import claims_tasks as T

#: a few encounters of a few experiments: seconds
MICRO = CL.Scale("micro", {"point2d": 2}, chunk=1, mc_secondary=(), gain_models=(), grid_models=(), cylinders=0,
                 swaps=(2,), validity_samples=0, oracle_samples=0)
#: Monte Carlo only (CLI and oracle-guard tests)
NANO = CL.Scale("nano", {"point2d": 2}, chunk=2, mc_secondary=(), gain_models=(), grid_models=(), cylinders=0,
                swaps=(), validity_samples=0, oracle_samples=0)


# ----------------------------------------------------------------------------- statistics
def test_mcnemar_counts_discordant_pairs_and_uses_the_exact_binomial():
    a = [True] * 9 + [False] * 2 + [True] * 5 + [False] * 20
    b = [False] * 9 + [True] * 2 + [True] * 5 + [False] * 20
    n10, n01, p = CL.mcnemar(a, b)
    assert (n10, n01) == (9, 2)
    assert p == pytest.approx(binomtest(9, 11, 0.5).pvalue)
    assert CL.mcnemar(b, a)[2] == pytest.approx(p)
    assert CL.mcnemar([True, False], [True, False]) == (0, 0, 1.0)
    with pytest.raises(C3BFInputError, match="paired outcomes of one length"):
        CL.mcnemar([True], [True, False])


def test_newcombe_paired_interval_covers_the_true_difference():
    """Coverage of the nominal 95 % interval on correlated paired outcomes (n = 60) is at least 93 %."""
    rng = np.random.default_rng(5)
    n, trials, hits = 60, 600, 0
    # joint law of (A, B): P(11) = 0.15, P(10) = 0.15, P(01) = 0.05, P(00) = 0.65 -> p_A - p_B = 0.10
    probs = [0.15, 0.15, 0.05, 0.65]
    for _ in range(trials):
        c = rng.multinomial(n, probs)
        d, lo, hi = CL.newcombe_paired(*map(int, c))
        assert lo <= d <= hi
        hits += lo <= 0.10 <= hi
    assert hits / trials >= 0.93
    d, lo, hi = CL.newcombe_paired(0, 0, 0, 2)  # no events in two pairs: wide, not degenerate
    assert d == 0 and lo < -0.5 and hi > 0.5


def test_verdict_rule():
    assert CL.verdict(+1, 0.02, 0.2) == "reproduced"
    assert CL.verdict(+1, -0.3, -0.1) == "refuted"  # significant the other way
    assert CL.verdict(+1, -0.02, 0.03) == "refuted"  # rules out an effect of delta = 5 points
    assert CL.verdict(+1, -0.1, 0.2) == "not-tested"  # too wide to decide
    assert CL.verdict(-1, -0.2, -0.01) == "reproduced"
    assert CL.verdict(0, -0.03, 0.04) == "reproduced"
    assert CL.verdict(0, 0.06, 0.2) == "refuted"
    assert CL.verdict(+1, 0.02, 0.2, secondary=[(-0.02, 0.01)]) == "partly"
    assert CL.verdict(+1, -0.02, 0.01, secondary=[(0.05, 0.3)]) == "partly"
    assert CL.verdict(+1, math.nan, math.nan) == "not-tested"


def test_safety_verdict():
    assert CL.safety_verdict(0, 0, 200) == "reproduced"
    assert CL.safety_verdict(0, 0, 10) == "not-tested"  # Wilson upper bound above 5 %
    assert CL.safety_verdict(1, 1, 200) == "refuted"
    assert CL.safety_verdict(0, 2, 200) == "partly"  # crashes only after an infeasible step
    assert CL.safety_verdict(0, 0, 0) == "not-tested"


# ----------------------------------------------------------------------------- outcomes and safe sets
def test_outcome_separates_crash_overlap_and_numerical_grazes():
    assert T.outcome(-2e-3) == {"crash": True, "overlap": True, "numerical": False}
    assert T.outcome(-5e-4) == {"crash": False, "overlap": True, "numerical": False}
    assert T.outcome(-5e-7) == {"crash": False, "overlap": False, "numerical": True}
    assert T.outcome(0.0) == {"crash": False, "overlap": False, "numerical": False}
    assert T.outcome(1.0) == {"crash": False, "overlap": False, "numerical": False}


def test_start_safe_is_each_barriers_own_set():
    """Driving at 1 m/s at a static disc 3 m ahead: inside C3BF's cone, but in the HOCBF's safe set."""
    m = make_model("point2d")
    x0 = np.array([0.0, 0.0, 1.0, 0.0])
    obs = [Obstacle([3.0, 0.0], [0.0, 0.0], radius=0.3)]
    assert not T.start_safe(m, make_barrier("c3bf"), x0, obs)
    assert T.start_safe(m, make_barrier("hocbf"), x0, obs)
    assert not T.start_safe(m, make_barrier("hocbf", k1=0.1), x0, obs)  # its options change its set
    rows = T.mc_task("point2d", "hocbf", T.Setting(), 0, range(6))
    assert any(r["start_safe_own"] != r["start_in_cone"] for r in rows)


def test_encounter_generators_are_seeded_and_in_range():
    a, b = T.cylinder_case(3, 7), T.cylinder_case(3, 7)
    assert a == b and a != T.cylinder_case(3, 8)
    f = a["_features"]
    assert 0.5 <= f["length_m"] <= 3.0 and f["axis"] in ("vertical", "across", "random")
    q = T.quadrotor_sample(0, 4)
    assert np.array_equal(q.centers, T.quadrotor_sample(0, 4).centers)
    assert 1 <= q.n_obstacles <= 8 and q.centers.shape == (q.n_obstacles, 3)
    sw = T.swap_scenario(8, 0, "c3bf")
    assert len(sw["agents"]) == 7


# ----------------------------------------------------------------------------- the study
@pytest.fixture(scope="module")
def micro(tmp_path_factory):
    out = tmp_path_factory.mktemp("claims_micro")
    recs = CL.run_claims(out_dir=out, scale=MICRO, jobs=2, seed=3, command="test")
    return out, recs


def test_scaled_sets_the_monte_carlo_size():
    sc = CL.scaled(CL.QUICK, 8)
    assert sc.mc_samples == {"unicycle": 8, "bicycle": 8, "point2d": 8, "quadrotor": 2}
    assert (sc.gain_samples, sc.cylinders) == (4, 4) and sc.grid_offsets == CL.QUICK.grid_offsets
    with pytest.raises(C3BFInputError, match="samples"):
        CL.scaled(CL.QUICK, 0)


def test_records_have_exactly_the_keys_and_a_valid_verdict(micro):
    out, recs = micro
    data = json.loads((out / "claims.json").read_text())
    assert data == json.loads(json.dumps(CL._io.strict_json(recs)))
    assert recs and all(tuple(r) == CL.RECORD_KEYS for r in data)
    assert all(r["verdict"] in CL.VERDICTS for r in data)
    claims = [r["claim"] for r in data]
    for needle in ("Table I", "less conservative", "Multiple obstacles", "Multiple agents", "avoidable",
                   "own safe set", "not safer"):
        assert any(needle in c for c in claims), needle
    # not run at this scale: said so, not judged
    tab = next(r for r in data if r["claim"].startswith("Table I"))
    assert tab["verdict"] == "not-tested" and tab["n"] == 0


def test_jobs_do_not_change_the_claims(micro, tmp_path):
    out, _ = micro
    CL.run_claims(out_dir=tmp_path, scale=MICRO, jobs=1, seed=3, command="test")
    assert (tmp_path / "claims.json").read_bytes() == (out / "claims.json").read_bytes()


@pytest.mark.slow
def test_ray_and_joblib_give_the_same_claims(micro, tmp_path):
    pytest.importorskip("ray", reason="the ray extra is not installed")
    out, _ = micro
    CL.run_claims(out_dir=tmp_path, scale=MICRO, executor="ray", jobs=2, seed=3, command="test")
    assert (tmp_path / "claims.json").read_bytes() == (out / "claims.json").read_bytes()


def test_missing_oracle_gives_not_tested_records(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "c3bf.study.oracle", None)  # import fails
    sc = CL.replace(NANO, oracle_samples=2)
    recs = CL.run_claims(out_dir=tmp_path, scale=sc, jobs=1, command="test")
    av = [r for r in recs if "avoidable" in r["claim"] and "point2d" in r["claim"]]
    assert av and all(r["verdict"] == "not-tested" and "oracle not available" in r["note"] for r in av)


def test_cli_claims_writes_a_complete_locked_folder(tmp_path, monkeypatch, capsys):
    from c3bf.cli import main

    monkeypatch.setattr(CL, "QUICK", NANO)
    out = tmp_path / "c"
    assert main(["claims", "--quick", "--out", str(out), "--jobs", "1", "--no-plots", "--seed", "3"]) == 0
    assert "| claim | verdict |" in capsys.readouterr().out
    man = json.loads((out / "manifest.json").read_text())
    assert man["status"] == "complete"
    assert {"claims.json", "claims.md", "results.json", "timing.json"} <= {f["path"] for f in man["files"]}
    recs = json.loads((out / "claims.json").read_text())
    assert all(r["command"].startswith("c3bf claims --quick") for r in recs)


def test_cli_claims_rejects_bad_arguments(capsys):
    from c3bf.cli import main

    with pytest.raises(SystemExit):
        main(["claims", "--executor", "dask"])
    assert "invalid choice" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["claims", "--seed", "-1"])
    assert main(["claims", "--jobs", "0", "--out", "/tmp/c3bf-claims-never"]) == 2
    assert main(["claims", "--samples", "0", "--out", "/tmp/c3bf-claims-never"]) == 2
    with pytest.raises(C3BFInputError, match="executor"):
        CL.run_claims(executor="dask")


# ----------------------------------------------------------------------------- batching and paired records
def test_monte_carlo_rows_do_not_depend_on_the_block_or_the_grouping_of_runs():
    """One task runs every barrier on a block of encounters: the same rows as one run per task, in any blocks."""
    runs = (("a", "c3bf", T.Setting()), ("b", "hocbf", T.Setting(limits=False)))
    whole = T.mc_runs_task("point2d", runs, 0, range(6))
    parts = [T.mc_runs_task("point2d", runs, 0, range(0, 2)), T.mc_runs_task("point2d", runs, 0, range(2, 6))]
    same = lambda x, y: json.dumps(x) == json.dumps(y)  # noqa: E731 - NaN (no goal time) equals itself here
    for key, barrier, st in runs:
        assert same(whole[key], parts[0][key] + parts[1][key])
        assert same(whole[key], T.mc_task("point2d", barrier, st, 0, range(6)))
        assert [r["sample"] for r in whole[key]] == list(range(6))


def test_monte_carlo_tasks_cover_every_run_once():
    """Every (model, barrier, setting) key gets each encounter exactly once; gains only on their first encounters;
    the secondary settings only on theirs."""
    sc = CL.replace(CL.QUICK, mc_batch=7, mc_secondary_samples={"unicycle": 10}, gain_samples=12,
                    oracle_samples=0, validity_samples=0)
    seen: dict[str, list[int]] = {}
    for _k, fn, args in CL._tasks(sc, 0):
        if fn == "mc_runs_task":
            assert len(args[3]) <= 7
            for key, _b, _st in args[1]:
                seen.setdefault(key, []).extend(args[3])
    for key, idx in seen.items():
        exp, m, _b, st = key.split("|")
        n = sc.gain_samples if exp == "gain" else sc.mc_samples[m]
        if exp == "mc" and st != CL.PRIMARY.key:
            n = min(sc.mc_secondary_samples.get(m, n), n)
        assert sorted(idx) == list(range(n)), key


def test_mcnemar_record_for_every_barrier_pair(micro):
    out, recs = micro
    rows = json.loads((out / "results.json").read_text())["rows"]
    bars = CL.MC_BARRIERS
    got = [r for r in recs if r["claim"].startswith("McNemar:") and "(point2d, Monte Carlo" in r["claim"]]
    assert len(got) == len(bars) * (len(bars) - 1) // 2
    for r in got:
        a, b = r["claim"][len("McNemar: "):].split(" crashes less often than ")
        b = b.split(" (")[0]
        ra = sorted(rows[f"mc|point2d|{a}|{CL.PRIMARY.key}"], key=lambda x: x["sample"])
        rb = sorted(rows[f"mc|point2d|{b}|{CL.PRIMARY.key}"], key=lambda x: x["sample"])
        n10, n01, p = CL.mcnemar([x["crash"] for x in ra], [x["crash"] for x in rb])
        assert r["p_value"] == pytest.approx(p) and r["n"] == len(ra)
        assert r["value"] == pytest.approx((n10 - n01) / len(ra))
        assert tuple(r) == CL.RECORD_KEYS


def test_cli_oracle_samples(tmp_path, monkeypatch):
    from c3bf.cli import main

    monkeypatch.setattr(CL, "QUICK", CL.replace(NANO, oracle_samples=2))
    out = tmp_path / "c"
    assert main(["claims", "--quick", "--out", str(out), "--jobs", "1", "--no-plots", "--oracle-samples", "0",
                 "--no-progress"]) == 0
    recs = json.loads((out / "claims.json").read_text())
    av = [r for r in recs if "avoidable" in r["claim"] and "point2d" in r["claim"]]
    assert av and all(r["verdict"] == "not-tested" and "no encounters given" in r["note"] for r in av)
    assert all("--oracle-samples 0" in r["command"] for r in recs)


def test_pair_records_on_known_outcomes():
    """Synthetic paired outcomes: each pair's record has the difference, McNemar's p and the verdict they imply."""
    n = 40
    crash = {"c3bf": [False] * n, "hocbf": [i < 12 for i in range(n)], "ho-sqrt": [i < 12 for i in range(n)],
             "c3bf-horizon": [i % 2 == 0 for i in range(n)]}
    rows = {b: [{"sample": i, "crash": c[i], "reached_goal": not c[i]} for i in range(n)] for b, c in crash.items()}
    recs = CL._pair_records("synthetic", "test", CL.MC_BARRIERS, lambda b, k=None: rows[b] if k is None else [], [],
                            0)
    assert len(recs) == 6
    by = {r["claim"].split(": ", 1)[1].split(" (")[0]: r for r in recs}
    r = by["c3bf crashes less often than hocbf"]
    assert r["value"] == pytest.approx(-12 / n) and r["p_value"] == pytest.approx(binomtest(0, 12, 0.5).pvalue)
    assert r["verdict"] == "reproduced" and r["ci_high"] < 0 and r["n"] == n
    r = by["hocbf crashes less often than ho-sqrt"]  # identical outcomes: no discordant pair
    assert r["value"] == 0 and r["p_value"] == 1.0
    r = by["hocbf crashes less often than c3bf-horizon"]  # 12 vs 20 crashes: discordant 6 (i < 12, odd) vs 14
    assert r["value"] == pytest.approx((12 - 20) / n)
    assert r["p_value"] == pytest.approx(binomtest(6, 20, 0.5).pvalue)


def test_never_crashes_records_on_known_outcomes():
    """Synthetic Monte Carlo rows: each "never crashes" record has the crash rate, Wilson interval and the
    verdict of its crashes with and without an infeasible step."""
    from c3bf.study.stats import wilson_interval

    def run(i, crash, infeasible, safe, n_obstacles=1):
        return {"sample": i, "crash": crash, "any_infeasible": infeasible, "start_safe_own": safe,
                "n_obstacles": n_obstacles, "overlap": crash, "numerical": False, "reached_goal": not crash,
                "start_in_cone": False, "min_clearance_m": -0.01 if crash else 0.1}

    c3bf = [run(0, True, True, True), run(1, False, False, True), run(2, True, False, True, 3),
            run(3, True, False, False), run(4, False, False, True, 2)]
    hocbf = [run(0, True, True, True)] + [run(i, False, False, True) for i in range(1, 5)]
    rows = {f"mc|point2d|{b}|{CL.PRIMARY.key}": (c3bf if b == "c3bf" else hocbf) for b in CL.MC_BARRIERS}
    recs = CL.build_records(rows, {}, CL.replace(MICRO, oracle_models=()), 0, "test")
    by = {r["claim"]: r for r in recs}
    own = by["c3bf never crashes when it starts in its own safe set (point2d, 1-20 moving obstacles)"]
    _, lo, hi = wilson_interval(2, 4)
    assert (own["n"], own["value"], own["ci_low"], own["ci_high"]) == (4, 0.5, lo, hi)
    assert own["verdict"] == "refuted"  # one crash with every QP feasible
    assert own["note"].startswith("4/5 start in its safe set; crashes 2 (1 with every QP feasible)")
    part = by["hocbf never crashes when it starts in its own safe set (point2d, 1-20 moving obstacles)"]
    assert (part["n"], part["value"], part["verdict"]) == (5, 0.2, "partly")  # its only crash had an infeasible step
    multi = by["Multiple obstacles: C3BF avoids several moving obstacles at once (point2d)"]
    assert (multi["n"], multi["value"], multi["verdict"]) == (2, 0.5, "refuted")
    assert multi["note"] == "1 crashes, 1 with every QP feasible"
