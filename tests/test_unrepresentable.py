"""Issue 9 item 6: obstacles a barrier cannot represent are flagged, warned about or refused.

* ``c3bf`` on a finite cylinder sees it as its enclosing sphere: ``info.flags`` says
  ``"enclosed"`` on every call, one ``UserWarning`` per filter, ``metrics.json`` lists it;
* ``c3bf-projection`` on a planar model is refused at construction;
* an obstacle overlapping the robot at ``t = 0``: ``metrics["started_inside"]`` and a
  one-line warning from ``c3bf run``.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

import c3bf
from c3bf import C3BFInputError, Obstacle, SafetyFilter
from c3bf.batch import BatchSafetyFilter
from c3bf.cli import main
from c3bf.scenarios import load_scenario
from c3bf.sim import simulate
from c3bf.sim.metrics import compute_metrics

POLE = Obstacle([3.0, 0.0, 1.0], radius=0.1, axis=[0.0, 0.0, 1.0], height=3.0, name="pole")
BALL = Obstacle([0.0, 3.0, 1.0], radius=0.2, name="ball")


def _quad_state():
    x = np.zeros(12)
    x[2], x[3] = 1.0, 1.0
    return x


@pytest.mark.parametrize("model_name", ["quadrotor", "point3d"])
@pytest.mark.parametrize("barrier", ["c3bf", "c3bf-horizon"])
def test_enclosed_cylinder_is_flagged_on_both_paths(model_name, barrier):
    model = c3bf.make_model(model_name)
    x = _quad_state() if model_name == "quadrotor" else np.array([0.0, 0.0, 1.0, 1.0, 0.0, 0.0])
    u_ref = 0.5 * (model.u_min + model.u_max)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        filt = SafetyFilter(model, barrier)
        for call in (filt, filt.call_reference):
            _, info = call(x, u_ref, [POLE, BALL])
            assert "enclosed" in info.flags[0], info.flags
            assert "enclosed" not in info.flags[1]


def test_projection_barrier_does_not_enclose():
    model = c3bf.make_model("quadrotor")
    filt = SafetyFilter(model, "c3bf-projection")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "enclosed" warning either
        for call in (filt, filt.call_reference):
            _, info = call(_quad_state(), model.u_max * 0.3, [POLE, BALL])
            assert all("enclosed" not in f for f in info.flags)


@pytest.mark.parametrize("first", ["fast", "reference"])
def test_enclosed_warning_once_per_filter(first):
    model = c3bf.make_model("quadrotor")
    filt = SafetyFilter(model, "c3bf")
    calls = [filt, filt.call_reference] if first == "fast" else [filt.call_reference, filt]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for _ in range(3):
            for call in calls:
                call(_quad_state(), model.u_max * 0.3, [POLE])
    msgs = [str(w.message) for w in caught if "enclosing it" in str(w.message)]
    assert len(msgs) == 1, msgs
    assert "'c3bf'" in msgs[0] and "pole" in msgs[0] and "c3bf-projection" in msgs[0]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        SafetyFilter(model, "c3bf")(_quad_state(), model.u_max * 0.3, [POLE])  # a new filter warns again
    assert sum("enclosing it" in str(w.message) for w in caught) == 1


@pytest.mark.parametrize("model_name", ["unicycle", "bicycle", "bicycle-steer", "point2d"])
@pytest.mark.parametrize("cls", [SafetyFilter, BatchSafetyFilter])
def test_projection_barrier_refused_on_planar_models(model_name, cls):
    with pytest.raises(C3BFInputError, match=r"'c3bf-projection' expected a model with a 3D workspace.*use 'c3bf'"):
        cls(c3bf.make_model(model_name), "c3bf-projection")


_INSIDE = """
name = "inside"
description = "The robot starts overlapping a box (issue 9 item 6)."
duration = 0.5
dt = 0.01
control_rate = 20.0

[robot]
model = "unicycle"
state = [0.0, 0.0, 0.0, 0.15, 0.0]

[reference]
type = "goal"
goal = [4.0, 0.0]
speed = 0.15

[filter]
barrier = "c3bf"

[[obstacles]]
name = "box"
shape = "circle"
center = [%s, 0.0]
radius = 0.25
"""


def _scenario(tmp_path, x_box):
    path = tmp_path / f"inside_{x_box}.toml"
    path.write_text(_INSIDE % x_box)
    return path


def test_started_inside_in_metrics(tmp_path):
    inside = compute_metrics(simulate(load_scenario(_scenario(tmp_path, 0.2))))
    assert inside["started_inside"] == ["box"] and inside["agents"][0]["started_inside"] == ["box"]
    clear = compute_metrics(simulate(load_scenario(_scenario(tmp_path, 2.0))))
    assert clear["started_inside"] == []


def test_enclosed_in_metrics_and_cli(tmp_path, capsys):
    sc = load_scenario("quadrotor_pole")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = compute_metrics(simulate(sc, barrier="c3bf", duration=0.1))
        assert m["enclosed_obstacles"] == ["pole"]
        assert compute_metrics(simulate(sc, duration=0.1))["enclosed_obstacles"] == []  # c3bf-projection
    assert main(["run", "quadrotor_pole", "--barrier", "c3bf", "--out", str(tmp_path / "p"), "--no-plots"]) == 0
    err = capsys.readouterr().err
    assert "c3bf: warning: barrier 'c3bf' sees the cylinder pole" in err
    saved = json.loads((tmp_path / "p" / "metrics.json").read_text())
    assert saved["enclosed_obstacles"] == ["pole"]
    assert any("enclosing it" in w for w in saved["warnings"])


def test_started_inside_cli_warning(tmp_path, capsys):
    assert main(["run", str(_scenario(tmp_path, 0.2)), "--out", str(tmp_path / "o"), "--no-plots"]) == 0
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if "t = 0" in ln]
    assert lines == ["c3bf: warning: the robot overlaps box at t = 0: no barrier guarantee holds from the start "
                     "(metrics.json: started_inside)"]
    assert main(["run", str(_scenario(tmp_path, 2.0)), "--out", str(tmp_path / "c"), "--no-plots"]) == 0
    assert "t = 0" not in capsys.readouterr().err
