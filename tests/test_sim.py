"""Tests of the simulation loop (c3bf.sim): RK4, zero-order hold, plants, obstacles, agents, NaN guard."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import c3bf
from c3bf.scenarios import load_scenario, parse_scenario
from c3bf.sim import rk4_step, simulate
from c3bf.sim.metrics import compute_metrics


def _point2d(obstacles=(), **top):
    data = {
        "name": "t",
        "description": "test",
        "duration": 2.0,
        "dt": 0.01,
        "control_rate": 20.0,
        "robot": {"model": "point2d", "state": [0.0, 0.0, 0.5, 0.0]},
        "reference": {"type": "goal", "goal": [3.0, 0.4], "speed": 1.0},
        "filter": {"barrier": "c3bf", "margin": 0.02},
        "obstacles": list(obstacles),
    }
    data.update(top)
    return parse_scenario(data, "test.toml")


@pytest.mark.parametrize("name", ["unicycle_turning", "bicycle_turning", "quadrotor_sphere", "point3d_multi"])
def test_zero_order_hold_replays_with_the_plant(name):
    """Row j+1 is the plant (exact bicycle for the bicycle) integrated from row j with u_j held."""
    sc = load_scenario(name)
    res = simulate(sc, duration=min(2.0, sc.duration))
    tr = res.agents[0]
    plant = c3bf.make_model(sc.agents[0].model, **sc.agents[0].params).plant()
    for j in (0, 5, len(tr.t) - 2):
        x = tr.x[j].copy()
        for _ in range(sc.substeps):
            x = rk4_step(plant.dynamics, x, tr.u[j], sc.dt)
        np.testing.assert_allclose(x, tr.x[j + 1], rtol=0, atol=1e-12)
    # the bicycle's plant is not its small-slip model: replaying with the latter must differ
    if sc.agents[0].model == "bicycle":
        model = c3bf.make_model("bicycle")
        j = int(np.argmax(np.abs(tr.u[:-1, 1])))
        x = tr.x[j].copy()
        for _ in range(sc.substeps):
            x = rk4_step(model.dynamics, x, tr.u[j], sc.dt)
        assert np.max(np.abs(x - tr.x[j + 1])) > 1e-9


def test_input_held_between_control_instants():
    """Double integrator: with u held for T_c, p and v follow the exact piecewise-quadratic law."""
    sc = _point2d()
    tr = simulate(sc).agents[0]
    Tc = 1.0 / sc.control_rate
    p, v, u = tr.x[:-1, :2], tr.x[:-1, 2:], tr.u[:-1]
    np.testing.assert_allclose(tr.x[1:, :2], p + v * Tc + 0.5 * u * Tc**2, atol=1e-12)
    np.testing.assert_allclose(tr.x[1:, 2:], v + u * Tc, atol=1e-12)
    assert np.all(tr.u[-1] == tr.u[-2])
    assert len(tr.t) == sc.control_steps + 1


def test_obstacles_move_with_constant_velocity_and_true_clearance():
    sc = _point2d([
        {"shape": "ellipse", "center": [1.5, 0.3], "axes": [0.4, 0.2], "velocity": [0.1, -0.2]},
        {"shape": "circle", "center": [2.5, -1.0], "radius": 0.2, "velocity": [0.0, 0.5]},
    ])
    res = simulate(sc)
    tr = res.agents[0]
    for k, ob in enumerate(sc.obstacles):
        np.testing.assert_allclose(res.obstacle_centers[:, k, :], ob.center + np.outer(res.t, ob.velocity), atol=1e-12)
    for j in (0, 10, len(tr.t) - 1):
        for k, ob in enumerate(sc.obstacles):
            true = ob.at(tr.t[j]).clearance(tr.position[j], tr.robot_radius)
            assert tr.clearance[j, k] == pytest.approx(true, abs=1e-12)
    # the ellipse's true clearance is larger than that of its enclosing circle along the short axis
    ob = sc.obstacles[0]
    q = ob.center + np.array([0.0, 0.5])
    assert ob.clearance(q) > np.linalg.norm(q - ob.center) - ob.radius
    assert tr.r.shape == (len(tr.t), 2) and tr.rel_p.shape == (len(tr.t), 2, 2)


def test_unfiltered_run_applies_the_reference():
    res = simulate("unicycle_braking", "none")
    tr = res.agents[0]
    assert tr.barrier == "none" and set(tr.status) == {"none"}
    np.testing.assert_array_equal(tr.u, tr.u_ref)
    assert np.all(tr.filter_time_s == 0)
    assert tr.h_barrier == "c3bf" and np.all(np.isfinite(tr.h))


def test_barrier_override():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = simulate("unicycle_turning", "hocbf", duration=1.0)
    assert res.agents[0].barrier == "hocbf" and res.meta["barrier"] == "hocbf"
    with pytest.raises(c3bf.C3BFInputError):
        simulate("unicycle_turning", "no-such-barrier")


def test_multi_agent_sees_others_with_their_own_radius_once():
    sc = load_scenario("point2d_swap")
    res = simulate(sc, duration=1.0)
    a, b = res.agents
    margin = sc.agents[0].filter.margin
    # enclosing radius of the other agent = own radius + other's radius + margin (each counted once),
    # plus this agent's sampled-data margin (on by default in scenarios)
    assert a.sampled_margin > 0
    assert np.allclose(a.r[:, 0], a.robot_radius + b.robot_radius + margin + a.sampled_margin)
    d = np.linalg.norm(a.position - b.position, axis=1)
    np.testing.assert_allclose(a.clearance[:, 0], d - a.robot_radius - b.robot_radius, atol=1e-12)
    np.testing.assert_allclose(a.clearance[:, 0], b.clearance[:, 0], atol=1e-12)
    # the other's velocity enters the relative velocity (its reference-point velocity)
    np.testing.assert_allclose(a.rel_v[:, 0, :], b.x[:, 2:] - a.x[:, 2:], atol=1e-12)
    assert a.obstacle_names == ["east"] and b.obstacle_names == ["west"]


def test_multi_agent_metrics_aggregate_worst_case():
    m = compute_metrics(simulate("point2d_swap", duration=3.0))
    assert m["n_agents"] == 2 and len(m["agents"]) == 2
    assert m["min_clearance_m"] == min(a["min_clearance_m"] for a in m["agents"])
    assert m["collided"] == any(a["collided"] for a in m["agents"])
    assert m["infeasible_steps"] == sum(a["infeasible_steps"] for a in m["agents"])


def test_nan_state_stops_the_run(monkeypatch):
    from c3bf.models.point_mass import PointMass2D

    orig = PointMass2D.dynamics

    def bad(self, x, u):
        out = orig(self, x, u)
        return out * np.nan if x[0] > 1.0 else out

    monkeypatch.setattr(PointMass2D, "dynamics", bad)
    res = simulate(_point2d())
    assert res.aborted is not None and "non-finite state" in res.aborted
    tr = res.agents[0]
    assert np.all(np.isfinite(tr.x)) and len(tr.t) < 41
    assert tr.x[-1, 0] <= 1.0 + 0.1
    m = compute_metrics(res)
    assert m["aborted"] == res.aborted
    assert all(len(getattr(tr, k)) == len(tr.t) for k in ("x", "u", "h", "clearance", "status", "slack"))


def test_simulate_rejects_bad_arguments():
    with pytest.raises(c3bf.C3BFInputError):
        simulate(42)
    with pytest.raises(c3bf.C3BFInputError, match="divide"):
        simulate(_point2d(), dt=0.03)
    with pytest.raises(c3bf.C3BFInputError):
        simulate(_point2d(), duration=-1.0)


def test_metrics_are_json_and_consistent():
    import json

    res = simulate("unicycle_turning")
    m = compute_metrics(res)
    json.dumps(m)
    tr = res.agents[0]
    assert m["steps"] == len(tr.t) - 1
    # the smallest clearance over the instants and along the holds (every RK4 step and between them)
    assert m["min_clearance_at_instants_m"] == pytest.approx(float(tr.clearance.min()))
    assert m["min_clearance_m"] == pytest.approx(min(float(tr.clearance.min()), float(np.nanmin(tr.hold_clearance))))
    assert m["min_clearance_m"] <= m["min_clearance_at_instants_m"]
    du = tr.u[:-1] - tr.u_ref[:-1]
    assert m["control_deviation"] == pytest.approx(float(np.sum(du**2)) * res.control_dt)
    assert m["path_length_m"] == pytest.approx(float(np.sum(np.linalg.norm(np.diff(tr.position, axis=0), axis=1))))
    assert m["reached_goal"] and m["time_to_goal_s"] <= res.t[-1]
    assert m["filter_time_us"]["median"] > 0 and m["filter_time_us"]["p95"] >= m["filter_time_us"]["median"]
    for key in ("collided", "min_h", "infeasible_steps", "slack_max", "min_forward_speed_mps",
                "max_lateral_deviation_m", "passed_obstacles", "final_goal_distance_m"):
        assert key in m
