"""Monte-Carlo comparison: generators, the batch simulator under compare, statistics, determinism, claims."""

from __future__ import annotations

import csv
import importlib.util
import json
import math
import warnings

import numpy as np
import pytest

from c3bf.errors import C3BFInputError
from c3bf.study.compare import CRASH_CLEARANCE, RUN_COLUMNS, run_compare, run_rows, simulate_samples
from c3bf.study.generators import MODEL_SPECS, generate_sample, generate_samples, sample_rng
from c3bf.study.stats import bootstrap_interval, wilson_interval

FAST_TOWARD = dict(approach="toward", speed_ratio=(1.5, 2.0), n_obstacles=(1, 3))


def _norm(rows):
    """Rows with NaN replaced by None (NaN != NaN would make equal rows compare unequal)."""
    return [{k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()} for r in rows]


# ------------------------------------------------------------------ generators
def test_sample_is_independent_of_chunking():
    a = generate_samples("unicycle", 7, range(10))
    b = [generate_sample("unicycle", 7, i) for i in (9, 3, 0)]
    for s in b:
        t = a[s.index]
        assert np.array_equal(s.x0, t.x0) and np.array_equal(s.centers, t.centers)
        assert np.array_equal(s.velocities, t.velocities) and s.approach == t.approach
    # sample_rng(i) is the i-th child of SeedSequence(seed).spawn
    child = np.random.SeedSequence(7).spawn(4)[3]
    assert np.random.default_rng(child).random() == sample_rng(7, 3).random()


@pytest.mark.parametrize("model", sorted(MODEL_SPECS))
def test_generator_ranges_and_start_flags(model):
    S = generate_samples(model, 3, 60)
    assert all(1 <= s.n_obstacles <= 20 for s in S)
    ratios = [s.max_obstacle_speed / s.v_ref for s in S]
    assert max(ratios) > 1.0 and min(ratios) == 0.0  # faster than the robot, and static
    assert {s.approach for s in S} == {"static", "toward", "across", "along", "mixed"}
    for s in S:
        assert s.start_safe_all == (all(s.start_safe.values()) and s.start_clearance > 0)
        assert set(s.start_safe) == {"c3bf", "hocbf", "ho-sqrt", "ellipse"}
    assert 0 < sum(s.start_safe_all for s in S) < len(S)


def test_generator_rejects_bad_input():
    with pytest.raises(C3BFInputError, match="expected a model among"):
        generate_sample("quadrotor", 0, 0)
    with pytest.raises(C3BFInputError, match="approach"):
        generate_sample("unicycle", 0, 0, approach="sideways")
    with pytest.raises(C3BFInputError, match="n_obstacles"):
        generate_sample("unicycle", 0, 0, n_obstacles=(0, 3))


# ------------------------------------------------------- compare's simulation
def test_compare_runs_each_sample_as_alone():
    """Padding by masks, per-sample horizons, crash stop: a sample's run does not depend on its chunk."""
    samples = generate_samples("unicycle", 3, 12)
    counts = {s.n_obstacles for s in samples}
    assert len(counts) > 2  # the chunk really is padded
    batch = simulate_samples("unicycle", "c3bf", samples)
    assert set(batch.steps.tolist()) != {batch.steps.max()}  # rows stopped at different times
    for i in (0, 5, 11):
        alone = simulate_samples("unicycle", "c3bf", samples[i : i + 1])
        assert batch.steps[i] == alone.steps[0] <= math.ceil(samples[i].horizon_s / 0.05)
        np.testing.assert_array_equal(batch.final_state[i], alone.final_state[0])
        assert batch.min_clearance[i] == alone.min_clearance[0]
    assert np.array_equal(batch.crashed, batch.min_clearance < CRASH_CLEARANCE)


@pytest.mark.parametrize("barrier", ["hocbf", "ho-sqrt", "ellipse"])
@pytest.mark.parametrize("bare", [False, True])
def test_every_barrier_runs_each_padded_sample_as_alone(barrier, bare):
    """The masks hold for every default barrier, with and without the study's limit rows and margin."""
    samples = generate_samples("unicycle", 3, 8, approach="toward", speed_ratio=(0.5, 1.5))
    assert len({s.n_obstacles for s in samples}) > 2
    batch = simulate_samples("unicycle", barrier, samples, bare=bare)
    for i in (0, 3, 7):
        alone = simulate_samples("unicycle", barrier, samples[i : i + 1], bare=bare)
        assert batch.steps[i] == alone.steps[0] and batch.infeasible_steps[i] == alone.infeasible_steps[0]
        np.testing.assert_array_equal(batch.final_state[i], alone.final_state[0])
        assert batch.min_clearance[i] == alone.min_clearance[0]


def test_a_far_obstacle_is_not_neutral_padding_for_the_cone():
    """Why compare pads with masks: a C3BF cone ignores distance, so an obstacle 1 km straight ahead
    steers the robot, while the same entry masked changes nothing (the run equals the obstacle-free one)."""
    from c3bf.sim.batch import BatchSimulator

    sim = BatchSimulator("unicycle", "c3bf", control_dt=0.05, substeps=2, duration=3.0)
    x0 = np.array([[0.0, 0.0, 0.0, 0.1, 0.0]])
    goal = np.array([[3.0, 0.3]])
    far = dict(centers=np.array([[[1000.0, 100.0]]]), velocities=np.zeros((1, 1, 2)), radii=np.array([[0.3]]))
    free = sim.run(x0, goal, np.zeros((1, 0, 2)), np.zeros((1, 0, 2)), np.zeros((1, 0)))
    padded = sim.run(x0, goal, **far)
    masked = sim.run(x0, goal, **far, mask=np.zeros((1, 1), dtype=bool))
    assert padded.modified_steps[0] > 0 and not np.array_equal(padded.final_state, free.final_state)
    assert masked.modified_steps[0] == 0
    np.testing.assert_array_equal(masked.final_state, free.final_state)


@pytest.mark.skipif(importlib.util.find_spec("numba") is None, reason="numba (extra 'fast') is not installed")
@pytest.mark.parametrize("model", sorted(MODEL_SPECS))
def test_compare_runs_on_the_compiled_batched_path(model):
    """Every default barrier of compare, limits on or bare, and the reference runs use the compiled loop."""
    from c3bf.study.compare import DEFAULT_BARRIERS

    samples = generate_samples(model, 2, 2)
    for bare in (False, True):
        for b in DEFAULT_BARRIERS + (None,):
            res = simulate_samples(model, b, samples, bare=bare, with_obstacles=b is not None)
            assert res.meta["backend"] == "numba", (model, b, bare)


def test_default_chunking_does_not_change_the_rows():
    from c3bf.study.compare import DEFAULT_CHUNK, MAX_CHUNK, auto_chunk

    assert auto_chunk(200, 1) == 200 and auto_chunk(10, 1) == DEFAULT_CHUNK and auto_chunk(10**6, 1) == MAX_CHUNK
    assert auto_chunk(800, 2) == 100  # a few tasks per worker
    kw = dict(model="unicycle", barriers=("c3bf",), samples=5, seed=2)
    assert _norm(run_rows(**kw, jobs=1)) == _norm(run_rows(**kw, jobs=1, chunk_size=2))
    with pytest.raises(C3BFInputError, match="chunk_size"):
        run_rows(**kw, jobs=1, chunk_size=0)


# ---------------------------------------------------------------------- stats
def _wilson_by_hand(k, n, z=1.959963984540054):
    """The Wilson score interval written out (independent of scipy)."""
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return centre - half, centre + half


def test_wilson_interval_known_values():
    # textbook values (Wilson 1927; Newcombe 1998, Table I): 0/20, 50/100, 81/263, 15/148
    for k, n, lo, hi in [(0, 20, 0.0, 0.1611), (50, 100, 0.4038, 0.5962), (81, 263, 0.2553, 0.3662),
                         (15, 148, 0.0624, 0.1605)]:
        p, a, b = wilson_interval(k, n)
        assert p == k / n
        assert a == pytest.approx(lo, abs=6e-5) and b == pytest.approx(hi, abs=6e-5)
    # closed forms at the ends: k = 0 -> [0, z^2/(n+z^2)], k = n -> [n/(n+z^2), 1]
    z2 = 1.959963984540054**2
    for n in (1, 7, 40, 1000):
        assert wilson_interval(0, n)[1:] == pytest.approx((0.0, z2 / (n + z2)), abs=1e-12)
        assert wilson_interval(n, n)[1:] == pytest.approx((n / (n + z2), 1.0), abs=1e-12)
    for k, n in [(3, 10), (1, 1000), (500, 1000), (999, 1000), (17, 31)]:
        assert wilson_interval(k, n)[1:] == pytest.approx(_wilson_by_hand(k, n), abs=1e-12)
    # another z gives another level: z = 1 is the 68.27 % interval
    assert wilson_interval(7, 20, z=1.0)[1:] == pytest.approx(_wilson_by_hand(7, 20, 1.0), abs=1e-12)
    p, lo, hi = wilson_interval(0, 0)
    assert math.isnan(p) and (lo, hi) == (0.0, 1.0)


@pytest.mark.parametrize("k, n", [(5, 3), (-1, 3), (True, 3), (1.5, 3), ("2", 3)])
def test_wilson_interval_rejects_bad_counts(k, n):
    with pytest.raises(C3BFInputError, match="wilson_interval"):
        wilson_interval(k, n)


def test_bootstrap_mean_interval_matches_the_normal_approximation():
    """For n = 400 normal values the percentile interval of the mean is close to mean +- 1.96 s / sqrt(n)."""
    x = np.random.default_rng(0).normal(3.0, 2.0, size=400)
    est, lo, hi = bootstrap_interval(x, "mean", seed=3)
    half = 1.959964 * x.std(ddof=1) / math.sqrt(x.size)
    assert est == pytest.approx(x.mean(), abs=1e-12)
    assert lo == pytest.approx(x.mean() - half, rel=0, abs=0.1 * half)
    assert hi == pytest.approx(x.mean() + half, rel=0, abs=0.1 * half)
    # a lower level gives a narrower interval; the 50 % one is about +-0.674 s / sqrt(n)
    _, lo50, hi50 = bootstrap_interval(x, "mean", seed=3, level=0.5)
    assert (hi50 - lo50) == pytest.approx(2 * 0.6745 * x.std(ddof=1) / math.sqrt(x.size), rel=0.15)


def test_bootstrap_is_seeded_and_quantile_interval_is_the_right_one():
    x = np.random.default_rng(0).exponential(size=200)
    a = bootstrap_interval(x, "mean", seed=3)
    assert a == bootstrap_interval(x, "mean", seed=3)
    assert a != bootstrap_interval(x, "mean", seed=4)
    # percentile (not basic/reflected) interval: for this right-skewed sample it reaches further up than down
    skewed = np.random.default_rng(1).lognormal(0.0, 1.5, size=100)
    e, lo, hi = bootstrap_interval(skewed, "mean", seed=3)
    assert hi - e > 1.2 * (e - lo)
    est, lo, hi = bootstrap_interval(x, 0.25, seed=3)
    assert est == np.quantile(x, 0.25)
    # a quantile's percentile interval lies between order statistics around rank n q +- 1.96 sqrt(n q (1-q))
    s = np.sort(x)
    spread = 1.96 * math.sqrt(200 * 0.25 * 0.75)
    assert s[int(50 - 1.5 * spread)] < lo < est < hi < s[int(50 + 1.5 * spread)]


def test_bootstrap_edge_cases_and_bad_input():
    assert all(math.isnan(v) for v in bootstrap_interval([], "mean"))
    assert all(math.isnan(v) for v in bootstrap_interval([np.nan, np.inf], "mean"))
    assert bootstrap_interval([2.5], "mean") == (2.5, 2.5, 2.5)
    assert bootstrap_interval([1.0, 1.0, 1.0], 0.5) == (1.0, 1.0, 1.0)
    assert bootstrap_interval([1.0, np.nan, 3.0, 2.0], "mean", seed=1)[0] == 2.0  # NaN dropped
    for stat in (0.0, 1.0, "median", True):
        with pytest.raises(C3BFInputError, match="bootstrap_interval stat"):
            bootstrap_interval([1.0, 2.0], stat)
    with pytest.raises(C3BFInputError, match="level"):
        bootstrap_interval([1.0, 2.0], "mean", level=95)


# ------------------------------------------------------------- run_compare
def test_run_compare_outputs(tmp_path):
    text = run_compare(
        model="unicycle", barriers=("c3bf", "hocbf"), samples=8, seed=2, jobs=1, executor="local",
        address=None, out_dir=tmp_path, progress=False, chunk_size=4,
    )
    assert "collision" in text and "c3bf" in text
    with (tmp_path / "runs.csv").open() as fh:
        reader = csv.DictReader(fh)
        cols = reader.fieldnames
        rows = list(reader)
    for c in RUN_COLUMNS + ("n_obstacles", "max_obstacle_speed_mps", "approach", "start_safe_all"):
        assert c in cols
    assert len(rows) == 16
    assert [(int(r["sample"]), r["barrier"]) for r in rows] == [(i, b) for i in range(8) for b in ("c3bf", "hocbf")]
    summ = json.loads((tmp_path / "summary.json").read_text())["summary"]
    assert {s["split"] for s in summ} == {"all", "start safe", "start unsafe"}
    for rec in summ:
        for key in ("collided", "crashed", "any_infeasible", "reached_goal"):
            v = rec[key]
            assert 0.0 <= v["lo"] <= 1.0 and 0.0 <= v["hi"] <= 1.0
            if v["n"]:
                assert v["lo"] <= v["est"] <= v["hi"]
        for key in ("infeasible_step_frac", "time_to_goal_s", "path_length_ratio", "min_clearance_q50"):
            v = rec[key]
            if v["est"] is not None:
                assert v["lo"] <= v["est"] <= v["hi"]
    assert (tmp_path / "summary.md").exists()
    if importlib.util.find_spec("matplotlib"):
        assert (tmp_path / "rates_vs_speed_ratio.png").exists() and (tmp_path / "clearance_hist.png").exists()


def test_same_seed_same_rows_for_any_jobs_and_chunks():
    kw = dict(model="point2d", barriers=("c3bf", "ho-sqrt"), samples=6, seed=4)
    one = _norm(run_rows(**kw, jobs=1, chunk_size=3))
    two = _norm(run_rows(**kw, jobs=2, chunk_size=3))
    other_chunks = _norm(run_rows(**kw, jobs=1, chunk_size=6))
    assert one == two
    assert one == other_chunks


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray is an optional extra")
def test_ray_executor_gives_the_same_rows():
    # the paper's filter (bare: the compiled path); the executor is what is tested here
    kw = dict(model="point2d", barriers=("c3bf",), samples=4, seed=4, chunk_size=2, bare=True)
    assert _norm(run_rows(**kw, jobs=2, executor="ray")) == _norm(run_rows(**kw, jobs=1))


def test_run_compare_rejects_bad_input(tmp_path):
    with pytest.raises(C3BFInputError, match="--model"):
        run_rows(model="boat", samples=2)
    with pytest.raises(C3BFInputError, match="--samples"):
        run_rows(samples=0)
    with pytest.raises(C3BFInputError, match="unknown barrier"):
        run_rows(barriers=("c3bf", "cone"), samples=2)
    with pytest.raises(C3BFInputError, match="--executor"):
        run_rows(samples=2, executor="dask")


def test_sweep_writes_csv(tmp_path):
    from c3bf.study.sweep import SWEEP_COLUMNS, sweep

    recs = sweep("point2d", gammas=(0.5, 2.0), margins=(0.0, 0.05), samples=4, seed=0, barriers=("c3bf",),
                 jobs=1, out_dir=tmp_path, plot=False)
    assert [(r["gamma"], r["margin_m"]) for r in recs] == [(0.5, 0.0), (0.5, 0.05), (2.0, 0.0), (2.0, 0.05)]
    with (tmp_path / "sweep.csv").open() as fh:
        reader = csv.DictReader(fh)
        assert tuple(reader.fieldnames) == SWEEP_COLUMNS
        assert len(list(reader)) == 4
    for r in recs:
        assert 0.0 <= r["collision_lo"] <= r["collision_rate"] <= r["collision_hi"] <= 1.0
    with pytest.raises(C3BFInputError, match="gammas"):
        sweep("point2d", gammas=(0.0,), margins=(0.0,), samples=2, out_dir=tmp_path)


# -------------------------------------------------------------------- claims
#: zero-order hold at 20 Hz lets a run that slides along h = 0 dip a few micrometres into the
#: inflated circle (continuous-time invariance is not sampled-data invariance); measured <= 1.5e-5 m
SAMPLED_DATA_SLACK_M = 1e-4


@pytest.mark.parametrize("model", ["unicycle", "point2d"])
def test_c3bf_no_collision_when_start_safe_and_feasible(model):
    """C3BF, margin 1 cm: no overlap at all on samples that start safe and whose QP never goes infeasible."""
    rows = run_rows(model, ("c3bf",), samples=40, seed=10, jobs=2, chunk_size=20, margin=0.01)
    cert = [r for r in rows if r["start_safe_all"] and r["infeasible_steps"] == 0]
    assert len(cert) >= 8  # the claim is not vacuous
    assert not [r["sample"] for r in cert if r["collided"]]
    assert all(r["min_clearance_m"] >= 0.0 for r in cert)
    assert any(r["collided"] for r in rows if not r["start_safe_all"] or r["infeasible_steps"])  # not trivially safe


def test_c3bf_without_margin_only_grazes_by_sampling():
    """C3BF, no margin (the paper's bare filter): on certified samples the overlap never exceeds the
    sampled-data slack (tests/test_sampled.py: the default sampled-data margin removes it)."""
    rows = run_rows("unicycle", ("c3bf",), samples=40, seed=10, jobs=2, chunk_size=20, bare=True)
    cert = [r for r in rows if r["start_safe_all"] and r["infeasible_steps"] == 0]
    assert len(cert) >= 8
    assert min(r["min_clearance_m"] for r in cert) >= -SAMPLED_DATA_SLACK_M
    assert not any(r["crashed"] for r in cert)


def test_baselines_against_fast_head_on_obstacles():
    """Head-on obstacles at 1.5-2x the robot's speed (unicycle, gamma = 1, no margin, no limits).

    Only what the claims study shows (``c3bf claims``, docs/claims.md), with overlaps split by depth:

    * ho-sqrt (the paper's HO-CBF) overlaps by more than 1 um, and goes infeasible, more often than C3BF;
    * the HOCBF's "collisions" are floating-point grazes: it rides ``psi_1 = 0`` under the hold and
      overlaps by less than 1 um; deeper than that it overlaps and crashes no more often than C3BF
      (issue 12: counting grazes as collisions made it look less safe);
    * the HOCBF reaches the goal far less often (it retreats in front of the obstacle).
    """
    rows = run_rows("unicycle", ("c3bf", "hocbf", "ho-sqrt"), samples=40, seed=1, jobs=2, chunk_size=20,
                    sample_options=FAST_TOWARD, bare=True)

    def count(b: str, key: str) -> int:
        return sum(bool(r[key]) for r in rows if r["barrier"] == b)

    def deeper(b: str, depth: float) -> int:
        return sum(r["min_clearance_m"] < -depth for r in rows if r["barrier"] == b)

    um = 1e-6
    assert deeper("ho-sqrt", um) > deeper("c3bf", um)
    assert count("ho-sqrt", "any_infeasible") > count("c3bf", "any_infeasible")
    grazes = count("hocbf", "collided") - deeper("hocbf", um)
    assert grazes > deeper("hocbf", um)  # most of its overlaps are sub-micrometre
    assert deeper("hocbf", um) <= deeper("c3bf", um)
    assert count("hocbf", "crashed") <= count("c3bf", "crashed")
    assert count("hocbf", "reached_goal") < count("c3bf", "reached_goal")


@pytest.mark.parametrize("command", ["compare", "robustness"])
def test_check_run_options_names_the_study_and_the_option(command):
    """The one check of --samples/--jobs/--executor that compare and robustness share."""
    import os

    from c3bf.study.compare import check_run_options

    assert check_run_options(command, 3, None, "local") == (os.cpu_count() or 1)
    assert check_run_options(command, 3, np.int64(2), "ray") == 2
    for samples, jobs, executor, option in ((0, 1, "local", "--samples"), (True, 1, "local", "--samples"),
                                            (1, 0, "local", "--jobs"), (1, 1.0, "local", "--jobs"),
                                            (1, 1, "dask", "--executor")):
        with pytest.raises(C3BFInputError, match=f"^{command} {option}: expected"):
            check_run_options(command, samples, jobs, executor)


def test_read_rows_restores_each_cell_type(tmp_path):
    """runs.csv back: names as text, empty cells NaN, integral numbers int (the clearance stays float)."""
    from c3bf.study.compare import read_rows, write_rows

    row = {k: 0.25 for k in RUN_COLUMNS} | {"barrier": "c3bf", "approach": "toward", "sample": 3, "collided": True,
                                            "min_clearance_m": 2.0, "time_to_goal_s": math.nan, "steps": 40.0}
    back = read_rows(write_rows([row], tmp_path / "runs.csv"))[0]
    assert (back["barrier"], back["approach"]) == ("c3bf", "toward")
    assert math.isnan(back["time_to_goal_s"])
    assert (back["sample"], back["collided"], back["steps"]) == (3, 1, 40)
    assert all(type(back[k]) is int for k in ("sample", "collided", "steps"))
    assert type(back["min_clearance_m"]) is float and back["min_clearance_m"] == 2.0
    assert back["path_length_m"] == 0.25
