"""Every built-in scenario on the physics plants (MuJoCo: all; PyBullet: the robots it has), and the known deviations."""

from __future__ import annotations

import dataclasses

import pytest

from c3bf.scenarios import list_scenarios, load_scenario
from c3bf.sim import simulate
from c3bf.sim.metrics import TURN_LATERAL, check_expectations, compute_metrics

try:
    import mujoco  # noqa: F401

    HAVE_MUJOCO = True
except ImportError:
    HAVE_MUJOCO = False
try:
    import pybullet  # noqa: F401

    HAVE_PYBULLET = True
except ImportError:
    HAVE_PYBULLET = False

ALL = [s.name for s in list_scenarios()]
ROBOTS = [n for n in ALL if not n.startswith("point")]  # PyBullet has no point-mass puck
#: [expect] keys that do not hold on a physics plant, and why (docs/physics.md, "Results")
SYMMETRIC = {"bicycle_braking": {"stops_short", "turns"}, "bicycle_reversing": {"reverse"}}
#: scenarios that need longer on the physics plants: rotor drag slows the Crazyflie (the ideal run
#: arrives at 12.75 s of its 13 s)
LONGER = {"quadrotor_multi": 20.0}


def _run_and_check(name: str, plant: str) -> None:
    res = simulate(name, plant=plant, duration=LONGER.get(name))
    m = compute_metrics(res)
    assert res.aborted is None, res.aborted
    assert m["plant"] == plant and not m["collided"], m["min_clearance_m"]
    for robot, c in m["contacts"].items():
        assert c["count"] == 0 and c["agree"], (robot, c)
    checks = check_expectations(m, res.meta["expect"])
    failed = {k for k, (ok, _) in checks.items() if not ok}
    assert failed == SYMMETRIC.get(name, set()), {k: checks[k][1] for k in failed}
    if name in SYMMETRIC:  # it goes round the obstacle instead (see the symmetry test below)
        assert m["agents"][0]["max_lateral_deviation_m"] > TURN_LATERAL
        assert all(m["agents"][0]["passed_obstacles"])


@pytest.mark.slow
@pytest.mark.skipif(not HAVE_MUJOCO, reason="mujoco is not installed (extra 'physics')")
@pytest.mark.parametrize("name", ALL)
def test_every_builtin_scenario_runs_on_mujoco(name):
    _run_and_check(name, "mujoco")


@pytest.mark.slow
@pytest.mark.skipif(not HAVE_PYBULLET, reason="pybullet is not installed (extra 'pybullet')")
@pytest.mark.parametrize("name", ROBOTS)
def test_every_robot_scenario_runs_on_pybullet(name):
    _run_and_check(name, "pybullet")


@pytest.mark.parametrize("name", sorted(SYMMETRIC))
def test_braking_and_reversing_hold_only_for_the_exactly_symmetric_start(name):
    """A 1 nm sideways start makes the ideal plant steer round the obstacle too: the physics engines are not to blame.

    The car starts on the obstacle's line, where ``L_g h`` has no steering
    component; any offset gives steering a component that the closed loop then
    amplifies (the symmetric braking solution is unstable), so the engines' own
    micrometre drift is enough.
    """
    sc = load_scenario(name)
    a = sc.agents[0]
    ideal = compute_metrics(simulate(sc))
    assert all(ok for ok, _ in check_expectations(ideal, sc.expect).values())
    state = list(a.state)
    state[1] += 1e-9
    moved = dataclasses.replace(sc, agents=[dataclasses.replace(a, state=tuple(state))])
    m = compute_metrics(simulate(moved))
    assert not m["collided"] and m["agents"][0]["max_lateral_deviation_m"] > TURN_LATERAL
    failed = {k for k, (ok, _) in check_expectations(m, sc.expect).items() if not ok}
    assert failed == SYMMETRIC[name]
