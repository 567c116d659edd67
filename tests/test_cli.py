"""The command line and the README's examples, run as a user would run them."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import pytest

from c3bf.cli import main

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "c3bf", *args], capture_output=True, text=True, timeout=300)


def test_list_json_names_models_descriptions():
    out = run_cli("list", "--json")
    assert out.returncode == 0, out.stderr
    items = json.loads(out.stdout)
    assert len(items) >= 20
    assert {"name", "model", "description"} <= set(items[0])
    models = {it["model"] for it in items}
    assert {"unicycle", "bicycle", "quadrotor", "point2d", "point3d"} <= models
    assert any("fast" in it["name"] for it in items)


def test_run_json_writes_metrics_and_pictures(tmp_path):
    out = run_cli("run", "unicycle_turning", "--out", str(tmp_path), "--json")
    assert out.returncode == 0, out.stderr
    metrics = json.loads(out.stdout)
    assert metrics["collided"] is False
    on_disk = json.loads((tmp_path / "metrics.json").read_text())
    assert on_disk["min_clearance_m"] == pytest.approx(metrics["min_clearance_m"])
    for name in ("trajectory.png", "timeseries.png"):
        assert (tmp_path / name).stat().st_size > 10_000


def test_run_barrier_none_collides(tmp_path, capsys):
    rc = main(["run", "unicycle_turning", "--barrier", "none", "--out", str(tmp_path), "--json", "--no-plots"])
    assert rc == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["collided"] is True


BUILTIN = (ROOT / "src" / "c3bf" / "scenarios" / "builtin" / "unicycle_turning.toml").read_text()


@pytest.mark.parametrize(
    "content, needle",
    [
        ('name = "x"\nbogus = 1\n', "bogus"),
        (BUILTIN.replace("duration = 30.0", 'duration = "long"'), "duration"),
        (BUILTIN.replace("radius = 0.25", "radius = -0.25"), "obstacles[0].radius"),
        ("this is not toml = = =\n", "bad.toml"),
    ],
)
def test_bad_scenario_file_one_line_error_no_traceback(tmp_path, content, needle):
    bad = tmp_path / "bad.toml"
    bad.write_text(content)
    out = run_cli("run", str(bad), "--out", str(tmp_path / "o"))
    assert out.returncode == 2
    assert "Traceback" not in out.stderr
    assert out.stderr.startswith("c3bf: error:")
    assert needle in out.stderr and "bad.toml" in out.stderr


def test_unknown_scenario_name_lists_choices():
    out = run_cli("run", "no_such_scenario")
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert "unicycle_turning" in out.stderr


def test_validity_prints_table(capsys):
    assert main(["validity", "--samples", "60"]) == 0
    text = capsys.readouterr().out
    assert "c3bf" in text and "ellipse" in text and "Not a valid CBF" in text


def test_readme_python_snippet_runs():
    code = re.search(r"```python\n(.*?)```", README, re.S).group(1)
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)  # noqa: S102 - our own README
    assert namespace["info"].status == "optimal"
    assert namespace["lie"].Lg_h.shape == (2,)


def test_readme_scenario_example_runs_and_avoids(tmp_path, capsys):
    toml = re.search(r"```toml\n(.*?)```", README, re.S).group(1)
    path = tmp_path / "my-turn.toml"
    path.write_text(toml)
    assert main(["run", str(path), "--out", str(tmp_path / "o"), "--json", "--no-plots"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["collided"] is False
    assert metrics["path_length_m"] > 3.0  # it gets past the obstacle, no deadlock


def test_readme_test_command_is_what_ci_runs():
    ci = (ROOT / ".ci" / "run").read_text()
    assert "make test" in README and "make test" in ci


def test_readme_gym_snippet_runs(capsys):
    pytest.importorskip("gymnasium")
    blocks = re.findall(r"```python\n(.*?)```", README, re.S)
    code = next(b for b in blocks if "SafetyFilterWrapper" in b)
    exec(compile(code, "README.md", "exec"), {})  # noqa: S102 - our own README
    assert capsys.readouterr().out.split()[1] in ("optimal", "infeasible")


def test_sweep_cli_writes_grid(tmp_path, capsys):
    out = tmp_path / "sw"
    rc = main(["sweep", "--gammas", "0.5,2", "--margins", "0", "--samples", "4", "--barriers", "c3bf",
               "--jobs", "1", "--out", str(out), "--no-progress"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "gamma=0.5" in text and "gamma=2" in text
    assert len((out / "sweep.csv").read_text().strip().splitlines()) == 1 + 2
    assert main(["sweep", "--gammas", "x"]) == 2


def _help(capsys, *args: str) -> str:
    with pytest.raises(SystemExit) as done:
        main([*args, "--help"])
    assert done.value.code == 0
    return capsys.readouterr().out


def test_barrier_choices_come_from_the_registry(capsys):
    """A barrier registered at run time is a choice of `c3bf run --barrier` and of `compare --barriers`."""
    from c3bf.barriers import available_barriers, register_barrier
    from c3bf.barriers.base import _BARRIERS
    from c3bf.barriers.cone import CollisionConeCBF

    assert "my-test-cbf" not in available_barriers()
    assert "my-test-cbf" not in _help(capsys, "run")

    @register_barrier("my-test-cbf")
    class MyTestCBF(CollisionConeCBF):
        pass

    try:
        text = _help(capsys, "run")
        choices = re.search(r"--barrier \{([^}]*)\}", text).group(1).split(",")
        assert choices == [*available_barriers(), "none"]
        assert "my-test-cbf" in choices and "c3bf" in choices
        assert "my-test-cbf" in re.sub(r"-\s+", "-", _help(capsys, "compare"))  # argparse wraps at hyphens
    finally:
        _BARRIERS._items.pop("my-test-cbf")
    assert "my-test-cbf" not in _help(capsys, "run")


def test_model_and_scenario_choices_come_from_the_registries(capsys):
    from c3bf.scenarios.loader import scenario_names
    from c3bf.study.generators import MODEL_SPECS

    text = _help(capsys, "compare")
    models = re.search(r"--model \{([^}]*)\}", text).group(1).split(",")
    assert sorted(models) == sorted(MODEL_SPECS)
    run_help = " ".join(_help(capsys, "run").split())
    assert all(name in run_help for name in scenario_names())


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["compare", "--barriers", "c3bf,magic"], "'magic'"),
        (["compare", "--barriers", ","], "--barriers"),
        (["sweep", "--gammas", "1,nan"], "--gammas"),
        (["sweep", "--margins", ""], "--margins"),
    ],
)
def test_bad_lists_are_one_line_errors(capsys, argv, needle):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("c3bf: error:") and needle in err


@pytest.mark.parametrize("argv", [["validity", "--samples", "0"], ["validity", "--samples", "2.5"],
                                  ["compare", "--jobs", "0"], ["validity", "--seed", "-1"],
                                  ["compare", "--model", "quadrotor"]])
def test_bad_numbers_and_choices_rejected_by_the_parser(capsys, argv):
    with pytest.raises(SystemExit) as done:
        main(argv)
    assert done.value.code == 2
    assert "error: argument" in capsys.readouterr().err


@pytest.mark.parametrize("flags, tty, expected", [([], False, False), ([], True, True), (["--progress"], False, True),
                                                  (["--no-progress"], True, False)])
def test_progress_flag_default_follows_the_terminal(monkeypatch, flags, tty, expected):
    from c3bf.cli import _progress, build_parser

    monkeypatch.setattr("sys.stderr.isatty", lambda: tty)
    args = build_parser().parse_args(["compare", *flags])
    assert _progress(args) is expected


# ---------------------------------------------------------------- issue 10: outputs and one-line errors
SRC = str(ROOT / "src")


def _one_line_error(capsys, needle: str) -> str:
    err = capsys.readouterr().err
    assert err.startswith("c3bf: error:") and err.count("\n") == 1 and "Traceback" not in err, err
    assert needle in err, err
    return err


@pytest.fixture
def no_simulation(monkeypatch):
    """Make any simulation fail loudly: the refusals below must come before the work."""

    def refuse(*a, **k):
        raise AssertionError("the simulation started")

    monkeypatch.setattr("c3bf.sim.simulate", refuse)
    monkeypatch.setattr("c3bf.study.compare.run_compare", refuse)
    monkeypatch.setattr("c3bf.study.sweep.sweep", refuse)


@pytest.mark.parametrize("command", [["run", "unicycle_turning"], ["compare", "--samples", "2"],
                                     ["sweep", "--samples", "2"], ["paper", "--scenarios", "unicycle_turning"]])
def test_out_an_existing_file_is_refused_before_the_work(tmp_path, capsys, no_simulation, command):
    f = tmp_path / "afile"
    f.write_text("keep me")
    assert main([*command, "--out", str(f)]) == 2
    _one_line_error(capsys, "existing file")
    assert f.read_text() == "keep me"


def test_out_with_a_folder_named_metrics_json_is_refused_before_the_work(tmp_path, capsys, no_simulation):
    (tmp_path / "metrics.json").mkdir()
    assert main(["run", "unicycle_turning", "--out", str(tmp_path)]) == 2
    _one_line_error(capsys, "'metrics.json' inside it is a folder")


def test_out_unwritable_is_refused_before_the_work(capsys, no_simulation):
    assert main(["run", "unicycle_turning", "--out", "/proc"]) == 2
    _one_line_error(capsys, "cannot write into")


def test_second_run_into_one_out_is_refused_with_one_line(tmp_path, capsys, no_simulation):
    env = {**__import__("os").environ, "PYTHONPATH": SRC}
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\nfrom c3bf._io import RunOutput\n"
         "with RunOutput(sys.argv[1], ['c3bf', 'compare']):\n    print('held', flush=True)\n    time.sleep(120)\n",
         str(tmp_path)], env=env, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        for command in (["compare", "--samples", "2"], ["run", "unicycle_turning"], ["sweep", "--samples", "2"]):
            assert main([*command, "--out", str(tmp_path)]) == 2
            _one_line_error(capsys, f"in use by another c3bf run (pid {holder.pid})")
        assert not (tmp_path / "runs.csv").exists() and not (tmp_path / "metrics.json").exists()
    finally:
        holder.kill()
        holder.wait()


def test_run_writes_strict_json_and_a_complete_manifest_last(tmp_path, capsys, monkeypatch):
    import math

    from c3bf import _io
    from c3bf.sim import metrics as metrics_mod

    real = metrics_mod.compute_metrics

    def with_nonfinite(result):
        m = real(result)
        m["control_deviation"], m["slack_max"] = math.nan, math.inf
        return m

    monkeypatch.setattr(metrics_mod, "compute_metrics", with_nonfinite)
    assert main(["run", "unicycle_turning", "--out", str(tmp_path), "--no-plots", "--json"]) == 0

    def refuse(name):
        raise AssertionError(f"non-standard JSON {name}")

    printed = json.loads(capsys.readouterr().out, parse_constant=refuse)
    on_disk = json.loads((tmp_path / "metrics.json").read_text(), parse_constant=refuse)
    for m in (printed, on_disk):
        assert m["control_deviation"] is None and m["slack_max"] is None
        assert {"key": "control_deviation", "value": "nan"} in m["nulls"]
        assert {"key": "slack_max", "value": "inf"} in m["nulls"]
    manifest = _io.read_manifest(tmp_path)
    assert manifest["status"] == "complete" and manifest["command"][:2] == ["c3bf", "run"]
    assert [f["path"] for f in manifest["files"]] == ["metrics.json"] and _io.is_complete(tmp_path, verify=True)


def test_bench_json_is_strict(monkeypatch, capsys):
    monkeypatch.setattr("c3bf.bench.run_benchmarks", lambda quick=False: [{"case": "x", "speedup": math.nan}])
    assert main(["bench", "--json"]) == 0

    def refuse(name):
        raise AssertionError(f"non-standard JSON {name}")

    rows = json.loads(capsys.readouterr().out, parse_constant=refuse)
    assert rows == [{"case": "x", "speedup": None, "nulls": [{"key": "speedup", "value": "nan"}]}]


@pytest.mark.parametrize("name, folder", [("/abs/dir", "abs_dir"), ("../../x", "x")])
def test_scenario_name_cannot_escape_out(tmp_path, monkeypatch, capsys, name, folder):
    work = tmp_path / "a" / "b"
    work.mkdir(parents=True)
    monkeypatch.chdir(work)
    f = tmp_path / "s.toml"
    f.write_text(BUILTIN.replace('name = "unicycle_turning"', f'name = "{name}"'))
    assert main(["run", str(f), "--no-plots"]) == 0
    written = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("metrics.json"))
    assert written == [f"a/b/out/{folder}/metrics.json"]


@pytest.mark.parametrize("address, needle", [("nowhere.invalid:6379", "no Ray cluster answers"),
                                              ("127.0.0.1:1", "no Ray cluster answers"),
                                              ("not an address", "expected 'auto', 'local', HOST:PORT"),
                                              ("host:99999", "expected 'auto', 'local', HOST:PORT")])
def test_bad_cluster_address_is_one_line_before_the_work(capsys, tmp_path, no_simulation, address, needle):
    assert main(["compare", "--executor", "ray", "--address", address, "--out", str(tmp_path)]) == 2
    _one_line_error(capsys, needle)
    assert main(["compare", "--address", "127.0.0.1:1", "--out", str(tmp_path)]) == 2
    _one_line_error(capsys, "only with --executor ray")


@pytest.mark.parametrize("scenarios", [",,,", ""])
def test_paper_without_any_scenario_name_is_an_error(capsys, tmp_path, no_simulation, scenarios):
    assert main(["paper", "--scenarios", scenarios, "--out", str(tmp_path / "p")]) == 2
    _one_line_error(capsys, "--scenarios")
    assert not (tmp_path / "p").exists()


@pytest.mark.parametrize("jobs", ["-3", "0"])
def test_paper_jobs_below_one_rejected_by_the_parser(capsys, jobs):
    with pytest.raises(SystemExit) as done:
        main(["paper", "--jobs", jobs])
    assert done.value.code == 2
    assert "argument --jobs: expected an integer >= 1" in capsys.readouterr().err


def test_run_of_a_directory_says_so(capsys, tmp_path, no_simulation, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "scen").mkdir()
    for arg in ("scen", str(tmp_path)):
        assert main(["run", arg]) == 2
        _one_line_error(capsys, "is a directory")


def test_run_dev_zero_stops_at_the_size_limit(capsys, no_simulation):
    t0 = __import__("time").monotonic()
    assert main(["run", "/dev/zero"]) == 2
    _one_line_error(capsys, "at most 1,048,576 bytes")
    assert __import__("time").monotonic() - t0 < 30  # bounded read, not until memory runs out


def test_non_utf8_file_is_one_line_and_a_bom_is_accepted(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_bytes(b"\xff\xfe" + BUILTIN.encode())
    assert main(["run", str(bad), "--no-plots", "--out", str(tmp_path / "o")]) == 2
    _one_line_error(capsys, "expected UTF-8 text, got byte 0xff at offset 0")
    bom = tmp_path / "bom.toml"
    bom.write_bytes(b"\xef\xbb\xbf" + BUILTIN.replace("duration = 30.0", "duration = 0.5").encode())
    assert main(["run", str(bom), "--no-plots", "--out", str(tmp_path / "o")]) == 0


def test_long_runs_need_allow_long(tmp_path, capsys, no_simulation):
    f = tmp_path / "long.toml"
    f.write_text(BUILTIN.replace("duration = 30.0", "duration = 1e9"))
    assert main(["run", str(f), "--out", str(tmp_path / "o")]) == 2
    _one_line_error(capsys, "100,000,000,000 integration steps, more than the limit of 1,000,000")
    with pytest.raises(AssertionError, match="the simulation started"):  # the flag lets it through
        main(["run", str(f), "--out", str(tmp_path / "o"), "--allow-long"])


def test_unknown_filter_option_is_refused_also_with_barrier_none(tmp_path, capsys, no_simulation):
    f = tmp_path / "opt.toml"
    f.write_text(BUILTIN + "\n[filter.options]\nfoo = 1.0\n")
    assert main(["run", str(f), "--barrier", "none", "--out", str(tmp_path / "o")]) == 2
    _one_line_error(capsys, "filter.options.foo: expected an option of barrier")


def test_run_plant_option_reaches_the_engine(tmp_path):
    """`c3bf run --plant mujoco` runs the scenario on the MuJoCo plant and metrics.json says so."""
    pytest.importorskip("mujoco", reason="the MuJoCo plant needs the extra c3bf[physics]")
    out = tmp_path / "run"
    rc = main(["run", "unicycle_overtaking", "--plant", "mujoco", "--out", str(out), "--no-plots", "--json"])
    assert rc == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["plant"] == "mujoco"
    rc = main(["run", "unicycle_overtaking", "--plant", "ideal", "--out", str(tmp_path / "ideal"), "--no-plots"])
    assert rc == 0
    assert json.loads((tmp_path / "ideal" / "metrics.json").read_text())["plant"] == "ideal"


@pytest.mark.parametrize("command", ["compare", "sweep"])
def test_study_commands_pass_their_shared_flags_on(tmp_path, monkeypatch, command):
    """compare and sweep hand every shared flag (model, barriers, samples, seed, jobs, --out, progress,
    --bare) to the study function, plus their own (executor/address; gammas/margins)."""
    seen = {}

    def record(**kwargs):
        seen.update(kwargs)
        return [] if command == "sweep" else "summary"

    monkeypatch.setattr("c3bf.study.compare.run_compare", record)
    monkeypatch.setattr("c3bf.study.sweep.sweep", record)
    out = tmp_path / command
    own = ["--gammas", "0.5,2", "--margins", "0.1"] if command == "sweep" else ["--executor", "local"]
    assert main([command, "--model", "point2d", "--barriers", "c3bf,hocbf", "--samples", "7", "--seed", "3",
                 "--jobs", "2", "--bare", "--no-progress", "--out", str(out), *own]) == 0
    shared = {k: seen[k] for k in ("model", "barriers", "samples", "seed", "jobs", "out_dir", "progress", "bare")}
    assert shared == dict(model="point2d", barriers=("c3bf", "hocbf"), samples=7, seed=3, jobs=2, out_dir=out,
                          progress=False, bare=True)
    if command == "sweep":
        assert (seen["gammas"], seen["margins"]) == ((0.5, 2.0), (0.1,))
    else:
        assert (seen["executor"], seen["address"]) == ("local", None)
