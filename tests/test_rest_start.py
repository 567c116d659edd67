"""Starting from rest (issue 9 item 2): the cone barriers' regularised speed at ``|v_rel| -> 0``.

On the main before the fix (``|v| -> sqrt(|v|^2 + eps^2) - eps``, slope 0 at rest) ``dh/dv = p`` at ``v = 0``
forbids every acceleration with a component toward the obstacle: every robot below at rest with an obstacle on
the line to its goal stayed at rest (the quadrotor started anyway, through its attitude dynamics, but its first
filtered step had no acceleration toward the goal either), and eight robots at rest on a circle never moved.
:func:`c3bf.barriers.base.speed_term` tilts the slope at rest to the cone's right edge (docs/validity.md,
"Starting from rest").
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

import c3bf
from c3bf.barriers import base as base_module
from c3bf.scenarios.loader import parse_scenario
from c3bf.sim import simulate
from c3bf.sim.metrics import compute_metrics


def _scene(model, state, goal, speed, center, radius, duration, rate, dt=0.01, filt=None, tolerance=None):
    """A robot at rest, a static obstacle on the line to its goal."""
    ref = {"type": "goal", "goal": goal, "speed": speed}
    if tolerance is not None:
        ref["tolerance"] = tolerance
    return {
        "name": f"{model}_rest_start", "description": "a robot at rest, an obstacle on the line to its goal",
        "duration": duration, "dt": dt, "control_rate": rate,
        "robot": {"model": model, "state": state}, "reference": ref,
        "filter": {"barrier": "c3bf", "gamma": 1.0, "margin": 0.02, **(filt or {})},
        "obstacles": [{"name": "post", "shape": "sphere" if len(center) == 3 else "circle", "center": center,
                       "radius": radius}],
    }


#: the cars start with the heading 0.5 rad right of the line (outside the cone: a car at rest moves only along
#: its heading, and a heading into the cone cannot start forward under any cone barrier, see below)
SCENES = {
    "point2d": _scene("point2d", [0, 0, 0, 0], [6, 0], 1.0, [3, 0], 0.4, 12, 50),
    "point3d": _scene("point3d", [0, 0, 1, 0, 0, 0], [6, 0, 1], 1.0, [3, 0, 1], 0.4, 12, 50),
    "unicycle": _scene("unicycle", [0, 0, 0, 0, 0], [3, 0], 0.2, [1.5, 0], 0.2, 24, 20, filt={"weights": [10.0, 0.1]}),
    "quadrotor": _scene("quadrotor", [0, 0, 1] + [0] * 9, [4, 0, 1], 0.6, [2, 0, 1], 0.2, 11, 100, dt=0.002,
                        tolerance=0.1),
    "bicycle": _scene("bicycle", [0, 0, -0.5, 0], [6, 0], 1.0, [3, 0], 0.45, 11, 50, filt={"margin": 0.05},
                      tolerance=0.5),
    "bicycle-steer": _scene("bicycle-steer", [0, 0, -0.5, 0, 0], [6, 0], 1.0, [3, 0], 0.45, 11, 50,
                            filt={"margin": 0.05}, tolerance=0.5),
}


def _run(data, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return simulate(parse_scenario(data), **kw)


@pytest.mark.parametrize("model_name", list(SCENES))
def test_first_step_from_rest_accelerates_toward_the_goal(model_name):
    """The first filtered step of a robot at rest gives its reference point an acceleration toward the goal
    of at least half the reference's (on main: 0, or slightly backwards for the quadrotor)."""
    data = SCENES[model_name]
    sc = parse_scenario(data)
    tr = _run(data, duration=2.0 / sc.control_rate).agents[0]
    model = c3bf.make_model(sc.model)
    pk = model.point(tr.x[0])
    assert np.allclose(pk.velocity, 0.0)  # at rest
    along = np.zeros(model.dim)
    along[0] = 1.0  # the goal and the obstacle lie along +x
    acc = along @ (pk.accel_drift + pk.accel_input @ tr.u[0])
    acc_ref = along @ (pk.accel_drift + pk.accel_input @ tr.u_ref[0])
    assert tr.status[0] == "optimal"
    assert acc_ref > 0 and acc > 0.5 * acc_ref, (acc, acc_ref)


@pytest.mark.parametrize("model_name", list(SCENES))
def test_robot_at_rest_starts_and_reaches_its_goal(model_name):
    m = compute_metrics(_run(SCENES[model_name]))
    assert not m["collided"] and m["min_clearance_m"] > 0
    assert m["infeasible_steps"] == 0
    assert m["reached_goal"], m["final_goal_distance_m"]
    assert m["max_lateral_deviation_m"] > 0.1  # round the obstacle, not through it


def _circle(n, radius, speed=1.0, duration=18.0):
    """``n`` point robots at rest on a circle, each going to its antipode (each runs its own C3BF)."""
    pts = [(radius * math.cos(2 * math.pi * k / n), radius * math.sin(2 * math.pi * k / n)) for k in range(n)]
    ref = [{"type": "goal", "goal": [-x, -y], "speed": speed} for x, y in pts]
    return {
        "name": f"circle{n}_rest", "description": "antipodal swap from rest", "duration": duration, "dt": 0.01,
        "control_rate": 25.0, "robot": {"name": "a0", "model": "point2d", "state": [*pts[0], 0.0, 0.0]},
        "reference": ref[0], "filter": {"barrier": "c3bf", "gamma": 1.0, "margin": 0.02},
        "agents": [{"name": f"a{k}", "state": [*pts[k], 0.0, 0.0], "reference": ref[k]} for k in range(1, n)],
    }


def test_eight_robots_at_rest_on_a_circle_swap_to_the_antipodes():
    """On main: peak speed ~1e-12 m/s for the whole run.  Each starts along the right edge of the cone in front
    of it (the same handedness for all), so they turn round the centre the same way."""
    m = compute_metrics(_run(_circle(8, 3.0)))
    assert not m["collided"] and m["min_clearance_m"] > 0
    assert all(a["peak_speed"] > 0.5 for a in m["agents"])
    assert m["reached_goal"]


@pytest.mark.parametrize("model_name", ["bicycle", "bicycle-steer"])
def test_car_at_rest_facing_the_obstacle_stays_still(model_name):
    """The documented exception: a car at rest moves only along its heading (``B_p = 0`` and the steering
    column of ``B_v`` vanish at ``v = 0``); with the heading into the cone every first-order motion enters it,
    which no barrier ``<= h`` admits, so the filter keeps the car still (safe; issue 9 calls it acceptable)."""
    state = [0.0, 0.0, 0.0, 0.0] + ([0.0] if model_name == "bicycle-steer" else [])
    data = _scene(model_name, state, [6, 0], 1.0, [3, 0], 0.45, 3.0, 50, filt={"margin": 0.05}, tolerance=0.5)
    tr = _run(data).agents[0]
    assert np.all(np.abs(tr.position - tr.position[0]) < 1e-9)  # never crept toward it
    assert np.all(tr.status == "optimal")


# ---------------------------------------------------------------------------- the speed term itself
def _random_pairs(rng, n, dim, speeds=(-7.0, -2.5)):
    r = rng.uniform(0.1, 1.0, n)
    p = rng.normal(size=(n, dim)) * 3.0
    norm = np.linalg.norm(p, axis=1)
    p *= (np.maximum(norm, 1.05 * r) / norm)[:, None]
    v = rng.normal(size=(n, dim))
    v *= (10.0 ** rng.uniform(*speeds, n) / np.linalg.norm(v, axis=1))[:, None]
    s, ds = base_module.tangent_length(np.einsum("kd,kd->k", p, p) - r * r, r)
    return p, v, r, s, ds


@pytest.mark.parametrize("dim", [2, 3])
def test_speed_term_bounds_slope_and_exact_far_field(dim):
    """``|v| - eps <= psi <= |v|``, ``|psi_v| <= 1`` (so ``dh/dv = p + s psi_v != 0`` outside the obstacle),
    and ``psi = |v| - eps``, ``psi_v = v/|v|``, ``psi_p = 0`` exactly from ``|v| = (1 + REST_BLEND) eps`` on."""
    rng = np.random.default_rng(40 + dim)
    eps = base_module.SPEED_EPS
    p, v, r, s, ds = _random_pairs(rng, 20000, dim, speeds=(-7.0, -2.0))
    psi, psi_p, psi_v = base_module.speed_term(p, v, r, s, ds, eps)
    speed = np.linalg.norm(v, axis=1)
    assert np.all(psi <= speed + 1e-15)
    assert np.all(speed - psi <= eps * (1.0 + 1e-12))
    assert np.all(np.linalg.norm(psi_v, axis=1) <= 1.0 + 1e-12)
    far = speed >= (1.0 + base_module.REST_BLEND) * eps
    near = speed < eps
    assert far.sum() > 1000 and near.sum() > 1000  # both regimes sampled
    assert np.array_equal(psi[far], speed[far] - eps)
    assert np.array_equal(psi_v[far], v[far] / speed[far, None]) and not psi_p[far].any()
    assert np.max(speed[near] - psi[near]) > 0.5 * eps  # not vacuous: the tilt costs up to ~eps near rest


@pytest.mark.parametrize("barrier_name", ["c3bf", "c3bf-horizon"])
@pytest.mark.parametrize("dim", [2, 3])
def test_slope_at_rest_is_the_normal_of_the_cone_right_tangent(barrier_name, dim):
    """At ``v = 0``: ``h = 0`` and ``dh/dv = p + s psi_v`` with ``psi_v = e / sqrt(1 + SOFT^2)``: its angle with
    ``p`` is ``atan(lam s r / (|p|^2 - lam s^2))``, ``lam = 0.99875`` (``90 deg - phi`` for ``lam = 1``, within
    0.6 degrees here), so starting velocities just right of the cone's
    right edge satisfy the linearised constraint, and none inside the cone does (conservative)."""
    barrier = c3bf.make_barrier(barrier_name)
    rng = np.random.default_rng(11 + dim)
    for _ in range(20):
        r = rng.uniform(0.2, 1.0)
        dist = rng.uniform(1.2, 6.0) * r
        ang = rng.uniform(-math.pi, math.pi)
        p = np.zeros(dim)
        p[:2] = dist * np.array([math.cos(ang), math.sin(ang)])
        h, _, hv, _ = barrier.value_and_grad(p[None], np.zeros((1, dim)), np.array([r]), None)
        assert h[0] == 0.0
        g = hv[0]
        phi = math.asin(r / dist)
        tilt = math.acos(g @ p / (np.linalg.norm(g) * dist))
        lam, s = 1.0 / math.hypot(1.0, base_module.SPEED_SOFT), math.sqrt(dist * dist - r * r)
        assert tilt == pytest.approx(math.atan2(lam * s * r, dist * dist - lam * s * s), abs=1e-9)
        assert math.pi / 2 - phi - 0.01 < tilt <= math.pi / 2 - phi + 1e-9  # lam = 1 would be the normal
        for beta in np.linspace(-math.pi, math.pi, 181):  # robot velocity u, relative velocity -u
            u = np.zeros(dim)
            u[:2] = [math.cos(ang + beta), math.sin(ang + beta)]
            if -g @ u >= 0.0:  # admitted by the linearised constraint at rest
                assert abs(beta) >= phi - 1e-9  # outside the cone
        u = np.zeros(dim)
        u[:2] = [math.cos(ang - phi - 0.01), math.sin(ang - phi - 0.01)]  # just right of the right edge
        assert -g @ u > 0


@pytest.mark.parametrize("barrier_name,options", [("c3bf", {}), ("c3bf-horizon", {"tau": 2.0}), ("c3bf-horizon", {})])
def test_four_implementations_agree_row_by_row_near_rest(barrier_name, options):
    """NumPy ``value_and_grad``, the float twin of the fast path, and the compiled planar and d-dimensional
    kernels (batched filter and compiled single call) give the same ``h``, ``dh/dp``, ``dh/dv`` and flags in
    the rest zone and around it (bitwise: the same operations in the same order)."""
    pytest.importorskip("numba", reason="the compiled kernels need numba (extra 'fast')")
    from c3bf.batch import _kernels as kernels
    from c3bf.batch.filter import _numba_barrier, _numba_consts

    barrier = c3bf.make_barrier(barrier_name, **options)
    kind, param = _numba_barrier(barrier)
    consts = _numba_consts(None)
    rng = np.random.default_rng(len(barrier_name) + 7 * len(options))
    for dim in (2, 3):
        p, v, r, _, _ = _random_pairs(rng, 400, dim, speeds=(-6.0, -2.5))
        v[:20] = 0.0
        h, hp, hv, flags = barrier.value_and_grad(p, v, r, None)
        assert np.sum(np.linalg.norm(v, axis=1) < (1.0 + base_module.REST_BLEND) * base_module.SPEED_EPS) > 200
        for i in range(len(r)):
            hs, hps, hvs, fs = barrier.scalar_value_and_grad(p[i].tolist(), v[i].tolist(), float(r[i]), None)
            HP, HV = np.zeros(dim), np.zeros(dim)
            hn, fn = kernels.barrier_nd(int(kind), param, p[i].copy(), v[i].copy(), r[i], np.zeros(dim), consts,
                                        HP, HV)
            assert (hs, fs, fn) == (h[i], flags[i], flags[i]) and hn == h[i]
            assert np.array_equal(hps, hp[i]) and np.array_equal(hvs, hv[i])
            assert np.array_equal(HP, hp[i]) and np.array_equal(HV, hv[i])
            if dim == 2:
                out = kernels.barrier(int(kind), param, p[i, 0], p[i, 1], v[i, 0], v[i, 1], r[i], 0.0, 0.0, consts)
                assert out[0] == h[i] and out[5] == flags[i]
                assert np.array_equal(out[1:3], hp[i]) and np.array_equal(out[3:5], hv[i])


def _rk4(model, x, u, dt):
    f = lambda z: model.f(z) + model.g(z) @ u  # noqa: E731
    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


@pytest.mark.parametrize("barrier_name", ["c3bf", "c3bf-horizon"])
@pytest.mark.parametrize("model_name", ["point2d", "point3d", "unicycle", "bicycle", "quadrotor"])
def test_lie_derivatives_near_rest_match_finite_differences_with_the_obstacle_moving(model_name, barrier_name):
    """``L_f h + L_g h u`` against a central difference of ``h`` along the model's trajectory, the obstacle moving
    at (almost) the robot's velocity, so that ``|v_rel|`` lies in the tilted zone, the blend and just beyond
    (0 to 25 eps).  Inputs of ~1e-7 and steps of 1e-6 s keep ``v_rel`` within ~1e-7 m/s of its value over the
    difference (``psi`` curves on the scale ``delta = 2.5e-6`` m/s)."""
    model = c3bf.make_model(model_name)
    barrier = c3bf.make_barrier(barrier_name, tau=1.5) if barrier_name == "c3bf-horizon" else c3bf.make_barrier(
        barrier_name)
    rng = np.random.default_rng(len(model_name) * 13 + len(barrier_name))
    eps = base_module.SPEED_EPS
    d = model.dim
    worst = 0.0
    for trial in range(12):
        x = np.zeros(model.n)
        if model_name == "unicycle":
            x[2:5] = [rng.uniform(-3, 3), rng.uniform(0.05, 0.2), rng.uniform(-0.5, 0.5)]
        elif model_name == "bicycle":  # slow (v_v = c_dot - v_rel would cancel ~1e-16 |v_v| in v_rel)
            x[2:4] = [rng.uniform(-3, 3), rng.uniform(1e-4, 1e-3)]
        elif model_name == "quadrotor":
            x[2] = 1.0
            x[3:6] = rng.normal(size=3) * 0.3
            x[6:9] = rng.normal(size=3) * 0.1
            x[9:12] = rng.normal(size=3) * 0.2
        else:
            x[d:] = rng.normal(size=d) * 3e-4
        pk = model.point(x)
        r = rng.uniform(0.2, 0.6)
        p = rng.normal(size=d)
        p *= rng.uniform(1.3, 4.0) * (r + model.default_radius) / np.linalg.norm(p)
        dv = rng.normal(size=d)
        dv *= rng.uniform(0.0, 1.2 * (1.0 + base_module.REST_BLEND)) * eps / np.linalg.norm(dv)
        obs = c3bf.Obstacle(pk.position + p, velocity=pk.velocity + dv, radius=r)
        # tiny inputs: at |v_rel| ~ eps every term of dh/dt (psi_p's included) is ~ eps^2, and none may hide
        u = rng.uniform(-1.0, 1.0, model.m) * 1e-7
        if model_name == "quadrotor":
            u = u + model.hover_thrust  # per rotor
        lie = barrier.lie(model, x, obs)
        dt = 1e-6
        hp = barrier.lie(model, _rk4(model, x, u, dt), obs.at(dt)).h
        hm = barrier.lie(model, _rk4(model, x, u, -dt), obs.at(-dt)).h
        fd = (hp - hm) / (2 * dt)
        rate = lie.Lf_h + lie.Lg_h @ u
        scale = abs(lie.Lf_h) + float(np.abs(lie.Lg_h * u).sum()) + 1e-15
        worst = max(worst, abs(rate - fd) / max(abs(fd), scale))
    assert worst < 1e-5, worst


@pytest.mark.parametrize("model_name", ["point2d", "point3d", "unicycle", "bicycle", "quadrotor"])
def test_compiled_single_call_matches_the_reference_path_at_rest(model_name):
    """End to end at rest (the tilted slope decides the step): the compiled single call (limits off, the path
    it covers) and the NumPy reference path give the same input and barrier terms."""
    pytest.importorskip("numba", reason="the compiled single call needs numba (extra 'fast')")
    from c3bf.filter import single as single_module

    model = c3bf.make_model(model_name)
    filt = c3bf.SafetyFilter(model, "c3bf", limits=False, margin=0.02)
    if single_module.USE_COMPILED:
        assert filt._compiled is not None
    rng = np.random.default_rng(len(model_name))
    d = model.dim
    for _ in range(10):
        x = np.zeros(model.n)
        if model_name == "quadrotor":
            x[2] = 1.0
        elif model_name in ("unicycle", "bicycle"):
            x[2] = rng.uniform(-math.pi, math.pi)
        pk = model.point(x)
        obs = []
        for _ in range(3):
            p = rng.normal(size=d)
            obs.append(c3bf.Obstacle(pk.position + rng.uniform(1.0, 4.0) * p / np.linalg.norm(p),
                                     radius=rng.uniform(0.1, 0.4)))
        u_ref = rng.uniform(model.u_min, model.u_max)
        u1, i1 = filt(x, u_ref, obs)
        u2, i2 = filt.call_reference(x, u_ref, obs)
        assert i1.status == i2.status
        np.testing.assert_allclose(u1, u2, rtol=0, atol=1e-9 * (1 + np.abs(u2).max()))
        np.testing.assert_allclose(i1.h, i2.h, rtol=0, atol=1e-15)
        np.testing.assert_allclose(i1.Lg_h, i2.Lg_h, rtol=1e-12, atol=1e-12)
