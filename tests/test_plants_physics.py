"""The point-mass robot on MuJoCo, the physics rate of the plants and its ``c3bf bench`` rows."""

from __future__ import annotations

import numpy as np
import pytest

import c3bf
from c3bf.errors import C3BFInputError
from c3bf.geometry import Obstacle
from c3bf.sim import simulate
from c3bf.sim.metrics import compute_metrics
from c3bf.sim.plants import make_plant
from c3bf.sim.plants.speed import physics_rate

try:
    import mujoco  # noqa: F401

    HAVE_MUJOCO = True
except ImportError:
    HAVE_MUJOCO = False

needs_mujoco = pytest.mark.skipif(not HAVE_MUJOCO, reason="mujoco is not installed (extra 'physics')")


@needs_mujoco
@pytest.mark.parametrize("model_name", ["point2d", "point3d"])
def test_point_mass_puck_is_the_double_integrator_away_from_obstacles(model_name):
    """Held accelerations: p(T) = p + v T + u T^2 / 2 and v(T) = v + u T (semi-implicit Euler error only)."""
    model = c3bf.make_model(model_name)
    d = model.dim
    p = make_plant("mujoco", model)
    rng = np.random.default_rng(0)
    for _ in range(5):
        x = rng.uniform(-1, 1, 2 * d)
        u = rng.uniform(-1, 1, d)
        p.reset(x, [])
        np.testing.assert_allclose(p.state(), x, atol=1e-12)
        p.step(u, 0.1)
        want = np.r_[x[:d] + x[d:] * 0.1 + 0.5 * u * 0.01, x[d:] + u * 0.1]
        np.testing.assert_allclose(p.state(), want, atol=2e-4)
    # the motors clip at a_max like the model's input bounds
    p.reset(np.zeros(2 * d), [])
    p.step(np.full(d, 10.0 * model.params.a_max), 0.1)
    np.testing.assert_allclose(p.state()[d:], model.params.a_max * 0.1, rtol=1e-9)


@needs_mujoco
def test_point_mass_puck_is_stopped_by_an_obstacle_and_the_contact_agrees():
    model = c3bf.make_model("point2d")
    ob = Obstacle(center=[1.0, 0.0], radius=0.3)
    p = make_plant("mujoco", model)
    p.reset([0.0, 0.0, 0.5, 0.0], [ob])
    touched = False
    for _ in range(60):
        p.step([0.0, 0.0], 0.05)
        clear = ob.clearance(model.point(p.state()).position, model.default_radius)
        touched = touched or bool(p.contacts())
        if p.contacts():
            assert clear < 0.005
    assert touched and p.state()[0] < 1.0 - 0.3  # it did not go through


@needs_mujoco
def test_point_scenario_on_mujoco_reports_the_plant_and_no_contact():
    res = simulate("point2d_swap", plant="mujoco")
    m = compute_metrics(res)
    assert m["plant"] == "mujoco" and res.aborted is None and not m["collided"]
    assert all(c["count"] == 0 and c["agree"] for c in m["contacts"].values())


@pytest.mark.parametrize("plant", ["ideal", "mujoco"])
def test_physics_rate_counts_the_steps_of_the_reference_scenario(plant):
    if plant == "mujoco" and not HAVE_MUJOCO:
        pytest.skip("mujoco is not installed (extra 'physics')")
    r = physics_rate(plant, "unicycle", periods=4)
    # unicycle_braking (the first unicycle scenario by name): dt = 0.01 s, 20 Hz; MuJoCo's step is 2 ms
    step = 0.01 if plant == "ideal" else 0.002
    assert r["period_s"] == pytest.approx(0.05) and r["step_s"] == pytest.approx(step)
    assert r["steps"] == 4 * round(0.05 / step)
    assert r["steps_per_second"] > 0 and r["realtime_factor"] == pytest.approx(
        r["steps_per_second"] * r["step_s"], rel=1e-9)
    with pytest.raises(C3BFInputError, match="built-in scenario"):
        physics_rate(plant, "no-such-model", periods=1)


def test_bench_has_one_physics_row_per_model_and_plant(monkeypatch):
    from c3bf import bench

    calls = []

    def fake_rate(plant, model_name, periods):
        calls.append((plant, model_name, periods))
        if plant == "pybullet":
            raise ImportError("no pybullet here")
        return {"steps_per_second": 1000.0, "realtime_factor": 2.0, "step_s": 0.002, "period_s": 0.05, "steps": 50.0}

    monkeypatch.setattr("c3bf.sim.plants.speed.physics_rate", fake_rate)
    records = []
    bench._physics_rows(True, records)
    want = [(p, m) for m, plants in bench.PHYSICS_ROWS for p in plants]
    assert [(p, m) for p, m, _ in calls] == want and all(n == 20 for *_, n in calls)
    rows = {r["case"]: r for r in records}
    r = rows["physics unicycle [mujoco]"]
    assert r["impl"] == "mujoco" and r["per_second"] == 1000.0 and r["median_us"] == pytest.approx(1000.0)
    assert r["realtime_factor"] == 2.0 and r["group"] == "physics"
    skipped = rows["physics quadrotor [pybullet]"]
    assert skipped["impl"] == "skipped" and "no pybullet" in skipped["reason"]
    assert ("mujoco", "point3d") in want and ("pybullet", "point3d") not in want


@pytest.mark.parametrize("model_name", ["point2d", "point3d", "unicycle"])
def test_may_touch_is_the_exact_reach_test_with_the_bounding_sphere_shortcut(model_name):
    """The shortcuts (circles/spheres directly, ellipses/ellipsoids bounded first) never change the exact answer."""
    from c3bf.sim.plants.base import may_touch

    model = c3bf.make_model(model_name)
    d = model.dim
    rng = np.random.default_rng(5)
    r = model.default_radius
    T = 0.05
    answers = []
    for _ in range(300):
        c = rng.uniform(-1, 1, d)
        if rng.uniform() < 0.5:
            ob = Obstacle(center=c, axes=rng.uniform(0.05, 0.6, d), velocity=rng.uniform(-0.3, 0.3, d))
        else:
            ob = Obstacle(center=c, radius=float(rng.uniform(0.05, 0.6)), velocity=rng.uniform(-0.3, 0.3, d))
        x = np.zeros(model.n)
        x[:d] = c + rng.uniform(-0.9, 0.9, d)
        if model_name == "unicycle":
            x[2], x[3] = rng.uniform(-3, 3), rng.uniform(0, 0.2)
        else:
            x[d:] = rng.uniform(-0.5, 0.5, d)
        t = float(rng.uniform(0, 2))
        pk = model.point(x)
        reach = 2 * (np.linalg.norm(pk.velocity) + np.linalg.norm(ob.velocity)) * T + 0.05
        exact = ob.at(t).clearance(pk.position, r) < reach
        assert may_touch(model, x, [ob], t, T) == exact
        answers.append(exact)
    assert 0.1 < np.mean(answers) < 0.9  # both answers were exercised
    assert not may_touch(model, np.full(model.n, np.nan), [ob], 0.0, T)
