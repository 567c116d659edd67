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
    assert wrap_angle is c3bf._math.wrap_angle  # one wrap, re-exported


def test_wrap_angle_range_is_half_open_and_arrays_match_floats():
    # -pi itself and odd multiples of pi land on +pi, never on -pi
    assert wrap_angle(-math.pi) == math.pi and wrap_angle(math.pi) == math.pi
    assert isinstance(wrap_angle(0.5), float) and isinstance(wrap_angle(np.float64(0.5)), float)
    a = np.concatenate([np.random.default_rng(3).uniform(-20, 20, 2000), [-math.pi, math.pi, -3 * math.pi, 0.0]])
    w = wrap_angle(a.reshape(4, -1))
    assert isinstance(w, np.ndarray) and w.shape == (4, a.size // 4)
    assert np.all(w > -math.pi) and np.all(w <= math.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(a.reshape(4, -1)), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(a.reshape(4, -1)), atol=1e-12)
    # numpy's and math's atan2 may differ in the last bit
    np.testing.assert_allclose(w.ravel(), [wrap_angle(float(v)) for v in a], rtol=0, atol=1e-15)
    assert wrap_angle(np.array(-math.pi)) == math.pi


# Single-state outputs recorded from the implementation before vectorisation (commit e083432, the per-call
# math/if code) by calling make_reference(model, x0, spec)(0.0, x) on each state and printing u.tolist().
RECORDED = [
    ('unicycle', [0.0, 0.0, 0.0, 0.0, 0.0], {'type': 'goal', 'goal': [1.5, 0.5]},
     [
         [0.2, 0.1, 0.3, 0.1, 0.2],
         [1.43, 0.49, 0.0, 0.02, 0.1],
         [1.6, 0.5, 0.0, 0.05, 0.0],
         [1.0, 1.0, -2.5, -0.2, 1.0],
         [-1.0, 3.0, 3.1, 0.22, -2.0],
     ],
     [
         [0.11999973286844148, -0.6062334185872105],
         [-0.01440983005625052, -0.30000000000000004],
         [-0.08750000000000004, -9.797174393178826e-16],
         [0.2, 4.135080263650266],
         [-0.22, 6.0],
     ]),
    ('unicycle', [0.0, 0.0, 0.0, 0.0, 0.0], {'type': 'velocity', 'velocity': [0.1, 0.1]},
     [
         [0.0, 0.0, 1.0, 0.1, 0.5],
         [0.3, -0.2, -2.0, 0.0, 0.0],
     ],
     [
         [0.041421356237309526, -2.358407346410207],
         [0.14142135623730953, 6.0],
     ]),
    ('bicycle', [0.0, 0.0, 0.0, 0.5], {'type': 'goal', 'goal': [6.0, 0.0]},
     [
         [1.0, 0.3, 0.2, 1.0],
         [5.9, 0.1, -0.1, 0.5],
         [6.5, 0.0, 0.0, 1.0],
         [2.0, -0.4, 0.5, 1.8],
     ],
     [
         [1.125, -0.12450577512198856],
         [-0.6975000000000002, 0.04207155655321663],
         [-1.5, 0.0],
         [-0.6000000000000002, -0.20832943810360408],
     ]),
    ('bicycle', [0.0, 0.0, 0.0, 1.0], {'type': 'velocity', 'velocity': [2.0, 0.0]},
     [
         [0.0, 5.0, 0.0, 1.0],
         [0.0, -0.1, 0.05, 1.0],
     ],
     [
         [1.5, -0.20832943810360408],
         [1.5, -0.019006871759938714],
     ]),
    ('quadrotor', [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], {'type': 'goal', 'goal': [1.5, -0.5, 1.3]},
     [
         [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
         [0.1, -0.2, 1.1, 0.3, -0.1, 0.05, 0.1, -0.05, 0.4, 0.2, -0.3, 0.1],
         [1.4, -0.45, 1.25, 0.2, 0.0, 0.0, -0.2, 0.1, -2.9, 1.0, 0.5, -0.5],
     ],
     [
         [0.06153728948719967, 0.07238040783565372, 0.0759602105128003, 0.0651170921643463],
         [0.06654288808833937, 0.06925887351255035, 0.07400257575550566, 0.056432202421974824],
         [0.03946371999475491, 0.08601456676549818, 0.03741987258391505, 0.09623154470485949],
     ]),
    ('quadrotor', [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], {'type': 'velocity', 'velocity': [0.5, 0.2, 0.0]},
     [
         [0.5, 0.5, 1.0, 0.4, 0.1, -0.1, 0.02, 0.03, 3.0, 0.0, 0.1, 0.2],
     ],
     [
         [0.09565308677155837, 0.03965260290574158, 0.09291306606838813, 0.04320558016090523],
     ]),
    ('point2d', [0.0, 0.0, 0.0, 0.0], {'type': 'goal', 'goal': [2.0, -1.0]},
     [
         [0.0, 0.0, 0.0, 0.0],
         [1.9, -0.95, 0.3, -0.1],
     ],
     [
         [1.7888543819998317, -0.8944271909999159],
         [-0.4999999999999999, 0.14999999999999997],
     ]),
    ('point2d', [0.0, 0.0, 0.0, 0.0], {'type': 'velocity', 'velocity': [0.3, -0.4]},
     [
         [1.0, 1.0, 0.0, 0.0],
     ],
     [
         [0.6, -0.8],
     ]),
    ('point3d', [0.0, 0.0, 1.0, 0.0, 0.0, 0.0], {'type': 'goal', 'goal': [2.0, -1.0, 2.0]},
     [
         [0.5, 0.0, 1.2, 0.1, 0.2, -0.3],
     ],
     [
         [1.3, -1.4, 1.4],
     ]),
]


@pytest.mark.parametrize("case", range(len(RECORDED)))
def test_single_state_values_unchanged(case):
    name, x0, spec, states, expected = RECORDED[case]
    ref = make_reference(c3bf.make_model(name), x0, spec)
    for x, u in zip(states, expected):
        got = ref(0.0, np.array(x))
        assert got.shape == (len(u),)
        np.testing.assert_allclose(got, u, rtol=1e-13, atol=1e-15)


def _batch_tasks(random_state, name, model, rng, kind, shape=(4, 3)):
    """States x0/x (shape + (n,)) and tasks (shape + (d,)) covering every branch of the laws."""
    count = int(np.prod(shape))
    X0 = np.array([random_state(name, model, rng) for _ in range(count)])
    X = np.array([random_state(name, model, rng) for _ in range(count)])
    d = model.dim
    if kind == "velocity":
        task = rng.uniform(-1.0, 1.0, (count, d))
        task[0] = 0.0  # zero target velocity: direction falls back to the heading
    else:
        pos, start = model.point(X).position, model.point(X0).position
        # goals at several distances from the current point: inside stop_radius, close behind the heading
        # (unicycle fold), far; row % 6 == 2: between start and robot (passed it: along-track < 0)
        row = np.arange(count) % 6
        radii = np.array([0.02, 0.15, 0.25, 2.0, 5.0, 0.0])[row]
        ang = rng.uniform(-math.pi, math.pi, count)
        if name in ("unicycle", "bicycle"):
            ang = np.where(row == 1, X[:, 2] + math.pi + rng.uniform(-0.5, 0.5, count), ang)
        off = np.zeros((count, d))
        off[:, 0], off[:, 1] = radii * np.cos(ang), radii * np.sin(ang)
        task = np.where((row == 2)[:, None], start + 0.5 * (pos - start), pos + off)
        task[5] = model.point(X0[5]).position  # goal at the start: direction falls back to the heading
    return X0.reshape(shape + (model.n,)), X.reshape(shape + (model.n,)), task.reshape(shape + (d,))


@pytest.mark.parametrize("kind", ["goal", "velocity"])
@pytest.mark.parametrize("name", sorted(X0))
def test_batched_law_equals_row_by_row(tools, name, kind):
    """A controller built from (4, 3) batches returns, row by row, what the per-row controller returns."""
    model = c3bf.make_model(name)
    rng = np.random.default_rng(31)
    X0b, Xb, task = _batch_tasks(tools.random_state, name, model, rng, kind)
    spec = {"type": kind, kind: task}
    ref = make_reference(model, X0b, spec)
    assert ref.batch_shape == (4, 3)
    U = ref(0.0, Xb)
    assert U.shape == (4, 3, model.m)
    assert np.all(np.isfinite(U)) and np.all(U >= model.u_min) and np.all(U <= model.u_max)
    for i in range(4):
        for j in range(3):
            one = make_reference(model, X0b[i, j], {"type": kind, kind: task[i, j]})
            np.testing.assert_allclose(U[i, j], one(0.0, Xb[i, j]), rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(ref.direction[i, j], one.direction, rtol=1e-13, atol=1e-15)
    if kind == "velocity":
        np.testing.assert_allclose(ref.speed, np.linalg.norm(task, axis=-1), rtol=1e-13)
    else:
        np.testing.assert_array_equal(ref.goal, task)


@pytest.mark.parametrize("name", sorted(X0))
def test_one_task_broadcasts_over_batched_states(tools, name):
    """A single-task controller called on a (5, n) batch of states; a shared goal with batched x0."""
    model = c3bf.make_model(name)
    rng = np.random.default_rng(32)
    ref = make_reference(model, X0[name], {"type": "goal", "goal": GOAL[name]})
    X = np.array([tools.random_state(name, model, rng) for _ in range(5)])
    U = ref(0.0, X)
    assert U.shape == (5, model.m)
    for k in range(5):
        np.testing.assert_allclose(U[k], ref(0.0, X[k]), rtol=1e-12, atol=1e-12)
    shared = make_reference(model, np.stack([X0[name]] * 5), {"type": "goal", "goal": GOAL[name]})
    assert shared.batch_shape == (5,) and shared.goal.shape == (5, model.dim)
    np.testing.assert_allclose(shared(0.0, X), U, rtol=1e-12, atol=1e-12)


def test_batch_shapes_that_do_not_broadcast_are_rejected():
    m = c3bf.make_model("point2d")
    with pytest.raises(c3bf.C3BFInputError, match="broadcast"):
        make_reference(m, np.zeros((3, 4)), {"type": "goal", "goal": np.ones((2, 2))})
    ref = make_reference(m, np.zeros((3, 4)), {"type": "goal", "goal": np.ones((3, 2))})
    with pytest.raises(c3bf.C3BFInputError, match="broadcast"):
        ref(0.0, np.zeros((2, 4)))
    with pytest.raises(c3bf.C3BFInputError, match="expected shape"):
        ref(0.0, np.zeros((3, 5)))
    with pytest.raises(c3bf.C3BFInputError, match="finite"):
        make_reference(m, np.full((3, 4), np.nan), {"type": "goal", "goal": [1.0, 0.0]})


def test_quadrotor_reference_is_finite_when_free_fall_is_commanded():
    """Desired force F = 0 (a_d = -g e3): level attitude and zero collective thrust, not NaN."""
    m = c3bf.make_model("quadrotor")
    x = np.zeros(12)
    x[5] = m.params.g  # climbing at g m/s; with k_vel = 1 and v_t = 0 the commanded a_d is exactly -g e3
    ref = QuadrotorPD(m, x, kind="velocity", velocity=[0.0, 0.0, 0.0], k_vel=1.0)
    u = ref(0.0, x)
    assert np.all(np.isfinite(u))
    np.testing.assert_allclose(u, 0.0, atol=1e-15)  # no thrust, no torque at rest and level
    U = ref(0.0, np.stack([x, x]))
    np.testing.assert_array_equal(U, np.stack([u, u]))
