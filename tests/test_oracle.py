"""The avoidability oracle (c3bf.study.oracle): known answers, sound witnesses and bounds, determinism, errors."""

from __future__ import annotations

import numpy as np
import pytest

from c3bf.errors import C3BFInputError
from c3bf.models.base import make_model
from c3bf.sim.integrate import hold
from c3bf.study.generators import generate_samples
from c3bf.study.oracle import (
    SUPPORTED_MODELS,
    Encounter,
    avoidable,
    known_answer_encounters,
    oracle_error_rate,
    reachable_sets,
)


def test_known_answers_are_all_decided_and_right():
    res = oracle_error_rate()
    assert res["n"] == len(known_answer_encounters()) >= 30
    wrong = [c for c in res["cases"] if c["verdict"] != c["truth"]]
    assert res["errors"] == 0 and res["error_rate"] == 0.0, wrong
    assert res["unknown"] == 0, wrong
    # both answers are represented, on every model
    for m in SUPPORTED_MODELS:
        truths = {c["truth"] for c in res["cases"] if c["model"] == m}
        assert truths == {"avoidable", "unavoidable"}


def test_limits_decide_the_chasing_wall():
    cases = [c for c in known_answer_encounters(("point2d",)) if c.name.startswith("chasing wall")]
    assert len(cases) == 2
    enc = cases[0].encounter
    assert avoidable("point2d", [enc], limits=True)[0].verdict == "unavoidable"
    assert avoidable("point2d", [enc], limits=False)[0].verdict == "avoidable"


def _study_samples(model, seed, n):
    if model == "quadrotor":
        from c3bf.study.claims_tasks import quadrotor_sample

        return [quadrotor_sample(seed, i) for i in range(n)]
    return generate_samples(model, seed, n)


@pytest.mark.parametrize("model", ["point2d", "unicycle", "bicycle", "quadrotor"])
def test_witnesses_replay_clear_and_within_limits(model):
    """A witness re-simulated eight times finer (plain zero-order hold, no governor) stays clear and within limits."""
    mdl = make_model(model)
    samples = _study_samples(model, 3, 6 if model != "quadrotor" else 4)
    res = avoidable(model, samples)
    checked = 0
    for s, v in zip(samples, res.verdicts):
        if v.verdict != "avoidable":
            continue
        assert v.witness is not None and v.witness.shape[1] == mdl.m
        assert np.all(v.witness >= mdl.u_min - 1e-12) and np.all(v.witness <= mdl.u_max + 1e-12)
        x = s.x0.astype(float)
        dt = 0.02 if model == "quadrotor" else 0.05
        worst = np.inf
        states = []
        for k, u in enumerate(v.witness):
            for j in range(8):
                x = hold(mdl.plant().dynamics, x, u, dt / 8, 1)
                t = k * dt + (j + 1) * dt / 8
                p = mdl.position(x)
                c = s.centers + t * s.velocities
                worst = min(worst, float((np.linalg.norm(p - c, axis=1) - s.radii - mdl.default_radius).min()))
                states.append(x)
        assert worst > 0.0, (s.index, worst)
        # the certified clearance is a lower bound of the clearance between samples too
        assert v.clearance <= worst, (s.index, v.clearance, worst)
        X = np.array(states)
        if model == "unicycle":
            q = mdl.limit_values()
            assert X[:, 3].max() <= q["v_max"] + 1e-9 and X[:, 3].min() >= -q["v_rev"] - 1e-9
            assert np.abs(X[:, 4]).max() <= q["omega_max"] + 1e-9
        elif model == "bicycle":
            q = mdl.limit_values()
            assert q["v_min"] - 1e-9 <= X[:, 3].min() and X[:, 3].max() <= q["v_max"] + 1e-9
        elif model == "quadrotor":
            q = mdl.limit_values()
            assert np.linalg.norm(X[:, 3:6], axis=1).max() <= q["v_max"]
            assert np.abs(X[:, 6:8]).max() <= q["tilt_max"] and np.abs(X[:, 11]).max() <= q["yaw_rate_max"]
        else:
            assert np.linalg.norm(X[:, 2:], axis=1).max() <= mdl.limit_values()["v_max"] + 1e-9
        checked += 1
    assert checked >= (3 if model == "quadrotor" else 4)


@pytest.mark.parametrize("model", [m for m in SUPPORTED_MODELS if m != "quadrotor"])
@pytest.mark.parametrize("limits", [True, False])
def test_reachable_sets_contain_random_trajectories(model, limits):
    """The certificate's reachable sets hold every simulated admissible trajectory (the bound is sound)."""
    from c3bf.study.oracle import _govern

    mdl = make_model(model)
    rng = np.random.default_rng(7)
    B, N, dt, sub = 64, 40, 0.05, 4
    x0 = np.zeros(mdl.n)
    if model in ("point2d", "point3d"):
        x0[mdl.dim] = 0.6
    else:
        x0[3] = 0.5 * (mdl.limit_values()["v_max"])
    t = np.arange(N * sub + 1) * dt / sub
    rho, mid, half = reachable_sets(mdl, x0, t, limits=limits)
    x = np.repeat(x0[None], B, axis=0)
    p0 = mdl.position(x0)
    k = 0
    # extreme and random inputs; the governor keeps the limits as the oracle's admissible set requires
    ext = np.where(rng.random((B, N, mdl.m)) < 0.5, mdl.u_min, mdl.u_max)
    for i in range(N):
        u = _govern(mdl, x, ext[:, i], dt, limits)
        for _ in range(sub):
            x = hold(mdl.plant().dynamics, x, u, dt / sub, 1)
            k += 1
            p = mdl.position(x)
            assert np.all(np.linalg.norm(p - p0, axis=1) <= rho[k] + 1e-9)
            if mid is not None:
                assert np.all(np.abs(p - mid[k]) <= half[k] + 1e-9)


def test_deterministic_and_independent_of_workers():
    samples = generate_samples("point2d", 5, 4)
    a = avoidable("point2d", samples, seed=11)
    b = avoidable("point2d", samples, seed=11, n_jobs=2)
    assert [v.verdict for v in a.verdicts] == [v.verdict for v in b.verdicts]
    for va, vb in zip(a.verdicts, b.verdicts):
        assert va.clearance == vb.clearance
        if va.witness is not None:
            np.testing.assert_array_equal(va.witness, vb.witness)
    assert sum(a.counts().values()) == 4 and a.avoidable.shape == (4,)


def test_bad_input_is_one_clear_error():
    with pytest.raises(C3BFInputError, match="expected a model among"):
        avoidable("bicycle-steer", [])
    with pytest.raises(C3BFInputError, match="x0, centers"):
        avoidable("point2d", [object()])
    bad = Encounter(np.zeros(4), np.zeros((2, 2)), np.zeros((1, 2)), np.ones(2), 5.0)
    with pytest.raises(C3BFInputError, match="centers and velocities"):
        avoidable("point2d", [bad])
    neg = Encounter(np.zeros(4), np.ones((1, 2)), np.zeros((1, 2)), -np.ones(1), 5.0)
    with pytest.raises(C3BFInputError, match="radii"):
        avoidable("point2d", [neg])
    with pytest.raises(C3BFInputError):
        avoidable("point2d", [], n_jobs=0)
    with pytest.raises(C3BFInputError):
        avoidable("point2d", [], limits="yes")


@pytest.mark.parametrize("limits", [True, False])
def test_quadrotor_reachable_balls_contain_random_flights(limits):
    """Every ball of the quadrotor's certificate holds simulated flights: tumbling random thrusts without limits,
    random velocity commands of the witness controller that keep the limits with them."""
    from c3bf.study.oracle import _limits_ok, _QuadWitness, reachable_balls

    mdl = make_model("quadrotor")
    rng = np.random.default_rng(3)
    B, N, dt, sub = 48, 60, 0.02, 2
    x0 = np.zeros(12)
    x0[2], x0[3], x0[4], x0[8] = 1.0, 0.5, -0.3, 0.4
    t = np.arange(N * sub + 1) * dt / sub
    balls = reachable_balls(mdl, x0, t, limits=limits)
    assert len(balls) == 2
    x = np.repeat(x0[None], B, axis=0)
    ctrl = _QuadWitness(mdl, x0, limits)
    cmds = rng.uniform(-3.0, 3.0, (B, N // 10 + 1, 3))
    thr = np.where(rng.random((B, N, 4)) < 0.5, mdl.u_min, mdl.u_max)
    ok = np.ones(B, dtype=bool)
    P = [mdl.position(x)]
    for i in range(N):
        u = ctrl(x, cmds[:, i // 10]) if limits else thr[:, i]
        for _ in range(sub):
            x = hold(mdl.plant().dynamics, x, u, dt / sub, 1)
            ok &= _limits_ok(mdl, x, x0, True, tol=0.0)
            P.append(mdl.position(x))
    P = np.array(P)  # (T, B, 3)
    if limits:
        assert ok.sum() >= B // 2  # the witness controller keeps the limits on most random commands
        P = P[:, ok]
    else:
        assert np.abs(P[-1, :, 2] - P[0, :, 2]).max() > 0.3  # they really tumble away
    for ctr, rad in balls:
        assert np.all(np.linalg.norm(P - ctr[:, None, :], axis=-1) <= rad[:, None] + 1e-9)
    if not limits:
        # the extreme of the thrust ball: upside down at full thrust, falling at g + a_T
        xi = x0.copy()
        xi[6] = np.pi
        ctr, rad = reachable_balls(mdl, xi, t, limits=False)[1]
        x = xi.copy()
        for k in range(1, t.size):
            x = hold(mdl.plant().dynamics, x, mdl.u_max, dt / sub, 1)
            assert np.linalg.norm(mdl.position(x) - ctr[k]) <= rad[k] + 1e-9
        assert np.linalg.norm(mdl.position(x) - ctr[-1]) >= rad[-1] - 2 * mdl.params.l - 1e-6  # on the edge


@pytest.mark.parametrize("model", ["unicycle", "point2d", "bicycle"])
@pytest.mark.parametrize("limits", [True, False])
def test_reachable_support_contains_random_trajectories(model, limits):
    """The support polygon (heading-aware for the unicycle) holds every simulated admissible trajectory."""
    from c3bf.study.oracle import _govern, _polygon_vertices, reachable_sets, reachable_support

    mdl = make_model(model)
    rng = np.random.default_rng(5)
    B, N, dt, sub = 128, 60, 0.05, 4
    x0 = np.zeros(mdl.n)
    if model == "point2d":
        x0[2] = 0.6
    else:
        x0[2], x0[3] = 0.7, 0.5 * mdl.limit_values()["v_max"]
    if model == "unicycle":
        x0[4] = 1.0
    t = np.arange(N * sub + 1) * dt / sub
    nrm, h = reachable_support(mdl, x0, t, limits=limits)
    x = np.repeat(x0[None], B, axis=0)
    p0 = mdl.position(x0)
    ext = np.where(rng.random((B, N // 4 + 1, mdl.m)) < 0.5, mdl.u_min, mdl.u_max)
    k = 0
    for i in range(N):
        u = _govern(mdl, x, ext[:, i // 4], dt, limits)
        for _ in range(sub):
            x = hold(mdl.plant().dynamics, x, u, dt / sub, 1)
            k += 1
            assert np.all((mdl.position(x) - p0) @ nrm.T <= h[k] + 1e-9)
    if model == "unicycle":  # the heading makes it much tighter than the disc
        rho = reachable_sets(mdl, x0, t, limits=limits)[0]
        V = _polygon_vertices(nrm, h[80:81])[0]
        area = 0.5 * abs(np.sum(V[:, 0] * np.roll(V[:, 1], -1) - np.roll(V[:, 0], -1) * V[:, 1]))
        assert area < 0.6 * np.pi * rho[80] ** 2  # 0.40 of it at 1 s


def test_sweep_sets_hold_every_survivor():
    """Random admissible unicycle trajectories in a crowd: at every step of the sweep, each one that has not
    collided yet lies in a cell of the propagated set; all have collided by the certificate's time."""
    from c3bf.study.claims_tasks import _samples
    from c3bf.study.oracle import _govern, _sweep

    mdl = make_model("unicycle")
    enc = Encounter.of(_samples("unicycle", 0, [9])[0], mdl)
    trace = []
    t_cert, _ = _sweep(mdl, enc, True, 0.02, 3.0, trace)
    assert t_cert is not None and trace
    rng = np.random.default_rng(1)
    B, dt, sub = 300, 0.05, 5
    h = dt / sub
    N = int(np.ceil(t_cert / dt)) + 1
    ext = np.where(rng.random((B, N // 5 + 1, 2)) < 0.5, mdl.u_min, mdl.u_max)
    uni = mdl.u_min + (mdl.u_max - mdl.u_min) * rng.random((B, N // 5 + 1, 2))
    U = np.where(rng.random((B, 1, 1)) < 0.5, ext, uni)
    x = np.repeat(enc.x0[None], B, axis=0)
    alive = np.ones(B, dtype=bool)
    rt = enc.radii + mdl.default_radius
    s_max = mdl.limit_values()["v_max"] + mdl.params.l * mdl.limit_values()["omega_max"]  # |p_dot| bound
    checked = 0
    k = 0
    j = 0  # next sweep step
    for i in range(N):
        u = _govern(mdl, x, U[:, i // 5], dt, True)
        for _ in range(sub):
            x = hold(mdl.plant().dynamics, x, u, h, 1)
            k += 1
            p = mdl.position(x)
            c = enc.centers + k * h * enc.velocities
            alive &= (np.linalg.norm(p[:, None] - c[None], axis=-1) - rt).min(axis=1) > 0
            while j < len(trace) and trace[j][0] <= k * h + 1e-12:
                tk, C, delta = trace[j]
                j += 1
                if alive.any():  # alive now, so alive at tk too, and within s_max (k h - tk) of where it was
                    assert len(C)
                    d = np.linalg.norm(p[alive][:, None] - C[None], axis=-1).min(axis=1)
                    assert np.all(d <= delta + s_max * (k * h - tk) + 1e-9)
                    checked += int(alive.sum())
    assert checked >= B and not alive.any()
