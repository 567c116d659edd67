"""The benchmark tooling: targets table, strict JSON, peer baselines, before/after script (no timing asserted)."""

from __future__ import annotations

import ast
import importlib.util
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from c3bf import bench

ROOT = Path(__file__).resolve().parents[1]
BENCHMARKS = ROOT / "benchmarks"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"_bench_script_{name}", BENCHMARKS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _rec(case, impl, median, p95=None, **extra):
    p95 = 1.5 * median if p95 is None else p95
    return {"case": case, "impl": impl, "median_us": median, "p95_us": p95, "p95_over_median": p95 / median,
            "per_second": 1e6 / median, **extra}


def _synthetic_records():
    P = bench.PROJECTION_CASE
    recs = [
        _rec("unicycle/1obs", "c3bf", 5.0, infeasible_share=0.0),
        _rec("unicycle/1obs", "cvxpy", 1000.0),  # 200x < 300x: FAIL
        _rec("unicycle/10obs", "c3bf", 5.0, 20.0, infeasible_share=0.25),  # p95/median 4 > 3: FAIL
        _rec("unicycle/10obs", "cvxpy", 1500.0),  # 300x >= 200x: pass
        _rec(P, "c3bf", 10.0, infeasible_share=0.05),  # no cvxpy record: "-"
        _rec("bicycle/10obs", "c3bf", 50.0),
        _rec("unicycle/10obs [numba]", "c3bf-batched", 1.0, group="batched-per-model", model="unicycle",
             backend="numba"),  # 5x (single unicycle/10obs is 5 us): FAIL
        _rec("bicycle/10obs [numba]", "c3bf-batched", 1.0, group="batched-per-model", model="bicycle",
             backend="numba"),  # 50x: pass
        _rec("unicycle/10obs [numba, parallel]", "c3bf-batched", 0.2, group="batched-per-model", model="unicycle",
             backend="numba, parallel"),  # 25x: pass (the serial row above still fails)
        {"case": "quadrotor/10obs [numba]", "impl": "c3bf-batched", "median_us": None, "p95_us": None,
         "per_second": None, "group": "batched-per-model", "model": "quadrotor", "backend": "numba",
         "reason": "not supported: planar models only"},
        {"case": "closed-loop unicycle/10obs [numpy]", "impl": "c3bf-batched", "median_us": 1.0, "p95_us": 1.0,
         "per_second": 4e4},
        {"case": "closed-loop unicycle/10obs [numba]", "impl": "c3bf-batched", "median_us": 1.0, "p95_us": 1.0,
         "per_second": 1e6},  # a faster simulator row on another workload: not the one compared
        {"case": "closed-loop compare workload [numba]", "impl": "c3bf-batched", "median_us": 1.0, "p95_us": 1.0,
         "per_second": 1e5, "workload": bench.COMPARE_WORKLOAD},  # the compare's workload: the one compared
        {"case": "closed-loop unicycle/10obs", "impl": "c3bf", "median_us": 1.0, "p95_us": 1.0, "per_second": 1e6},
        {"case": "closed-loop compare unicycle/c3bf", "impl": "c3bf compare", "median_us": 1.0, "p95_us": 1.0,
         "per_second": 2e4},  # 1e5 / 2e4 = 5x > 2x: FAIL
    ]
    return recs


def test_targets_mark_failing_ratios():
    got = {t["case"]: t for t in bench.targets(_synthetic_records())}
    P = bench.PROJECTION_CASE
    one = got["unicycle/1obs: speed-up vs cvxpy solve"]
    assert one["result"] == "FAIL" and one["measured"] == pytest.approx(200.0) and one["target"] == ">= 300"
    ten = got["unicycle/10obs: speed-up vs cvxpy solve"]
    assert ten["result"] == "pass" and ten["measured"] == pytest.approx(300.0)
    proj = got[f"{P}: speed-up vs cvxpy solve"]
    assert proj["result"] == "-" and proj["measured"] is None and "cvxpy" in proj["reason"]
    assert got["unicycle/10obs: p95/median"]["result"] == "FAIL"
    assert "25.0%" in got["unicycle/10obs: p95/median"]["note"]
    assert got["unicycle/1obs: p95/median"]["result"] == "pass"
    uni = got["unicycle/10obs: batched (numba) vs single call, per state"]
    assert uni["result"] == "FAIL" and uni["measured"] == pytest.approx(5.0)
    assert got["bicycle/10obs: batched (numba) vs single call, per state"]["result"] == "pass"
    quad = got["quadrotor/10obs: batched (numba) vs single call, per state"]
    assert quad["result"] == "-" and "planar models only" in quad["reason"]
    assert got["point2d/10obs: batched (numba) vs single call, per state"]["result"] == "-"
    par = got["unicycle/10obs: batched (numba, parallel) vs single call, per state"]
    assert par["result"] == "pass" and par["measured"] == pytest.approx(25.0) and "cores" in par["note"]
    assert got["bicycle/10obs: batched (numba, parallel) vs single call, per state"]["result"] == "-"
    cl = got["closed loop: batched simulator vs c3bf compare, steps/s"]
    assert cl["result"] == "FAIL" and cl["measured"] == pytest.approx(5.0)
    assert "compare workload [numba]" in cl["note"] and "same samples" in cl["note"]


def test_compare_rows_measure_the_same_runs_on_both_sides():
    """The simulator vs compare target is fair: both records count the same control steps of the same samples."""
    recs: list = []
    bench._compare_rows(True, recs)
    sim = next(r for r in recs if r.get("workload") == bench.COMPARE_WORKLOAD)
    cmp_ = next(r for r in recs if r["impl"] == "c3bf compare")
    assert sim["impl"] == "c3bf-batched" and sim["batch"] == 50
    assert sim["steps"] == cmp_["steps"] > 50 and "different runs" not in cmp_["note"]
    goal = next(t for t in bench.targets(recs) if t["case"].startswith("closed loop"))
    assert goal["measured"] == pytest.approx(sim["per_second"] / cmp_["per_second"])


def test_targets_pass_at_the_threshold_and_fail_just_below():
    recs = [_rec("unicycle/1obs", "c3bf", 1.0), _rec("unicycle/1obs", "cvxpy", 300.0)]
    assert bench.targets(recs)[0]["result"] == "pass"
    recs[1]["median_us"] = 299.0
    assert bench.targets(recs)[0]["result"] == "FAIL"


def test_table_shows_targets_and_speed_ups():
    out = bench.finish_records(_synthetic_records())
    table = bench.format_table(out)
    measured, goals = table.split("\n\n")
    assert "| target | threshold | measured | result | note |" in goals
    assert goals.count("| FAIL |") == 4 and goals.count("| pass |") == 5
    assert "planar models only" in goals
    # speed-up column on the c3bf rows of cases cvxpy ran: 1000 / 5 = 200
    row = next(line for line in measured.splitlines() if line.startswith("| unicycle/1obs | c3bf |"))
    assert "| 200 |" in row
    assert next(r for r in out if r["case"] == "unicycle/1obs" and r["impl"] == "c3bf")["speed_up_vs_cvxpy"] == 200.0


def _reject_constant(name):
    raise AssertionError(f"non-strict JSON constant {name}")


def test_strict_records_have_no_nan_and_give_reasons():
    recs = [
        {"case": "first call", "impl": "c3bf-batched", "median_us": np.float64(3.0), "p95_us": 3.0,
         "per_second": math.nan, "note": "one-off JIT cost"},
        {"case": "x", "impl": "c3bf", "median_us": 0.0, "p95_us": math.inf, "per_second": -math.inf,
         "flag": np.bool_(True), "n": np.int64(3), "arr": np.array([1.0, np.nan])},
    ]
    text = bench.to_json(recs)
    back = json.loads(text, parse_constant=_reject_constant)
    assert back[0]["per_second"] is None and back[0]["null_reason"] == {"per_second": "one-off JIT cost"}
    assert back[0]["median_us"] == 3.0
    assert back[1]["flag"] is True and back[1]["n"] == 3 and back[1]["arr"] == [1.0, None]
    assert set(back[1]["null_reason"]) == {"p95_us", "per_second"}


def _fake_sections(monkeypatch):
    def single(quick, records, peers):
        records.append(_rec("unicycle/1obs", "c3bf", 5.0, infeasible_share=0.0))
        records.append({"case": "peers", "impl": "skipped", "median_us": math.nan, "p95_us": math.nan,
                        "per_second": math.nan, "note": "cvxpy not installed"})

    def nothing(quick, records):
        records.append({"case": "first call: BatchSafetyFilter", "impl": "c3bf-batched", "median_us": 2e5,
                        "p95_us": 2e5, "per_second": math.nan, "note": "one-off JIT cost"})

    monkeypatch.setattr(bench, "_peers", lambda: ({"cvxpy": False, "qpsolvers": False}, []))
    monkeypatch.setattr(bench, "_single_rows", single)
    for name in ("_batched_model_rows", "_batched_rows", "_closed_loop_rows", "_growth_rows"):
        monkeypatch.setattr(bench, name, nothing)


@pytest.mark.parametrize("entry", ["cli", "module"])
def test_bench_json_output_is_strict(monkeypatch, capsys, entry):
    _fake_sections(monkeypatch)
    if entry == "cli":
        from c3bf.cli import main
        assert main(["bench", "--json", "--quick"]) == 0
    else:
        assert bench.main(["--json", "--quick"]) == 0
    back = json.loads(capsys.readouterr().out, parse_constant=_reject_constant)
    skipped = next(r for r in back if r["impl"] == "skipped")
    assert skipped["median_us"] is None and skipped["null_reason"]["median_us"] == "cvxpy not installed"
    goals = [r for r in back if r["impl"] == "target"]
    assert goals and all(g["result"] in ("pass", "FAIL", "-") for g in goals)
    assert all("reason" in g for g in goals if g["measured"] is None)


def test_time_calls_keeps_prepare_and_observe_outside_the_timer(monkeypatch):
    clock = [0]

    def fake_ns():
        return clock[0]

    def advance(ns):
        clock[0] += ns

    monkeypatch.setattr(time, "perf_counter_ns", fake_ns)
    seen = []
    t = bench._time_calls(lambda p: advance(2_000) or p, [1, 2, 3], 5, prepare=lambda p: advance(10**9) or p * 10,
                          observe=lambda r: (advance(10**9), seen.append(r)))
    assert t.size == 6  # rounded up to a multiple of the 3 problems
    np.testing.assert_array_equal(t, 2.0)  # 2 us: the call alone
    assert seen == [10, 20, 30, 10, 20, 30]


def test_cylinder_problems_are_long_cylinders_around_the_robot():
    from c3bf.models import make_model

    model = make_model("quadrotor")
    for x, u_ref, obs in bench._cylinder_problems(10, 8, seed=3):
        p = model.position(x)
        assert len(obs) == 10 and u_ref.shape == (4,)
        for ob in obs:
            assert ob.kind == "cylinder" and ob.height >= 3.0
            q = p - ob.center
            radial = np.linalg.norm(q - (q @ ob.axis) * ob.axis)
            assert 0.8 - 1e-9 <= radial <= 4.0 + 1e-9


def test_batched_rows_report_unsupported_models_with_the_filters_own_reason(monkeypatch):
    from c3bf.batch import BatchSafetyFilter
    from c3bf.errors import C3BFInputError
    from c3bf.models import make_model

    monkeypatch.setattr(bench, "_backends", lambda: (("numpy", {"backend": "numpy"}),))
    records: list = []
    bench._batched_model_rows(True, records, models=("point2d", "quadrotor"), batch=6)
    got = {(r["model"], r["backend"]): r for r in records}
    assert set(got) == {(m, b) for m in ("point2d", "quadrotor") for b in ("numpy", "numba", "numba, parallel")}
    assert got["point2d", "numpy"]["median_us"] > 0 and got["point2d", "numpy"]["batch"] == 6
    assert "numba not installed" in got["point2d", "numba"]["reason"]
    assert "numba not installed" in got["point2d", "numba, parallel"]["reason"]
    try:  # whatever the batched filter says about the quadrotor at this commit is what the record says
        BatchSafetyFilter(make_model("quadrotor"), "c3bf", backend="numpy")(
            *(a[:4] for a in bench._batch_arrays(bench._problems("quadrotor", 10, 4, seed=0))))
    except C3BFInputError as exc:
        assert got["quadrotor", "numpy"]["median_us"] is None
        assert got["quadrotor", "numpy"]["reason"] == f"not supported: {exc}"
    else:
        assert got["quadrotor", "numpy"]["median_us"] > 0


def _same_qp_problems():
    from c3bf.filter import SafetyFilter
    from c3bf.models import make_model

    yield SafetyFilter(make_model("unicycle"), "c3bf"), bench._problems("unicycle", 10, 24, seed=10)
    yield SafetyFilter(make_model("quadrotor"), "c3bf-projection"), bench._cylinder_problems(10, 24, seed=10)


def test_cvxpy_baseline_solves_the_filters_qp():
    pytest.importorskip("cvxpy")
    checked = 0
    for filt, probs in _same_qp_problems():
        prob, set_values, u = bench._cvxpy_problem(filt, 10)
        for x, u_ref, obs in probs:
            mine, info = filt(x, u_ref, obs)
            A, b, _ = filt.constraints(x, obs)
            set_values((A, b, u_ref))
            prob.solve()
            assert prob.status.startswith("infeasible") == (info.status == "infeasible")
            if info.status == "optimal":
                scale = 1.0 + np.abs(mine).max()
                np.testing.assert_allclose(u.value, mine, atol=1e-3 * scale)
                checked += 1
    assert checked >= 20


@pytest.mark.filterwarnings("ignore::UserWarning", "ignore::PendingDeprecationWarning")
def test_osqp_baseline_solves_the_filters_qp():
    qpsolvers = pytest.importorskip("qpsolvers")
    if "osqp" not in qpsolvers.available_solvers:
        pytest.skip("OSQP not available to qpsolvers")
    checked = 0
    for filt, probs in _same_qp_problems():
        rows = [(*filt.constraints(x, obs)[:2], u_ref) for x, u_ref, obs in probs]
        for (x, u_ref, obs), problem in zip(probs, bench._osqp_problems(filt, rows)):
            mine, info = filt(x, u_ref, obs)
            sol = qpsolvers.solve_problem(problem, solver="osqp", eps_abs=1e-9, eps_rel=1e-9)
            if info.status == "optimal" and sol.found:
                np.testing.assert_allclose(sol.x, mine, atol=1e-4 * (1.0 + np.abs(mine).max()))
                checked += 1
    assert checked >= 20


# ----------------------------------------------------------------------------------- before/after script
def test_cases_script_uses_only_the_stable_public_api():
    tree = ast.parse((BENCHMARKS / "cases.py").read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("c3bf"):
            assert node.module in ("c3bf", "c3bf.batch"), node.module
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.Import):
            assert all(a.name == "c3bf" or not a.name.startswith("c3bf") for a in node.names)
    assert names == {"make_model", "Obstacle", "SafetyFilter", "BatchSafetyFilter"}
    cases = _load("cases")
    for name in cases.case_names():  # every name maps to a runner
        assert callable(cases._runner(name, True))


def test_comparison_flags_slower_cases():
    ba = _load("before_after")
    old = [{"a": {"median_us": 10.0}, "b": {"median_us": 10.0}, "c": {"error": "C3BFInputError: planar only"}},
           {"a": {"median_us": 10.0}, "b": {"median_us": 12.0}, "c": {"error": "C3BFInputError: planar only"}}]
    new = [{"a": {"median_us": 12.0}, "b": {"median_us": 10.5}, "c": {"median_us": 3.0}},
           {"a": {"median_us": 12.0}, "b": {"median_us": 10.5}, "c": {"median_us": 3.0}}]
    rows = {r["case"]: r for r in ba.compare(old, new, noise=0.10)}
    assert rows["a"]["flag"] == "SLOWER" and rows["a"]["new_over_old"] == pytest.approx(1.2)
    assert rows["b"]["flag"] == "" and rows["b"]["old_median_us"] == pytest.approx(11.0)
    assert rows["b"]["spread"] == pytest.approx(2.0 / 11.0)
    assert rows["c"]["flag"] == "-" and rows["c"]["note"] == "old: C3BFInputError: planar only"
    assert rows["c"]["new_median_us"] == 3.0
    table = ba.format_comparison(list(rows.values()), "old abc123", "new", 0.10)
    lines = table.splitlines()
    assert lines[0].startswith("| case | old abc123 median_us | new median_us | new/old |")
    assert "| a | 10 | 12 | 1.20 | 0% | SLOWER |" in table
    assert "| b | 11 | 10.5 | 0.95 | 18% |  |" in table
    assert lines[-2] == "1 case(s) slower than old abc123 by more than 10%: a"
    assert lines[-1].startswith("warning: round-to-round spread up to 18%")  # b's old rounds: 10 and 12
    one_round = ba.compare(old[:1], [{**new[0], "c": old[0]["c"]}])
    assert one_round[0]["spread"] is None and one_round[2]["note"] == "both: C3BFInputError: planar only"
    quiet = ba.format_comparison(one_round, "old", "new", 0.10)
    assert "| a | 10 | 12 | 1.20 | - | SLOWER |" in quiet
    assert quiet.splitlines()[-1] == "1 case(s) slower than old by more than 10%: a"


def test_alternation_order():
    ba = _load("before_after")
    calls = []
    ba.alternate(lambda side: calls.append(side) or {}, 3)
    assert calls == ["old", "new", "new", "old", "old", "new"]


def _git_checkout() -> bool:
    return subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True).returncode == 0


@pytest.mark.skipif(not _git_checkout(), reason="needs a git checkout")
def test_before_after_rejects_an_unknown_revision(capsys):
    ba = _load("before_after")
    with pytest.raises(SystemExit) as exc:
        ba.main(["--old", "no-such-revision-xyz", "--quick"])
    assert exc.value.code == 2 and "--old: expected a commit" in capsys.readouterr().err


def _worktrees() -> str:
    return subprocess.run(["git", "-C", str(ROOT), "worktree", "list", "--porcelain"], capture_output=True,
                          text=True, check=True).stdout


@pytest.mark.skipif(not _git_checkout(), reason="needs a git checkout")
@pytest.mark.parametrize("error", [RuntimeError("boom"), KeyboardInterrupt()])
def test_temporary_worktree_is_removed_on_error(monkeypatch, error):
    ba = _load("before_after")
    seen = []

    def failing_run(tree, quick, cases):
        seen.append(tree)
        assert (tree / "src" / "c3bf").is_dir() and str(tree) in _worktrees()
        raise error

    monkeypatch.setattr(ba, "run_tree", failing_run)
    with pytest.raises(type(error)):
        ba.main(["--old", "HEAD", "--quick", "--rounds", "1", "--cases", "single/unicycle/1obs"])
    old_tree = next(t for t in seen if t != ROOT)
    assert not old_tree.exists() and not old_tree.parent.exists()
    assert str(old_tree) not in _worktrees()


@pytest.mark.skipif(not _git_checkout(), reason="needs a git checkout")
def test_a_tree_left_by_a_killed_run_is_removed_and_a_live_runs_tree_kept(tmp_path):
    import tempfile

    ba = _load("before_after")
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()  # its pid names no process now
    trees = {}
    for who, pid in (("dead", dead.pid), ("live", os.getpid())):
        tree = Path(tempfile.mkdtemp(prefix=ba.PREFIX)) / "old"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "--lock", "--reason",
                        f"{ba._REASON}{pid}", str(tree), "HEAD"], check=True, capture_output=True)
        trees[who] = tree
    try:
        removed = ba.remove_stale_trees(ROOT)
        assert trees["dead"] in removed and trees["live"] not in removed
        assert not trees["dead"].exists() and str(trees["dead"]) not in _worktrees()
        assert trees["live"].is_dir() and str(trees["live"]) in _worktrees()
    finally:
        for tree in trees.values():
            ba._remove_tree(ROOT, tree)
    assert not any(str(t) in _worktrees() for t in trees.values())


@pytest.mark.skipif(not _git_checkout(), reason="needs a git checkout")
def test_before_after_end_to_end_against_head():
    proc = subprocess.Popen([sys.executable, str(BENCHMARKS / "before_after.py"), "--old", "HEAD", "--quick",
                             "--rounds", "1", "--cases", "single/unicycle/1obs", "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        stdout, stderr = proc.communicate(timeout=900)  # the temporary tree compiles the kernels
    finally:
        if proc.poll() is None:  # SIGTERM first: the script removes its tree (SIGKILL would leave it)
            proc.terminate()
            proc.communicate(timeout=60)
    assert proc.returncode in (0, 1), stderr  # 1 = flagged slower: load noise, not asserted
    out = json.loads(stdout, parse_constant=_reject_constant)
    (row,) = out["rows"]
    assert row["case"] == "single/unicycle/1obs" and row["old_median_us"] > 0 and row["new_median_us"] > 0
    old_tree = Path(out["old_tree"])
    assert old_tree != ROOT and not old_tree.exists() and not old_tree.parent.exists()
    assert out["old_tree"] not in _worktrees()


@pytest.mark.skipif(not _git_checkout(), reason="needs a git checkout")
@pytest.mark.parametrize("sig", ["SIGTERM", "SIGINT", "SIGHUP"])
def test_before_after_removes_its_worktree_when_interrupted(sig):
    import signal

    proc = subprocess.Popen([sys.executable, str(BENCHMARKS / "before_after.py"), "--old", "HEAD", "--rounds", "1",
                             "--cases", "single/quadrotor/10cyl-projection"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stderr.readline()
        assert line.startswith("old tree: "), line
        old_tree = Path(line.split(": ", 1)[1].split(" (")[0])
        assert old_tree.is_dir() and str(old_tree) in _worktrees()
        proc.send_signal(getattr(signal, sig))
        proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            ba = _load("before_after")
            ba._remove_tree(ROOT, old_tree)  # killed before its clean-up ran
    assert proc.returncode != 0
    assert not old_tree.exists() and not old_tree.parent.exists()
    assert str(old_tree) not in _worktrees()


def test_cvxpy_baseline_keeps_the_finite_half_of_partial_bounds():
    pytest.importorskip("cvxpy")
    from c3bf.filter import SafetyFilter
    from c3bf.models import make_model

    model = make_model("point2d")
    filt = SafetyFilter(model, "c3bf", u_min=[-1.0, -np.inf], u_max=[np.inf, 1.0])
    prob, set_values, u = bench._cvxpy_problem(filt, 1)
    set_values((np.zeros((1, 2)), np.array([-1.0]), np.array([-5.0, 5.0])))  # the row always holds
    prob.solve()
    np.testing.assert_allclose(u.value, [-1.0, 1.0], atol=1e-4)


def test_targets_report_the_array_api_against_cvxpy_too():
    recs = [_rec("unicycle/1obs", "c3bf", 2.0), _rec("unicycle/1obs", "c3bf-arrays", 1.0),
            _rec("unicycle/1obs", "cvxpy", 400.0)]
    got = {t["case"]: t for t in bench.targets(recs)}
    assert got["unicycle/1obs: speed-up vs cvxpy solve"]["result"] == "FAIL"  # 200x
    arr = got["unicycle/1obs: speed-up vs cvxpy solve (array API)"]
    assert arr["result"] == "pass" and arr["measured"] == pytest.approx(400.0)
    out = bench.finish_records(recs)
    assert next(r for r in out if r["impl"] == "c3bf-arrays")["speed_up_vs_cvxpy"] == pytest.approx(400.0)
