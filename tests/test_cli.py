"""The command line and the README's examples, run as a user would run them."""

from __future__ import annotations

import json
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
