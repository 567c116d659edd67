"""Issue 10 ("bad input gets a one-line error"): the API refuses raw Python input it cannot use.

Every case raised a raw ``TypeError``/``ValueError`` or silently coerced the value on main
before this change; each now raises :class:`c3bf.C3BFInputError` naming what was expected and
what arrived.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import c3bf
from c3bf import C3BFInputError, Obstacle, SafetyFilter
from c3bf.batch import BatchSafetyFilter

X_UNI = np.array([0.0, 0.0, 0.0, 1.0, 0.0])


@pytest.fixture
def uni():
    return c3bf.make_model("unicycle")


@pytest.fixture
def obstacle():
    return Obstacle([3.0, 0.0], radius=0.5)


def test_obstacles_none_is_refused(uni):
    filt = SafetyFilter(uni)
    for call in (filt, filt.call_reference):
        with pytest.raises(C3BFInputError, match="obstacles: expected a sequence of c3bf.Obstacle.*got None"):
            call(X_UNI, [0.0, 0.0], None)
    with pytest.raises(C3BFInputError, match="obstacles: expected a sequence"):
        filt(X_UNI, [0.0, 0.0], 3.0)


def test_generator_of_obstacles_reaches_both_paths(uni, obstacle):
    """A generator is consumed once; the reference path (an infeasible step) sees the same obstacles."""
    filt = SafetyFilter(uni)
    walls = [Obstacle([1.0, y], radius=0.45) for y in (-0.8, 0.0, 0.8)]
    u_list, info_list = filt(X_UNI, [3.0, 0.0], list(walls))
    u_gen, info_gen = filt(X_UNI, [3.0, 0.0], (o for o in walls))
    assert info_gen.h.shape == (3,)
    np.testing.assert_allclose(u_gen, u_list)
    assert info_gen.status == info_list.status
    u_ref_gen, info_ref_gen = filt.call_reference(X_UNI, [3.0, 0.0], (o for o in walls))
    assert info_ref_gen.h.shape == (3,)
    np.testing.assert_allclose(u_ref_gen, u_list, atol=1e-9)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(weights=[1 + 1j, 1.0]), "weights: expected 2 numbers"),
        (dict(weights=["1", "1"]), "weights: expected 2 numbers.*got '1'"),
        (dict(weights=[True, 1.0]), "weights: expected 2 numbers.*got True"),
        (dict(weights=np.array([1 + 0j, 1])), "weights: expected 2 numbers.*complex"),
        (dict(slack_penalty="a"), "slack_penalty: expected a number > 0 or None, got 'a'"),
        (dict(slack_penalty=True), "slack_penalty: expected a number > 0 or None, got True"),
        (dict(slack_penalty=1j), "slack_penalty: expected a number > 0"),
        (dict(gamma="1"), "gamma: expected a finite number > 0.*got '1'"),
        (dict(gamma=True), "gamma: expected a finite number > 0.*got True"),
        (dict(gamma=float("nan")), "gamma: expected a finite number > 0"),
        (dict(fallback=[]), r"fallback: expected one of \['exact', 'penalty'\], got \[\]"),
        (dict(u_max=["1", 1.0]), "u_max: expected 2 numbers.*got '1'"),
        (dict(u_max=True), "u_max: expected 2 numbers.*got True"),
        (dict(u_min=[1j, 0.0]), "u_min: expected 2 numbers"),
        (dict(u_min=[float("nan"), 0.0]), "u_min: expected numbers"),
    ],
)
def test_filter_options_are_refused(uni, kw, match):
    with pytest.raises(C3BFInputError, match=match):
        SafetyFilter(uni, **kw)
    with pytest.raises(C3BFInputError, match=match):
        BatchSafetyFilter(uni, **kw)


def test_batch_max_obstacles(uni):
    for bad in ("a", True, 2.5, 0, None):
        with pytest.raises(C3BFInputError, match="max_obstacles: expected an integer >= 1"):
            BatchSafetyFilter(uni, max_obstacles=bad)
    assert BatchSafetyFilter(uni, max_obstacles=3.0).max_obstacles == 3


@pytest.mark.parametrize("height", ["x", True, 1j, float("nan"), -1.0])
def test_cylinder_height(height):
    with pytest.raises(C3BFInputError, match="Obstacle height: expected a number > 0"):
        Obstacle([0.0, 0.0, 0.0], radius=0.2, height=height)


@pytest.mark.parametrize(
    "name, kw",
    [
        ("bicycle", dict(l_f="a")),
        ("bicycle", dict(v_max=True)),
        ("unicycle", dict(l="0.1")),
        ("unicycle", dict(radius=1j)),
        ("point2d", dict(a_max=float("nan"))),
        ("quadrotor", dict(mass="0.03")),
        ("quadrotor", dict(inertia="abc")),
        ("quadrotor", dict(inertia=(1e-5, 1e-5))),
    ],
)
def test_model_parameters(name, kw):
    key = next(iter(kw))
    with pytest.raises(C3BFInputError, match=f"{name} parameter {key}: expected"):
        c3bf.make_model(name, **kw)


@pytest.mark.parametrize(
    "state, match",
    [
        (X_UNI + 1j, "complex"),  # was: a ComplexWarning and the real part
        (X_UNI.astype(complex), "complex"),
        ([True, 0.0, 0.0, 1.0, 0.0], "got True"),
        (["0.3", 0.0, 0.0, 1.0, 0.0], "got '0.3'"),
        (np.array([0, 0, 0, 1, 0], dtype=bool), "bool"),
        (np.array(["0", "0", "0", "1", "0"]), "<U1"),
    ],
)
def test_state_is_not_coerced(uni, obstacle, state, match):
    filt = SafetyFilter(uni)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no ComplexWarning on the way
        for call in (filt, filt.call_reference):
            with pytest.raises(C3BFInputError, match=f"unicycle state x.*{match}"):
                call(state, [0.0, 0.0], [obstacle])
        with pytest.raises(C3BFInputError, match="unicycle states x"):
            uni.check_states(np.stack([state, state]) if isinstance(state, np.ndarray) else [state, state])


@pytest.mark.parametrize("u_ref", [[True, 0.0], ["0.1", 0.0], [0.1 + 1j, 0.0], np.array([1j, 0.0])])
def test_reference_input_is_not_coerced(uni, obstacle, u_ref):
    filt = SafetyFilter(uni)
    with pytest.raises(C3BFInputError, match="reference input u_ref"):
        filt(X_UNI, u_ref, [obstacle])


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(center=[[1.0], [2.0]]), "center: expected a vector.*flat"),
        (dict(center=["0.3", 1.0]), r"center\[0\]: expected a number, got '0.3'"),
        (dict(center=[True, 1.0]), r"center\[0\]: expected a number, got True"),
        (dict(center=[1j, 1.0]), r"center\[0\]: expected a number"),
        (dict(center=[0.0, 1.0], radius="0.3"), "radius: expected a finite number > 0"),
        (dict(center=[0.0, 1.0], radius=True), "radius: expected a finite number > 0"),
    ],
)
def test_obstacle_input(kw, match):
    kw.setdefault("radius", 0.3)
    with pytest.raises(C3BFInputError, match=match):
        Obstacle(**kw)


def test_real_numbers_of_every_kind_still_pass(uni, obstacle):
    """NumPy scalars, ints, 0-d arrays and int arrays are numbers."""
    filt = SafetyFilter(uni, gamma=np.float32(1.0), slack_penalty=np.int64(100), weights=np.array([1, 2]),
                        u_max=[np.float64(5.0), 4])
    u, info = filt([np.float64(0.0), 0, np.int32(0), 1.0, 0.0], [0, np.float64(0.1)], [obstacle])
    assert u.shape == (2,) and np.all(np.isfinite(u))
    c3bf.make_model("unicycle", l=np.float64(0.1), radius=0)


# ------------------------------------------------------------ one validator set (brief item 2)
BAD_NUMBERS = [True, "0.5", 1j, float("nan")]


@pytest.mark.parametrize("bad", BAD_NUMBERS)
def test_reference_gains_and_speed(uni, bad):
    from c3bf.control import make_reference

    with pytest.raises(C3BFInputError, match="reference speed: expected a finite number > 0"):
        make_reference(uni, X_UNI, {"type": "goal", "goal": [3.0, 0.0], "speed": bad})
    with pytest.raises(C3BFInputError, match="gain k_v: expected a finite number > 0"):
        make_reference(uni, X_UNI, {"type": "goal", "goal": [3.0, 0.0], "gains": {"k_v": bad}})


@pytest.mark.parametrize("goal", [[True, 0.0], ["3", 0.0], [3 + 1j, 0.0], [float("nan"), 0.0]])
def test_reference_goal(uni, goal):
    from c3bf.control import make_reference

    with pytest.raises(C3BFInputError, match="reference goal: expected 2"):
        make_reference(uni, X_UNI, {"type": "goal", "goal": goal})


@pytest.mark.parametrize("bad", BAD_NUMBERS + [-1.0, 0.0])
@pytest.mark.parametrize("key", ["duration", "dt"])
def test_simulate_duration_and_dt(bad, key):
    from c3bf.sim import simulate

    with pytest.raises(C3BFInputError, match=f"simulate {key}: expected a finite number > 0"):
        simulate("unicycle_braking", **{key: bad})


@pytest.mark.parametrize("bad", [[True], ["0.5"], [1j], [float("nan")], "0.5", 0.5, []])
def test_sweep_lists(tmp_path, bad):
    from c3bf.study.sweep import sweep

    with pytest.raises(C3BFInputError, match="sweep gammas"):
        sweep(gammas=bad, samples=1, out_dir=tmp_path)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(control_dt=True), "control_dt: expected a finite number > 0"),
        (dict(control_dt="0.05"), "control_dt: expected a finite number > 0"),
        (dict(duration=1j), "duration: expected a finite number > 0"),
        (dict(substeps=True), "substeps: expected an integer >= 1"),
        (dict(substeps="2"), "substeps: expected an integer >= 1"),
        (dict(stop_clearance="0"), r"stop_clearance: expected a number <= 0 \(m\)"),
        (dict(stop_clearance=True), r"stop_clearance: expected a number <= 0 \(m\)"),
        (dict(stop_clearance=float("nan")), r"stop_clearance: expected a number <= 0 \(m\)"),
        (dict(barrier=None, gamma="1"), "BatchSimulator gamma: expected a finite number > 0"),
        (dict(barrier=None, margin=True), "BatchSimulator margin: expected a finite number >= 0"),
        (dict(barrier=None, u_max=["1", 1]), "BatchSimulator u_max: expected"),
    ],
)
def test_batch_simulator_options(kw, match):
    from c3bf.sim.batch import BatchSimulator

    kw.setdefault("barrier", "c3bf")
    with pytest.raises(C3BFInputError, match=f"BatchSimulator {match}" if not match.startswith("Batch") else match):
        BatchSimulator("unicycle", **kw)


@pytest.mark.parametrize("x0", [[[True, 0, 0, 0, 0]], [["0", 0, 0, 0, 0]], np.zeros((1, 5)) + 1j])
def test_batch_simulator_arrays(x0):
    from c3bf.sim.batch import BatchSimulator

    sim = BatchSimulator("unicycle", "c3bf", duration=0.1, backend="numpy")
    with pytest.raises(C3BFInputError, match="BatchSimulator x0: expected an array of real numbers"):
        sim.run(x0, [3.0, 0.0], np.zeros((0, 2)))


@pytest.mark.parametrize(
    "arg, value",
    [
        ("x", [[True, 0, 0, 1, 0]]),
        ("x", np.zeros((1, 5)) + 1j),
        ("u_ref", [["0.1", 0.0]]),
        ("centers", [[True, 0.0]]),
        ("centers", np.array([[3.0 + 1j, 0.0]])),
        ("radii", ["0.5"]),
        ("radii", [True]),
        ("velocities", [[1j, 0.0]]),
    ],
)
@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_batch_filter_arrays(uni, arg, value, backend):
    if backend == "numba":
        pytest.importorskip("numba")
    kw = dict(x=np.array([X_UNI]), u_ref=np.zeros((1, 2)), centers=np.array([[3.0, 0.0]]), radii=np.array([0.5]))
    kw[arg] = value
    with pytest.raises(C3BFInputError, match=f"BatchSafetyFilter {arg}: expected an array of real numbers"):
        BatchSafetyFilter(uni, backend=backend)(**kw)


def test_every_entry_takes_the_obstacles_argument_alike(uni, obstacle):
    """``__call__``, ``call_reference`` and ``filter_arrays`` refuse more than MAX_OBSTACLES obstacles with
    one message, whatever the container; one Obstacle stands for a list of it on both object paths."""
    from c3bf._checks import MAX_OBSTACLES

    filt = SafetyFilter(uni)
    u = np.zeros(2)
    many = [Obstacle([5.0 + 0.01 * i, 3.0], radius=0.1) for i in range(MAX_OBSTACLES + 1)]
    calls = [lambda: filt(X_UNI, u, many), lambda: filt(X_UNI, u, tuple(many)), lambda: filt(X_UNI, u, iter(many)),
             lambda: filt.call_reference(X_UNI, u, many), lambda: filt.call_reference(X_UNI, u, iter(many)),
             lambda: filt.filter_arrays(X_UNI, u, np.array([ob.center for ob in many]),
                                        radii=np.full(len(many), 0.1))]
    messages = set()
    for call in calls:
        with pytest.raises(C3BFInputError) as err:
            call()
        messages.add(str(err.value))
    assert messages == {f"SafetyFilter obstacles per call: expected at most {MAX_OBSTACLES:,}, "
                        f"got {MAX_OBSTACLES + 1:,}; split the scene or keep the nearest ones"}
    u_ref = np.array([1.0, 0.0])
    for call in (filt, filt.call_reference):
        u_one, info_one = call(X_UNI, u_ref, obstacle)
        u_list, info_list = call(X_UNI, u_ref, [obstacle])
        np.testing.assert_array_equal(u_one, u_list)
        assert info_one.h.tolist() == info_list.h.tolist() and info_one.status == info_list.status
