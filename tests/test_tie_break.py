"""The tie-breaker of symmetric deadlocks (issue 9 item 2, :mod:`c3bf.filter.tie_break`)."""

from __future__ import annotations

import math
import tomllib
import warnings
from importlib import resources

import numpy as np
import pytest

import c3bf
from c3bf.errors import C3BFInputError
from c3bf.filter import tie_break as tb
from c3bf.scenarios.loader import parse_scenario
from c3bf.sim import simulate
from c3bf.sim.metrics import compute_metrics
from c3bf.study import swaps


def _head_on(barrier, tie, offset=0.0):
    """``unicycle_swap`` (two TurtleBots at 0.2 m/s) with the east robot exactly on the line (offset 0)."""
    text = resources.files("c3bf.scenarios.builtin").joinpath("unicycle_swap.toml").read_text()
    data = tomllib.loads(text)
    data["filter"]["barrier"] = barrier
    data["filter"]["tie_break"] = tie
    data["agents"][0]["state"][1] = offset
    data["agents"][0]["reference"]["goal"][1] = offset
    return data


def _metrics(data):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return compute_metrics(simulate(parse_scenario(data)))


@pytest.mark.parametrize("barrier", ["hocbf", "ho-sqrt"])
def test_exactly_head_on_turtlebots_deadlock_without_and_pass_with_the_tie_breaker(barrier):
    """Without it both stop face to face, ~1.6 m from their goals; with it both pass (keeping right) and
    arrive, with no collision."""
    off = _metrics(_head_on(barrier, False))
    assert not off["collided"] and not off["reached_goal"]
    assert all(a["final_goal_distance_m"] > 1.0 for a in off["agents"])
    on = _metrics(_head_on(barrier, True))
    assert not on["collided"] and on["min_clearance_m"] > 0
    assert on["reached_goal"], [a["final_goal_distance_m"] for a in on["agents"]]


def test_four_turtlebots_from_rest_swap_with_the_tie_breaker_only():
    """The study's 4-robot swap from rest under HOCBF: 0 of 4 arrive without it, 4 of 4 with it."""
    off = swaps.run_swap(4, "unicycle", "hocbf", False)
    on = swaps.run_swap(4, "unicycle", "hocbf", True)
    assert off["reached"] == 0 and not off["collided"]
    assert on["reached"] == 4 and not on["collided"]


def _stalled_filter(**kw):
    """A point mass at rest facing an obstacle on its line under HOCBF: the QP removes the whole reference."""
    model = c3bf.make_model("point2d")
    filt = c3bf.SafetyFilter(model, "hocbf", **kw)
    x = np.zeros(4)
    u_ref = np.array([1.0, 0.0])
    obs = [c3bf.Obstacle([0.8, 0.0], radius=0.3)]
    return filt, x, u_ref, obs


def test_stalled_step_is_rotated_clockwise_and_flagged():
    filt, x, u_ref, obs = _stalled_filter()
    u0, i0 = filt(x, u_ref, obs)
    assert i0.modified and not i0.tie_break and abs(u0[1]) < 1e-12  # stalled: no sideways part, none forward
    filt2, *_ = _stalled_filter(tie_break=True)
    u1, i1 = filt2(x, u_ref, obs)
    assert i1.tie_break and i1.modified and i1.status == "optimal"
    assert u1[1] < -0.5  # to the right of the line to the obstacle (clockwise), keep right
    assert np.all(i1.residual >= -1e-9)  # the constraint still holds
    # the same QP with the rotated reference as u_ref: the tie-breaker only changed the reference
    ang = tb.ANGLE
    rot = np.array([math.cos(ang), -math.sin(ang)])
    u2, i2 = filt(x, rot, obs)
    np.testing.assert_allclose(u1, u2, rtol=0, atol=1e-12)


def test_tie_breaker_leaves_unstalled_steps_alone():
    filt, x, u_ref, obs = _stalled_filter(tie_break=True)
    plain, *_ = _stalled_filter()
    for xs, ur, ob in [
        (x, u_ref, [c3bf.Obstacle([0.0, 3.0], radius=0.3)]),  # the filter does not act
        (np.array([0.0, 0.0, 0.5, 0.0]), u_ref, obs),  # moving faster than the stall speed (0.1 v_max)
        (x, np.array([0.0, 0.3]), obs),  # the reference keeps its progress
    ]:
        u1, i1 = filt(xs, ur, ob)
        u2, i2 = plain(xs, ur, ob)
        assert not i1.tie_break
        np.testing.assert_array_equal(u1, u2)


def test_tie_break_option_validation_and_round_trip():
    model = c3bf.make_model("unicycle")
    filt = c3bf.SafetyFilter(model, "c3bf", tie_break={"angle": 0.5, "speed": 0.03})
    assert filt.tie_break == tb.TieBreak(0.5, 0.03)
    assert filt.config.replace(gamma=2.0).tie_break == filt.tie_break  # kept by options()
    default = c3bf.SafetyFilter(model, "c3bf", tie_break=True).tie_break
    assert default.angle == tb.ANGLE and default.speed == pytest.approx(tb.STALL_FRACTION * 0.22)
    assert c3bf.SafetyFilter(model, "c3bf").tie_break is None
    for bad in ["yes", 1.0, {"angle": 0.0}, {"angle": 4.0}, {"speed": -1.0}, {"speed": math.inf}, {"spin": 1.0}]:
        with pytest.raises(C3BFInputError, match="tie_break"):
            c3bf.SafetyFilter(model, "c3bf", tie_break=bad)


def test_scenario_filter_tie_break_table():
    data = _head_on("hocbf", {"angle": 0.7})
    sc = parse_scenario(data)
    assert sc.agents[0].filter.tie_break == {"angle": 0.7}
    for bad, match in [("on", "tie_break"), ({"angle": 9.0}, "tie_break"), ({"speed": "fast"}, "tie_break")]:
        with pytest.raises(C3BFInputError, match=match):
            parse_scenario(_head_on("hocbf", bad))


def test_swap_study_prints_its_table(capsys):
    assert swaps.main(["--agents", "2", "--barriers", "ho-sqrt"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("| barrier | agents | tie-break |")
    assert out[2].startswith("| ho-sqrt | 2 | off | 0/2 |") and out[3].startswith("| ho-sqrt | 2 | on | 2/2 |")
    with pytest.raises(SystemExit):
        swaps.main(["--agents", "1"])
