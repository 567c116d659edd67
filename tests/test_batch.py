"""Batched filter == single-state filter row by row; lockstep batch simulator == a scalar loop, masks, horizons."""

from __future__ import annotations

import warnings

import zlib

import numpy as np
import pytest

import c3bf
from c3bf import Obstacle, SafetyFilter
from c3bf.batch import BatchSafetyFilter
from c3bf.control import make_reference
from c3bf.sim.batch import BatchSimulator, random_scenarios
from c3bf.errors import C3BFInputError

PLANAR = ("unicycle", "bicycle", "point2d")


def _random_batch(rng, model, B, N, spread=1.5):
    X = rng.normal(size=(B, model.n)) * 0.5
    U = rng.uniform(model.u_min, model.u_max, size=(B, 2)) * 1.2
    C = rng.normal(size=(B, N, 2)) * spread + X[:, None, :2]
    V = rng.normal(size=(B, N, 2)) * 0.3
    R = rng.uniform(0.1, 0.4, size=(B, N))
    return X, U, C, V, R


def _check_rows(bf, X, U, C, V, R, tol=1e-9):
    u, info = bf(X, U, C, V, R)
    statuses = []
    multi = 0
    for i in range(X.shape[0]):
        obs = [Obstacle(C[i, j], velocity=V[i, j], radius=R[i, j]) for j in range(C.shape[1])]
        us, si = bf.single(X[i], U[i], obs)
        assert info.status[i] == si.status, i
        np.testing.assert_allclose(u[i], us, rtol=0, atol=tol * (1 + np.abs(us).max()))
        np.testing.assert_allclose(info.h[i], si.h, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(info.Lf_h[i], si.Lf_h, rtol=1e-12, atol=1e-12 * (1 + np.abs(si.Lf_h).max(initial=0)))
        np.testing.assert_allclose(info.Lg_h[i], si.Lg_h.reshape(-1, 2), rtol=1e-12, atol=1e-12 * (1 + np.abs(si.Lg_h).max(initial=0)))
        assert tuple(info.flag_names(i, j) for j in range(C.shape[1])) == si.flags
        assert np.all(u[i] >= bf.u_min - 1e-12) and np.all(u[i] <= bf.u_max + 1e-12)
        statuses.append(si.status)
        multi += int(si.status == "optimal" and si.active.sum() >= 2)
    assert np.all(np.isfinite(u))
    return statuses, multi


@pytest.mark.parametrize("model_name", PLANAR)
@pytest.mark.parametrize("barrier", ["c3bf", "hocbf", "ho-sqrt", "ellipse"])
def test_batch_matches_single_filter(model_name, barrier):
    rng = np.random.default_rng(zlib.crc32(f"{model_name}/{barrier}".encode()))
    model = c3bf.make_model(model_name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        bf = BatchSafetyFilter(model, barrier, gamma=1.3)
    seen = set()
    multi = 0
    for N in (0, 1, 4, 12):
        st, mu = _check_rows(bf, *_random_batch(rng, model, 60, N))
        seen.update(st)
        multi += mu
    assert "optimal" in seen and "infeasible" in seen  # both kinds of rows were exercised
    if barrier == "c3bf":
        assert multi >= 1  # and rows with two active constraints


def test_batch_options_match_single():
    rng = np.random.default_rng(4)
    model = c3bf.make_model("unicycle")
    Q = rng.normal(size=(2, 2))
    for kw in ({"weights": [0.5, 3.0]}, {"weights": Q @ Q.T + np.eye(2)}, {"u_min": [-0.3, -np.inf], "u_max": [0.5, np.inf]},
               {"u_min": -np.inf, "u_max": np.inf}, {"margin": 0.05, "robot_radius": 0.2, "gamma": 0.4}):
        bf = BatchSafetyFilter(model, "c3bf", **kw)
        _check_rows(bf, *_random_batch(rng, model, 80, 5))
        _check_rows(bf, *_random_batch(rng, model, 40, 1))


def test_shared_obstacles_and_ellipses():
    model = c3bf.make_model("bicycle")  # the ellipse CBF is a valid (relative degree 1) CBF for the bicycle
    bf = BatchSafetyFilter(model, "ellipse")
    rng = np.random.default_rng(2)
    X = rng.normal(size=(30, 4))
    U = rng.normal(size=(30, 2)) * 0.3
    obs = [Obstacle([1.0, 0.5], velocity=[-0.2, 0.0], axes=[0.4, 0.2]), Obstacle([-1.0, 0.0], axes=[0.3, 0.5])]
    from c3bf.batch import obstacle_arrays

    arr = obstacle_arrays(obs)
    u, info = bf(X, U, arr["centers"], arr["velocities"], arr["radii"], arr["axes"])
    for i in range(30):
        us, si = bf.single(X[i], U[i], obs)
        np.testing.assert_allclose(u[i], us, atol=1e-9)
        np.testing.assert_allclose(info.h[i], si.h, rtol=1e-12, atol=1e-12)


def test_batch_bad_input():
    model = c3bf.make_model("unicycle")
    bf = BatchSafetyFilter(model)
    X, U = np.zeros((3, 5)), np.zeros((3, 2))
    with pytest.raises(C3BFInputError, match=r"x: expected shape \(B, 5\)"):
        bf(np.zeros((3, 4)), U, np.zeros((1, 2)), radii=[0.2])
    with pytest.raises(C3BFInputError, match="u_ref"):
        bf(X, np.zeros((2, 2)), np.zeros((1, 2)), radii=[0.2])
    with pytest.raises(C3BFInputError, match="finite"):
        bf(X, U, np.full((1, 2), np.nan), radii=[0.2])
    with pytest.raises(C3BFInputError, match="radii"):
        bf(X, U, np.zeros((1, 2)))
    with pytest.raises(C3BFInputError, match="at most 20"):
        bf(X, U, np.ones((21, 2)), radii=np.full(21, 0.1))


def _rk4(plant, x, u, dt):
    k1 = plant.dynamics(x, u)
    k2 = plant.dynamics(x + 0.5 * dt * k1, u)
    k3 = plant.dynamics(x + 0.5 * dt * k2, u)
    k4 = plant.dynamics(x + dt * k3, u)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def _scalar_run(model_name, barrier, sc, duration, control_dt=0.05, substeps=5, between=False):
    """The same closed loop, one scenario at a time: SafetyFilter, c3bf.control's law, the model's own plant.

    ``between``: also check the clearance between the RK4 steps (as the numpy batch simulator does), on a
    finer RK4 trajectory."""
    model = c3bf.make_model(model_name)
    plant = model.plant()
    filt = None if barrier is None else SafetyFilter(model, barrier, limits=False)
    dt = control_dt / substeps
    out = []
    for b in range(sc["x0"].shape[0]):
        x = sc["x0"][b].copy()
        ref = make_reference(model, x, {"type": "goal", "goal": sc["goals"][b]})
        min_clear = (np.linalg.norm(model.position(x) - sc["centers"][b], axis=1) - sc["radii"][b]
                     - model.default_radius).min()
        inf_steps = 0
        for k in range(int(round(duration / control_dt))):
            t = k * control_dt
            C = sc["centers"][b] + sc["velocities"][b] * t
            obs = [Obstacle(C[j], velocity=sc["velocities"][b][j], radius=sc["radii"][b][j]) for j in range(C.shape[0])]
            u_ref = ref(t, x)
            if filt is None:
                u = np.clip(u_ref, model.u_min, model.u_max)
            else:
                u, info = filt(x, u_ref, obs)
                inf_steps += info.status != "optimal"
            for s in range(substeps):
                if between:  # the clearance between two RK4 steps, from 8 finer RK4 steps of dt / 8
                    xf, df = x.copy(), dt / 8
                    for f in range(1, 8):
                        xf = _rk4(plant, xf, u, df)
                        Cf = sc["centers"][b] + sc["velocities"][b] * (t + s * dt + f * df)
                        min_clear = min(min_clear, (np.linalg.norm(model.position(xf) - Cf, axis=1)
                                                    - sc["radii"][b] - model.default_radius).min())
                x = _rk4(plant, x, u, dt)
                ts = t + (s + 1) * dt
                p = model.position(x)
                Cs = sc["centers"][b] + sc["velocities"][b] * ts
                d = np.linalg.norm(p - Cs, axis=1) - sc["radii"][b] - model.default_radius
                min_clear = min(min_clear, d.min())
        out.append((x, min_clear, inf_steps))
    return out


@pytest.mark.parametrize("model_name", PLANAR)
def test_simulator_matches_scalar_loop(model_name):
    sc = random_scenarios(model_name, 6, 4, seed=3)
    for barrier in ("c3bf", None):
        res = BatchSimulator(model_name, barrier, duration=3.0, backend="numpy").run(**sc)
        ref = _scalar_run(model_name, barrier, sc, 3.0, between=True)
        assert np.all(res.steps == 60) and not res.reached_goal.any()  # no row stopped early
        for b, (x, mc, inf_steps) in enumerate(ref):
            np.testing.assert_allclose(res.final_state[b], x, rtol=1e-7, atol=1e-8)
            # the numpy backend's minimum includes the interpolated motion between the RK4 steps
            assert res.min_clearance[b] == pytest.approx(mc, abs=1e-7)
            assert res.infeasible_steps[b] == inf_steps


def test_simulator_matches_scalar_loop_quadrotor():
    """Any model the batched filter takes: the quadrotor among spheres, against the scalar loop."""
    x0 = np.zeros((3, 12))
    x0[:, 2] = 1.0
    sc = {"x0": x0, "goals": np.array([[3.0, 0.0, 1.0], [3.0, 0.5, 1.2], [2.5, -0.3, 0.8]]),
          "centers": np.array([[[1.5, 0.05, 1.0]], [[1.5, 0.4, 1.2]], [[1.2, -0.3, 0.8]]]),
          "velocities": np.zeros((3, 1, 3)), "radii": np.full((3, 1), 0.2)}
    for barrier in ("c3bf", None):
        sim = BatchSimulator("quadrotor", barrier, duration=1.5, control_dt=0.02, substeps=2)
        res = sim.run(**sc)
        ref = _scalar_run("quadrotor", barrier, sc, 1.5, control_dt=0.02, substeps=2)
        for b, (x, mc, inf_steps) in enumerate(ref):
            np.testing.assert_allclose(res.final_state[b], x, rtol=1e-7, atol=1e-8)
            assert res.min_clearance[b] == pytest.approx(mc, abs=1e-8)
            assert res.infeasible_steps[b] == inf_steps
    assert np.all(res.min_clearance < 0.5)  # the obstacles are in the way


def test_simulator_metrics_and_filter_effect():
    sc = random_scenarios("unicycle", 120, 6, seed=5, speed=0.05)
    free = BatchSimulator("unicycle", None, duration=40.0, backend="numpy").run(**sc)
    safe = BatchSimulator("unicycle", "c3bf", duration=40.0, backend="numpy").run(**sc, record=True)
    assert free.reached_goal.mean() > 0.9 and free.collided.mean() > 0.5
    assert safe.collided.mean() < 0.25 * free.collided.mean()
    assert np.all(safe.min_clearance[~safe.collided] >= 0)
    assert not safe.crashed.any() and not free.crashed.any()  # stop_clearance = -inf: never stopped
    t = safe.time_to_goal
    assert np.all(np.isnan(t) == ~safe.reached_goal) and np.all(t[safe.reached_goal] > 0)
    np.testing.assert_allclose(t[safe.reached_goal], 0.05 * safe.steps[safe.reached_goal], rtol=1e-12)
    straight = 4.0 - c3bf.make_model("unicycle").params.l - 0.1  # start point to the goal circle
    assert np.all(safe.path_length[safe.reached_goal] >= straight - 1e-9)
    assert safe.positions.shape == (safe.steps.max() + 1, 120, 2)
    assert np.all(free.peak_speed <= 0.22 + 1e-9) and np.all(free.peak_speed > 0.2)  # cruise at v_max
    rec = safe.to_records()
    assert len(rec) == 120 and set(rec[0]) >= {"collided", "crashed", "min_clearance_m", "reached_goal", "steps"}
    assert safe.scenario_steps_per_second > 0


def _padded(sc, counts, extra):
    """The scenarios with ``counts[b]`` obstacles each, padded to N + extra with junk entries masked out."""
    B, N = sc["radii"].shape
    K = N + extra
    C = np.full((B, K, 2), 0.3)  # junk right next to the robot's path: must neither constrain nor collide
    V = np.zeros((B, K, 2))
    R = np.full((B, K), 0.5)
    M = np.zeros((B, K), dtype=bool)
    for b, k in enumerate(counts):
        C[b, :k], V[b, :k], R[b, :k], M[b, :k] = sc["centers"][b, :k], sc["velocities"][b, :k], sc["radii"][b, :k], True
    return C, V, R, M


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_masked_padding_is_neutral(backend):
    """A sample's result with masked padding equals its result alone, with only its own obstacles."""
    if backend == "numba":
        pytest.importorskip("numba")
    sc = random_scenarios("unicycle", 8, 5, seed=7, half_width=0.5)
    counts = np.array([5, 1, 3, 0, 2, 5, 4, 1])
    C, V, R, M = _padded(sc, counts, 2)
    sim = BatchSimulator("unicycle", "c3bf", duration=6.0, backend=backend, stop_clearance=-1e-3)
    res = sim.run(sc["x0"], sc["goals"], C, V, R, mask=M)
    assert res.modified_steps.sum() > 0 and np.isfinite(res.min_clearance[counts != 0]).all()
    for b, k in enumerate(counts):
        alone = sim.run(sc["x0"][b:b + 1], sc["goals"][b], sc["centers"][b, :k], sc["velocities"][b, :k],
                        sc["radii"][b, :k])
        np.testing.assert_array_equal(res.final_state[b], alone.final_state[0])
        for f in ("min_clearance", "path_length", "steps", "infeasible_steps", "modified_steps", "collided"):
            assert getattr(res, f)[b] == getattr(alone, f)[0], (b, f)
    assert res.min_clearance[3] == np.inf  # no obstacle present at all


def test_result_independent_of_batch_mates():
    sc = random_scenarios("bicycle", 10, 4, seed=9)
    sim = BatchSimulator("bicycle", "c3bf", duration=3.0, stop_clearance=-1e-3, backend="numpy")
    full = sim.run(**sc)
    order = np.array([7, 2, 9])
    part = sim.run(**{k: v[order] for k, v in sc.items()})
    for f in ("final_state", "min_clearance", "path_length", "peak_speed", "infeasible_steps", "steps", "crashed",
              "reached_goal"):
        np.testing.assert_array_equal(getattr(part, f), getattr(full, f)[order], err_msg=f)


def test_per_sample_horizon():
    sc = random_scenarios("point2d", 4, 2, seed=1)
    horizon = np.array([0.5, 1.0, 0.27, 2.0])
    res = BatchSimulator("point2d", "c3bf", backend="numpy").run(**sc, horizon=horizon, record=True)
    np.testing.assert_array_equal(res.steps, [10, 20, 6, 40])  # ceil(T / 0.05) control steps
    assert res.positions.shape[0] == 41
    np.testing.assert_array_equal(res.positions[-1, 0], res.positions[10, 0])  # frozen after its horizon
    assert not np.array_equal(res.positions[11, 3], res.positions[10, 3])
    short = BatchSimulator("point2d", "c3bf", duration=0.5, backend="numpy").run(**sc)
    np.testing.assert_array_equal(short.final_state[0], res.final_state[0])


def test_stop_on_clearance():
    """A run stops at the end of the control period in which its clearance fell below stop_clearance."""
    sc = random_scenarios("point2d", 1, 1, seed=0)
    C = np.array([[2.0, 0.0]])
    free = BatchSimulator("point2d", None, duration=8.0, backend="numpy")
    through = free.run(sc["x0"], sc["goals"], C, radii=[0.3], record=True)
    assert through.collided[0] and not through.crashed[0] and through.reached_goal[0]
    stop = BatchSimulator("point2d", None, duration=8.0, backend="numpy", stop_clearance=-0.01)
    res = stop.run(sc["x0"], sc["goals"], C, radii=[0.3], record=True)
    assert res.crashed[0] and res.collided[0] and not res.reached_goal[0]
    k = int(res.steps[0])
    clear = np.linalg.norm(through.positions[:, 0] - C[0], axis=1) - 0.3 - 0.1
    assert clear[k] < -0.01 and clear[k - 1] >= -0.01 + 0.0  # stopped in the first period that went below
    assert -0.01 > res.min_clearance[0] >= clear[k] - 0.05
    np.testing.assert_array_equal(res.positions[-1, 0], through.positions[k, 0])


def test_simulator_bad_input():
    with pytest.raises(C3BFInputError, match="unknown model"):
        BatchSimulator("boat")
    with pytest.raises(C3BFInputError, match="backend='numba'"):
        BatchSimulator("quadrotor", backend="numba")  # the compiled loop is planar
    with pytest.raises(C3BFInputError, match="substeps"):
        BatchSimulator("unicycle", substeps=0)
    with pytest.raises(C3BFInputError, match="stop_clearance"):
        BatchSimulator("unicycle", stop_clearance=0.1)
    with pytest.raises(C3BFInputError, match="backend"):
        BatchSimulator("unicycle", backend="cuda")
    sim = BatchSimulator("unicycle", duration=0.1)
    with pytest.raises(C3BFInputError, match="x0"):
        sim.run(np.zeros((2, 4)), [1, 0], np.zeros((1, 2)), radii=[0.2])
    with pytest.raises(C3BFInputError, match="mask"):
        sim.run(np.zeros((2, 5)), [1, 0], np.zeros((1, 2)), radii=[0.2], mask=[1])
    with pytest.raises(C3BFInputError, match="horizon"):
        sim.run(np.zeros((2, 5)), [1, 0], np.zeros((1, 2)), radii=[0.2], horizon=[1.0, -1.0])
    with pytest.raises(C3BFInputError, match="radii"):
        sim.run(np.zeros((2, 5)), [1, 0], np.zeros((1, 2)))


def test_batch_works_without_numba():
    """numba is optional: with it unimportable, "auto" is NumPy and "numba" says how to install it."""
    import subprocess
    import sys

    code = (
        "import sys; sys.modules['numba'] = None\n"
        "import numpy as np, c3bf\n"
        "from c3bf.batch import BatchSafetyFilter\n"
        "from c3bf.sim.batch import BatchSimulator, random_scenarios\n"
        "from c3bf.errors import C3BFInputError\n"
        "m = c3bf.make_model('unicycle')\n"
        "bf = BatchSafetyFilter(m)\n"
        "assert bf.backend == 'numpy', bf.backend\n"
        "u, info = bf(np.zeros((2, 5)), np.zeros((2, 2)), [[1.0, 0.0]], radii=[0.2])\n"
        "assert np.all(np.isfinite(u))\n"
        "assert BatchSimulator('unicycle', duration=0.1).run(**random_scenarios('unicycle', 2, 2)).meta['backend'] == 'numpy'\n"
        "for make in (lambda: BatchSafetyFilter(m, backend='numba'), lambda: BatchSimulator(m, backend='numba')):\n"
        "    try:\n"
        "        make()\n"
        "    except C3BFInputError as e:\n"
        "        assert 'c3bf[fast]' in str(e)\n"
        "    else:\n"
        "        raise SystemExit('no error')\n"
        "assert 'c3bf.batch._kernels' not in sys.modules and 'c3bf._numba.sim' not in sys.modules\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
