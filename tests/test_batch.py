"""Batched filter == single-state filter row by row; batched simulator == a scalar loop."""

from __future__ import annotations

import warnings

import zlib

import numpy as np
import pytest

import c3bf
from c3bf import Obstacle, SafetyFilter
from c3bf.batch import BatchSafetyFilter, BatchSimulator, pd_reference, random_scenarios, rk4_batch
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


def _scalar_run(model_name, barrier, sc, duration, dt=0.01, control_dt=0.05):
    """The same closed loop, one scenario at a time, with SafetyFilter and the model's own plant."""
    model = c3bf.make_model(model_name)
    plant = model.plant()
    filt = None if barrier is None else SafetyFilter(model, barrier)
    out = []
    for b in range(sc["x0"].shape[0]):
        x = sc["x0"][b].copy()
        min_clear = (np.linalg.norm(model.position(x) - sc["centers"][b], axis=1) - sc["radii"][b]
                     - model.default_radius).min()
        inf_steps = 0
        for k in range(int(round(duration / control_dt))):
            t = k * control_dt
            C = sc["centers"][b] + sc["velocities"][b] * t
            obs = [Obstacle(C[j], velocity=sc["velocities"][b][j], radius=sc["radii"][b][j]) for j in range(C.shape[0])]
            u_ref = pd_reference(model, x[None, :], sc["goals"][b][None, :])[0]
            if filt is None:
                u = np.clip(u_ref, model.u_min, model.u_max)
            else:
                u, info = filt(x, u_ref, obs)
                inf_steps += info.status != "optimal"
            for s in range(int(round(control_dt / dt))):
                k1 = plant.dynamics(x, u)
                k2 = plant.dynamics(x + 0.5 * dt * k1, u)
                k3 = plant.dynamics(x + 0.5 * dt * k2, u)
                k4 = plant.dynamics(x + dt * k3, u)
                x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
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
        res = BatchSimulator(model_name, barrier, duration=3.0).run(**sc)
        ref = _scalar_run(model_name, barrier, sc, 3.0)
        for b, (x, mc, inf_steps) in enumerate(ref):
            np.testing.assert_allclose(res.final_state[b], x, rtol=1e-7, atol=1e-8)
            assert res.min_clearance[b] == pytest.approx(mc, abs=1e-8)
            assert res.infeasible_steps[b] == inf_steps


def test_simulator_metrics_and_filter_effect():
    sc = random_scenarios("unicycle", 200, 6, seed=5, speed=0.05)
    free = BatchSimulator("unicycle", None, duration=25.0).run(**sc)
    safe = BatchSimulator("unicycle", "c3bf", duration=25.0).run(**sc, record=True)
    assert free.reached_goal.mean() > 0.9 and free.collided.mean() > 0.5
    assert safe.collided.mean() < 0.25 * free.collided.mean()
    assert np.all(safe.min_clearance[~safe.collided] >= 0)
    t = safe.time_to_goal
    assert np.all(np.isnan(t) == ~safe.reached_goal) and np.all(t[safe.reached_goal] > 0)
    assert np.all(safe.path_length[safe.reached_goal] >= 4.0 - 0.1 - 1e-9)  # at least the straight distance
    assert safe.positions.shape == (safe.control_steps + 1, 200, 2)
    rec = safe.to_records()
    assert len(rec) == 200 and set(rec[0]) >= {"collided", "min_clearance", "reached_goal", "time_to_goal_s"}
    assert safe.scenario_steps_per_second > 0


def test_rk4_batch_matches_model_plant():
    rng = np.random.default_rng(1)
    for name in PLANAR:
        model = c3bf.make_model(name)
        X = rng.normal(size=(5, model.n))
        U = rng.normal(size=(5, 2)) * 0.1
        Y = rk4_batch(model, X, U, 0.02)
        for i in range(5):
            f = model.plant().dynamics
            x, u, dt = X[i], U[i], 0.02
            k1 = f(x, u)
            k2 = f(x + dt / 2 * k1, u)
            k3 = f(x + dt / 2 * k2, u)
            k4 = f(x + dt * k3, u)
            np.testing.assert_allclose(Y[i], x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), rtol=1e-13, atol=1e-14)


def test_simulator_bad_input():
    with pytest.raises(C3BFInputError, match="expected one of"):
        BatchSimulator("quadrotor")
    with pytest.raises(C3BFInputError, match="multiple"):
        BatchSimulator("unicycle", dt=0.03, control_dt=0.05)
    sim = BatchSimulator("unicycle", duration=0.1)
    with pytest.raises(C3BFInputError, match="x0"):
        sim.run(np.zeros((2, 4)), [1, 0], np.zeros((1, 2)), radii=[0.2])


def test_batch_works_without_numba():
    """numba is optional: with it unimportable, "auto" is NumPy and "numba" says how to install it."""
    import subprocess
    import sys

    code = (
        "import sys; sys.modules['numba'] = None\n"
        "import numpy as np, c3bf\n"
        "from c3bf.batch import BatchSafetyFilter, BatchSimulator, random_scenarios\n"
        "from c3bf.errors import C3BFInputError\n"
        "m = c3bf.make_model('unicycle')\n"
        "bf = BatchSafetyFilter(m)\n"
        "assert bf.backend == 'numpy', bf.backend\n"
        "u, info = bf(np.zeros((2, 5)), np.zeros((2, 2)), [[1.0, 0.0]], radii=[0.2])\n"
        "assert np.all(np.isfinite(u))\n"
        "assert BatchSimulator('unicycle', duration=0.1).run(**random_scenarios('unicycle', 2, 2)).meta['backend'] == 'numpy'\n"
        "try:\n"
        "    BatchSafetyFilter(m, backend='numba')\n"
        "except C3BFInputError as e:\n"
        "    assert 'c3bf[fast]' in str(e)\n"
        "else:\n"
        "    raise SystemExit('no error')\n"
        "assert 'c3bf.batch._kernels' not in sys.modules\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
