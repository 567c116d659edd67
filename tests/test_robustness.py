"""Tests of the robustness campaign (c3bf.study.robustness, ``c3bf robustness``)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from c3bf.cli import main
from c3bf.errors import C3BFInputError
from c3bf.study.generators import generate_sample
from c3bf.study.robustness import (
    KNOBS,
    knob_settings,
    mcnemar_exact,
    read_rows,
    run_rows,
    run_sample,
    sample_scenario,
    summarize_robustness,
    write_rows,
)


def test_knob_settings_grid():
    s = knob_settings("unicycle")
    assert s[0] == ("none", 0.0, {})
    names = {k for k, _v, _rl in s}
    assert "l_ratio" in names and "wheelbase_ratio" not in names
    assert "wheelbase_ratio" in {k for k, _v, _rl in knob_settings("bicycle")}
    for k, v, rl in s[1:]:
        assert rl and rl.get(KNOBS[k].key or k) == v  # every non-ideal point sets its knob
    fd = [rl for k, _v, rl in s if k == "obstacle_velocity_fd"]
    assert fd and all(rl["obstacle_velocity"] == "difference" for rl in fd)
    quick = knob_settings("unicycle", ["latency", "control_rate"], quick=True)
    assert quick == [("none", 0.0, {}), ("latency", 2.0, {"latency": 2}), ("control_rate", 5.0, {"control_rate": 5.0})]
    with pytest.raises(C3BFInputError, match="wheelbase_ratio applies to"):
        knob_settings("unicycle", ["wheelbase_ratio"])
    with pytest.raises(C3BFInputError, match="unknown knob 'wind'"):
        knob_settings("unicycle", ["wind"])


def test_sample_scenario_is_the_encounter():
    s = generate_sample("unicycle", 3, 1)
    sc = sample_scenario(s, "hocbf", gamma=0.5, margin=0.02)
    assert np.array_equal(sc.agents[0].state, s.x0) and np.array_equal(sc.agents[0].reference.goal, s.goal)
    assert sc.agents[0].filter.barrier == "hocbf" and sc.agents[0].filter.margin == 0.02
    assert len(sc.obstacles) == s.n_obstacles and sc.control_rate == 20.0
    assert sc.duration == pytest.approx(s.horizon_s, abs=0.05)


def test_a_knob_changes_the_runs_outcome():
    """The campaign passes the knob to the run: heavy latency changes the clearance of the same encounter."""
    s = generate_sample("unicycle", 0, 1)
    ideal = run_sample(s, "c3bf", "ideal", {}, max_duration=8.0)
    late = run_sample(s, "c3bf", "ideal", {"latency": 4}, max_duration=8.0)
    assert ideal["min_clearance_m"] != late["min_clearance_m"]
    again = run_sample(s, "c3bf", "ideal", {"latency": 4}, max_duration=8.0)
    assert again == late


def test_mcnemar_exact_values():
    assert mcnemar_exact(0, 0) == 1.0 and mcnemar_exact(3, 3) == 1.0
    assert mcnemar_exact(0, 5) == pytest.approx(2 * 0.5**5)
    # b = 1, c = 7: 2 * (C(8,0) + C(8,1)) / 2^8
    assert mcnemar_exact(1, 7) == pytest.approx(2 * (1 + 8) / 256)
    assert mcnemar_exact(7, 1) == mcnemar_exact(1, 7)


def test_summary_counts_discordant_pairs():
    rows = []
    outcomes = {"c3bf": [0, 0, 1, 0, 1], "hocbf": [1, 1, 1, 0, 0]}
    for b, cs in outcomes.items():
        for i, c in enumerate(cs):
            rows.append({"sample": i, "knob": "latency", "value": 1.0, "gamma": 1.0, "margin_m": 0.0, "barrier": b,
                         "collided": bool(c), "reached_goal": not c, "min_clearance_m": -0.1 if c else 0.1,
                         "aborted": False})
    s = summarize_robustness(rows, ("c3bf", "hocbf"))
    rate = {r["barrier"]: r for r in s["rates"]}
    assert rate["c3bf"]["collided"]["k"] == 2 and rate["hocbf"]["collided"]["k"] == 3
    assert rate["hocbf"]["collided"]["lo"] < 0.6 < rate["hocbf"]["collided"]["hi"]
    (t,) = s["mcnemar"]
    assert (t["only_reference_crashed"], t["only_baseline_crashed"], t["pairs"]) == (1, 2, 5)
    assert t["p_value"] == pytest.approx(mcnemar_exact(1, 2))
    assert "new_crashes" not in rate["c3bf"]  # no ideal setting to compare with
    # with an ideal setting: new crashes count only the samples that were safe there
    ideal = [dict(r, knob="none", value=0.0, collided=(r["sample"] == 2), reached_goal=True) for r in rows]
    s = summarize_robustness(ideal + rows, ("c3bf", "hocbf"))
    late = {r["barrier"]: r for r in s["rates"] if r["knob"] == "latency"}
    assert (late["c3bf"]["new_crashes"]["k"], late["c3bf"]["new_crashes"]["n"]) == (1, 4)  # sample 4 is new
    assert (late["hocbf"]["new_crashes"]["k"], late["hocbf"]["new_crashes"]["n"]) == (2, 4)  # samples 0 and 1


def _tiny(**kw):
    args = dict(model="unicycle", plant="ideal", barriers=("c3bf", "hocbf"), samples=2, seed=4,
                knobs=["latency", "position_noise"], quick=True, max_duration=4.0)
    args.update(kw)
    return run_rows(**args)


def test_csv_is_deterministic_and_independent_of_jobs(tmp_path):
    a = _tiny(jobs=1)
    b = _tiny(jobs=2, chunk_size=1)
    write_rows(a, tmp_path / "a.csv")
    write_rows(b, tmp_path / "b.csv")
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
    back = read_rows(tmp_path / "a.csv")
    assert len(back) == len(a) == 2 * 3 * 2
    assert [r["barrier"] for r in back[:4]] == ["c3bf", "hocbf", "c3bf", "hocbf"]
    assert back[0]["knob"] == "none" and back[2]["knob"] == "latency" and back[2]["value"] == 2.0
    assert back[4]["knob"] == "position_noise" and back[6]["sample"] == 1
    assert all(isinstance(r["collided"], bool) for r in back)
    assert math.isclose(back[1]["min_clearance_m"], a[1]["min_clearance_m"], rel_tol=1e-8)


@pytest.mark.slow
def test_ray_gives_the_same_csv(tmp_path):
    pytest.importorskip("ray", reason="ray is not installed (extra 'ray')")
    local = _tiny(samples=1, jobs=1)
    remote = _tiny(samples=1, jobs=1, executor="ray")
    write_rows(local, tmp_path / "local.csv")
    write_rows(remote, tmp_path / "ray.csv")
    assert (tmp_path / "local.csv").read_bytes() == (tmp_path / "ray.csv").read_bytes()


def test_cli_writes_the_campaign(tmp_path, capsys):
    out = tmp_path / "rb"
    rc = main(["robustness", "--samples", "1", "--knobs", "latency", "--quick", "--barriers", "c3bf,hocbf",
               "--max-duration", "3", "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "McNemar p c3bf vs hocbf" in text
    man = json.loads((out / "manifest.json").read_text())
    assert man["status"] == "complete"
    listed = {f["path"] for f in man["files"]}
    assert {"runs.csv", "summary.json", "summary.md"} <= listed
    summary = json.loads((out / "summary.json").read_text())
    assert summary["meta"]["plant"] == "ideal" and len(summary["rates"]) == 4
    pytest.importorskip("matplotlib", reason="matplotlib is not installed (extra 'viz')")
    assert "robustness.png" in listed and (out / "robustness.png").stat().st_size > 1000


def test_cli_restore_mode(tmp_path):
    out = tmp_path / "rs"
    rc = main(["robustness", "--samples", "1", "--restore", "--margins", "0,0.05", "--gammas", "1",
               "--barriers", "c3bf", "--out", str(out), "--no-plots", "--max-duration", "3"])
    assert rc == 0
    rows = read_rows(out / "runs.csv")
    assert [(r["knob"], r["margin_m"]) for r in rows] == [("none", 0.0), ("margin", 0.0), ("margin", 0.05)]


@pytest.mark.parametrize("argv,match", [
    (["--knobs", "wind"], "--knobs: unknown name 'wind'"),
    (["--model", "bicycle", "--knobs", "l_ratio"], "l_ratio applies to"),
    (["--model", "point2d", "--plant", "mujoco"], "expected a model with a MuJoCo robot"),
    (["--barriers", "c3bf,nope"], "--barriers: unknown name 'nope'"),
    (["--address", "auto"], "--address: expected only with --executor ray"),
    (["--restore", "--margins", "x"], "--margins: expected comma-separated numbers"),
    (["--restore", "--margins", "-0.1"], "--margins: expected a finite number >= 0"),
    (["--restore", "--gammas", "0"], "--gammas: expected a finite number > 0"),
    (["--max-duration", "-1"], "--max-duration: expected a finite number > 0"),
])
def test_cli_errors_are_one_line_before_any_work(tmp_path, capsys, argv, match):
    out = tmp_path / "never"
    rc = main(["robustness", "--samples", "1", "--out", str(out), *argv])
    err = capsys.readouterr().err
    assert rc == 2 and match in err and err.startswith("c3bf: error: ") and err.count("\n") == 1
    assert not Path(out).exists()


def test_cli_argparse_errors(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["robustness", "--samples", "0"])
    assert exc.value.code == 2 and "expected an integer >= 1" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["robustness", "--plant", "gazebo"])
    assert "invalid choice: 'gazebo'" in capsys.readouterr().err


def test_physics_runs_record_the_engine_contacts():
    pytest.importorskip("mujoco", reason="mujoco is not installed (extra 'physics')")
    s = generate_sample("unicycle", 0, 2)  # an obstacle twice as fast as the robot catches it from behind
    out = run_sample(s, "c3bf", "mujoco", {}, max_duration=2.0)
    assert out["collided"] and not out["reached_goal"] and out["contacts"] > 0
    assert 0.0 <= out["first_contact_s"] <= 2.0
    ideal = run_sample(s, "c3bf", "ideal", {}, max_duration=2.0)
    assert ideal["contacts"] == 0 and math.isnan(ideal["first_contact_s"])


def test_jobs_are_taken_as_given():
    from c3bf.study.robustness import _check

    assert _check("unicycle", "ideal", 3, 1, "local", ("c3bf",))[0] == 1
    assert _check("unicycle", "ideal", 3, 3, "local", ("c3bf",))[0] == 3
    assert _check("unicycle", "ideal", 3, None, "local", ("c3bf",))[0] >= 1
    with pytest.raises(C3BFInputError, match="--jobs"):
        _check("unicycle", "ideal", 3, 0, "local", ("c3bf",))
