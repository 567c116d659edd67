"""Tests of the reference controllers (c3bf.control)."""

from __future__ import annotations

import math

import numpy as np
import pytest

import c3bf
from c3bf.control import BicycleStanley, PointMassPD, QuadrotorPD, UnicyclePD, make_reference, wrap_angle
from c3bf.scenarios import parse_scenario
from c3bf.sim import simulate
from c3bf.sim.metrics import compute_metrics

X0 = {
    "unicycle": [0.0, 0.0, 0.0, 0.0, 0.0],
    "bicycle": [0.0, 0.0, 0.0, 0.5],
    "quadrotor": [0.0, 0.0, 1.0] + [0.0] * 9,
    "point2d": [0.0, 0.0, 0.0, 0.0],
    "point3d": [0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
}
GOAL = {
    "unicycle": [1.5, 0.5],
    "bicycle": [6.0, 0.0],
    "quadrotor": [1.5, -0.5, 1.3],
    "point2d": [2.0, -1.0],
    "point3d": [2.0, -1.0, 2.0],
}
CLASSES = {"unicycle": UnicyclePD, "bicycle": BicycleStanley, "quadrotor": QuadrotorPD,
           "point2d": PointMassPD, "point3d": PointMassPD}


def _free_run(model: str, reference: dict, duration: float, rate=50.0, dt=0.004):
    sc = parse_scenario({
        "name": "free", "description": "no obstacles", "duration": duration, "dt": dt, "control_rate": rate,
        "robot": {"model": model, "state": X0[model]}, "reference": reference,
    }, "free.toml")
    return simulate(sc)


@pytest.mark.parametrize("model", sorted(X0))
def test_make_reference_picks_the_model_controller(model):
    m = c3bf.make_model(model)
    ref = make_reference(m, X0[model], {"type": "goal", "goal": GOAL[model]})
    assert type(ref) is CLASSES[model]
    u = ref(0.0, np.asarray(X0[model], dtype=float))
    assert u.shape == (m.m,) and np.all(u >= m.u_min) and np.all(u <= m.u_max)


@pytest.mark.parametrize("model", sorted(X0))
def test_reaches_goal_without_obstacles(model):
    dur = {"unicycle": 25.0, "bicycle": 20.0, "quadrotor": 10.0}.get(model, 12.0)
    rate, dt = (100.0, 0.002) if model == "quadrotor" else (50.0, 0.01)
    res = _free_run(model, {"type": "goal", "goal": GOAL[model], "tolerance": 0.05}, dur, rate, dt)
    m = compute_metrics(res)
    assert m["reached_goal"], m["final_goal_distance_m"]
    assert m["final_goal_distance_m"] < 0.05
    # no overshoot worth the name: along-track never exceeds the goal distance by more than 2 cm
    tr = res.agents[0]
    along = (tr.position - tr.position[0]) @ tr.direction
    assert along.max() <= np.linalg.norm(np.asarray(GOAL[model]) - tr.position[0]) + 0.02


@pytest.mark.parametrize("model,vel", [("unicycle", [0.1, 0.1]), ("bicycle", [1.5, 0.0]),
                                       ("quadrotor", [0.5, 0.2, 0.0]), ("point2d", [0.3, -0.4])])
def test_tracks_target_velocity(model, vel):
    rate, dt = (100.0, 0.002) if model == "quadrotor" else (50.0, 0.01)
    tr = _free_run(model, {"type": "velocity", "velocity": vel}, 8.0, rate, dt).agents[0]
    v_end = (tr.position[-1] - tr.position[-11]) / (tr.t[-1] - tr.t[-11])
    np.testing.assert_allclose(v_end, vel, atol=0.02)


def test_stanley_numbers_and_clipping():
    m = c3bf.make_model("bicycle")
    ref = BicycleStanley(m, [0.0, 0.0, 0.0, 1.0], kind="velocity", velocity=[2.0, 0.0])
    assert (ref.k_stanley, ref.softening, ref.delta_max) == (0.2, 0.5, 0.4)
    # far left of the line: steering saturates at -0.4 rad -> beta from steering_to_slip
    u = ref(0.0, np.array([0.0, 5.0, 0.0, 1.0]))
    assert u[1] == pytest.approx(float(m.steering_to_slip(-0.4)))
    # small error: the Stanley law itself, front-axle cross-track error
    x = np.array([0.0, -0.1, 0.05, 1.0])
    e = -(x[1] + m.params.l_f * math.sin(x[2]))  # right of the line is positive
    delta = -0.05 + math.atan2(0.2 * e, 0.5 + 1.0)
    assert ref(0.0, x)[1] == pytest.approx(float(m.steering_to_slip(delta)))


def test_quadrotor_reference_inverts_the_mixer():
    m = c3bf.make_model("quadrotor")
    x = np.zeros(12)
    x[2] = 1.0
    ref = QuadrotorPD(m, x, kind="goal", goal=list(m.position(x)))
    u = ref(0.0, x)
    np.testing.assert_allclose(u, m.hover_thrust, rtol=1e-9)  # at rest at the goal: hover
    x2 = x.copy()
    x2[6], x2[9] = 0.05, 0.3  # rolled and rolling: the reference must torque back
    u2 = ref(0.0, x2)
    tau = m.mixer @ u2
    assert tau[0] < 0 and abs(np.sum(u2) - m.params.mass * m.params.g / (math.cos(0.05))) < 0.02
    T, tau_cmd = np.sum(u2), m.mixer @ u2
    np.testing.assert_allclose(np.linalg.solve(np.vstack([np.ones(4), m.mixer]), np.r_[T, tau_cmd]), u2)
    # reference clipped to the rotor bounds
    x3 = x.copy()
    x3[9] = 100.0
    u3 = ref(0.0, x3)
    assert np.all(u3 >= m.u_min) and np.all(u3 <= m.u_max)


@pytest.mark.parametrize("bad,match", [
    ({"type": "goal"}, "goal"),
    ({"type": "goal", "goal": [1.0]}, "goal"),
    ({"type": "velocity", "velocity": [1.0, 0.0], "speed": 1.0}, "speed"),
    ({"type": "hover", "goal": [1.0, 0.0]}, "kind"),
    ({"type": "goal", "goal": [1.0, 0.0], "gains": {"k_nope": 1.0}}, "unknown gain"),
    ({"type": "goal", "goal": [1.0, 0.0], "gains": {"k_v": -1.0}}, "k_v"),
    ({"type": "goal", "goal": [1.0, 0.0], "speed": 0.0}, "speed"),
    ({"type": "goal", "goal": [1.0, 0.0], "colour": "red"}, "unknown key"),
])
def test_reference_validation(bad, match):
    m = c3bf.make_model("unicycle")
    with pytest.raises(c3bf.C3BFInputError, match=match):
        make_reference(m, X0["unicycle"], bad)


def test_wrap_angle():
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_angle(-3 * math.pi / 2) == pytest.approx(math.pi / 2)
