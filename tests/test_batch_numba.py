"""The compiled (numba) backends of the batched filter and the batch simulator equal the NumPy backends."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

pytest.importorskip("numba")

import c3bf  # noqa: E402
from c3bf import Obstacle  # noqa: E402
from c3bf.batch import BatchSafetyFilter, obstacle_arrays  # noqa: E402
from c3bf.control import make_reference  # noqa: E402
from c3bf.sim.batch import BatchSimulator, random_scenarios  # noqa: E402
from c3bf.errors import C3BFInputError  # noqa: E402

PLANAR = ("unicycle", "bicycle", "point2d")
BARRIERS = ("c3bf", "hocbf", "ho-sqrt", "ellipse", "c3bf-horizon")
FIELDS = ("h", "Lf_h", "Lg_h", "residual", "active", "slack", "flags", "modified", "r", "status")


def _pair(model, barrier, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # ellipse on acceleration models: relative degree 2 warning
        a = BatchSafetyFilter(model, barrier, backend="numpy", **kw)
        b = BatchSafetyFilter(model, barrier, backend="numba", **kw)
    assert (a.backend, b.backend) == ("numpy", "numba")
    return a, b


def _batch(rng, model, B, N, spread=1.5):
    """Random rows plus rows at rest (low speed), inside an obstacle and in the boundary band."""
    X = rng.normal(size=(B, model.n)) * 0.5
    U = rng.uniform(model.u_min, model.u_max, size=(B, 2)) * 1.2
    C = rng.normal(size=(B, N, 2)) * spread + X[:, None, :2]
    V = rng.normal(size=(B, N, 2)) * 0.3
    R = rng.uniform(0.1, 0.4, size=(B, N))
    if N:
        q = B // 8
        X[:q, 2 if model.name == "point2d" else 3:] = 0.0  # robot at rest ...
        V[:q] = 0.0  # ... and static obstacles: |v| = 0
        pos = model.point(X).position
        C[q : 2 * q, 0] = pos[q : 2 * q] + 0.05  # inside the inflated obstacle
        rad = R[2 * q : 3 * q, 0] + model.default_radius
        C[2 * q : 3 * q, 0] = pos[2 * q : 3 * q] + np.stack([rad * 1.0001, 0 * rad], 1)  # boundary band
    return X, U, C, V, R


def _same(ua, ia, ub, ib):
    np.testing.assert_allclose(ub, ua, rtol=0, atol=1e-9 * (1 + np.abs(ua).max(initial=0)))
    for f in FIELDS:
        x, y = getattr(ia, f), getattr(ib, f)
        if x.dtype.kind == "f":
            np.testing.assert_allclose(y, x, rtol=1e-12, atol=1e-12 * (1 + np.abs(x).max(initial=0)), err_msg=f)
        else:
            assert np.array_equal(x, y), f


@pytest.mark.parametrize("model_name", PLANAR)
@pytest.mark.parametrize("barrier", BARRIERS)
def test_numba_matches_numpy_and_single(model_name, barrier):
    rng = np.random.default_rng(sum(map(ord, model_name + barrier)))
    model = c3bf.make_model(model_name)
    a, b = _pair(model, barrier, gamma=1.3)
    seen, flags, multi = set(), 0, 0
    for N in (0, 1, 4, 12):
        X, U, C, V, R = _batch(rng, model, 96, N)
        ua, ia = a(X, U, C, V, R)
        ub, ib = b(X, U, C, V, R)
        _same(ua, ia, ub, ib)
        seen.update(ib.status.tolist())
        flags |= int(np.bitwise_or.reduce(ib.flags.ravel(), initial=0))
        for i in range(0, 96, 3):  # and the single-state filter, row by row
            obs = [Obstacle(C[i, j], velocity=V[i, j], radius=R[i, j]) for j in range(N)]
            us, si = b.single(X[i], U[i], obs)
            assert ib.status[i] == si.status, (N, i)
            np.testing.assert_allclose(ub[i], us, rtol=0, atol=1e-9 * (1 + np.abs(us).max()))
            np.testing.assert_allclose(ib.h[i], si.h, rtol=1e-12, atol=1e-12)
            assert tuple(ib.flag_names(i, j) for j in range(N)) == si.flags
            multi += int(si.status == "optimal" and si.active.sum() >= 2)
    assert {"optimal", "infeasible"} <= seen
    assert flags & c3bf.barriers.FLAG_INSIDE
    if barrier == "c3bf":
        assert multi >= 1
        assert flags & c3bf.barriers.FLAG_LOW_SPEED and flags & c3bf.barriers.FLAG_BOUNDARY_BAND
    if barrier == "ellipse" and model_name != "bicycle":
        assert flags & c3bf.barriers.FLAG_NO_INPUT


def test_numba_options_and_ellipses():
    rng = np.random.default_rng(7)
    model = c3bf.make_model("unicycle")
    Q = rng.normal(size=(2, 2))
    for kw in ({"weights": [0.5, 3.0]}, {"weights": Q @ Q.T + np.eye(2)}, {"u_min": [-0.3, -np.inf], "u_max": [0.5, np.inf]},
               {"u_min": -np.inf, "u_max": np.inf}, {"margin": 0.05, "robot_radius": 0.2, "gamma": 0.4}):
        a, b = _pair(model, "c3bf", **kw)
        for N in (1, 5):
            args = _batch(rng, model, 80, N)
            _same(*a(*args), *b(*args))
    bike = c3bf.make_model("bicycle")
    a, b = _pair(bike, "ellipse")
    obs = [Obstacle([1.0, 0.5], velocity=[-0.2, 0.0], axes=[0.4, 0.2]), Obstacle([-1.0, 0.0], axes=[0.3, 0.5])]
    arr = obstacle_arrays(obs)
    X = rng.normal(size=(50, 4))
    U = rng.normal(size=(50, 2)) * 0.3
    args = (X, U, arr["centers"], arr["velocities"], arr["radii"], arr["axes"])
    ub, ib = b(*args)
    _same(*a(*args), ub, ib)
    for i in range(50):
        us, si = b.single(X[i], U[i], obs)
        np.testing.assert_allclose(ub[i], us, atol=1e-9)
        np.testing.assert_allclose(ib.h[i], si.h, rtol=1e-12, atol=1e-12)


def test_backend_selection_and_errors():
    model = c3bf.make_model("unicycle")
    assert BatchSafetyFilter(model).backend == "numba"  # auto, numba importable
    assert BatchSafetyFilter(c3bf.make_model("point3d"), "c3bf-projection").backend == "numba"  # 3D only

    class Shifted(type(model)):  # a subclass may change the kinematics: the general kernel, fed by its point()
        pass

    sub = Shifted()
    assert BatchSafetyFilter(sub).backend == "numba" and not BatchSafetyFilter(sub)._planar_kernel
    assert BatchSafetyFilter(model)._planar_kernel
    from c3bf.barriers.cone import CollisionConeCBF

    class MyBarrier(CollisionConeCBF):  # a subclass may change h: not compiled
        name = "my-c3bf"

    assert BatchSafetyFilter(model, MyBarrier()).backend == "numpy"
    with pytest.raises(C3BFInputError, match="backend='numba'"):
        BatchSafetyFilter(model, MyBarrier(), backend="numba")
    with pytest.raises(C3BFInputError, match="backend"):
        BatchSafetyFilter(model, backend="cuda")
    bf = BatchSafetyFilter(model, backend="numba")
    X, U = np.zeros((3, 5)), np.zeros((3, 2))
    with pytest.raises(C3BFInputError, match="centers: expected finite"):
        bf(X, U, np.full((1, 2), np.nan), radii=[0.2])
    with pytest.raises(C3BFInputError, match="radii and axes > 0"):
        bf(X, U, np.ones((1, 2)), radii=[0.0])
    with pytest.raises(C3BFInputError, match="axes: expected finite"):
        bf(X, U, np.ones((1, 2)), radii=[0.1], axes=[[0.1, np.inf]])
    with pytest.raises(C3BFInputError, match="at most 20"):
        bf(X, U, np.ones((21, 2)), radii=np.full(21, 0.1))


@pytest.mark.parametrize("model_name", PLANAR)
def test_compiled_reference_law_equals_control(model_name):
    """The compiled goal laws are c3bf.control's, row by row, incl. the unicycle's stop and fold radii."""
    from c3bf._numba.sim import NumbaLoop

    model = c3bf.make_model(model_name)
    rng = np.random.default_rng(len(model_name))
    B = 400
    X0 = rng.normal(size=(B, model.n))
    G = rng.normal(size=(B, 2)) * 2.0
    sim = BatchSimulator(model, None, backend="numba")
    X = rng.normal(size=(B, model.n))
    near = slice(0, B // 2)  # reference points within 0.5 m of the goal: stop and fold radii, slow-down
    pos = model.point(X).position
    G_at = G.copy()
    G_at[near] = pos[near] + rng.uniform(-0.35, 0.35, size=(B // 2, 2))
    loop = NumbaLoop(sim, X0, G_at)
    rows = np.arange(B)
    U = loop.reference(0.0, X, rows)
    for i in rows:
        ref = make_reference(model, X0[i], {"type": "goal", "goal": G_at[i]})
        np.testing.assert_allclose(U[i], ref(0.0, X[i]), rtol=0, atol=1e-12, err_msg=str(i))
    sub = rows[::7]
    np.testing.assert_array_equal(loop.reference(0.0, X[sub], sub), U[sub])


@pytest.mark.parametrize("model_name", PLANAR)
def test_closed_loop_identical_between_backends(model_name):
    sc = random_scenarios(model_name, 24, 6, seed=11, half_width=0.6)
    horizon = np.linspace(0.5, 2.0, 24)
    mask = np.random.default_rng(3).random((24, 6)) < 0.7
    for barrier in ("c3bf", "ho-sqrt", None):
        kw = dict(duration=2.0, stop_clearance=-1e-3)
        ra = BatchSimulator(model_name, barrier, backend="numpy", **kw).run(**sc, mask=mask, horizon=horizon, record=True)
        rb = BatchSimulator(model_name, barrier, backend="numba", **kw).run(**sc, mask=mask, horizon=horizon, record=True)
        assert (ra.meta["backend"], rb.meta["backend"]) == ("numpy", "numba")
        for f in ("final_state", "path_length", "peak_speed", "positions"):
            np.testing.assert_allclose(getattr(rb, f), getattr(ra, f), rtol=1e-9, atol=1e-9, err_msg=f)
        # both loops check the clearance after and between the RK4 steps (c3bf.sim.clearance)
        np.testing.assert_allclose(rb.min_clearance, ra.min_clearance, rtol=0, atol=1e-9)
        for f in ("collided", "crashed", "reached_goal", "infeasible_steps", "modified_steps", "steps"):
            assert np.array_equal(getattr(rb, f), getattr(ra, f)), f
        np.testing.assert_array_equal(rb.time_to_goal, ra.time_to_goal)
        assert len(set(rb.steps.tolist())) > 3  # per-sample horizons
        assert barrier != "c3bf" or rb.modified_steps.sum() > 0  # the filter acted


@pytest.mark.parametrize("model_name", PLANAR)
@pytest.mark.parametrize("substeps", [1, 3])
@pytest.mark.parametrize("barrier", [None, "c3bf"])
def test_compiled_loop_checks_the_clearance_between_rk4_steps(model_name, substeps, barrier):
    # an obstacle at 10 m/s passes 0.6 m from the robot at t = 0.125 s, between the control instants
    # 0.1 and 0.15 s: the minimum clearance falls between two checks, and both backends find it
    model = c3bf.make_model(model_name)
    x0 = np.zeros((1, model.n))
    C = np.array([[[-1.25, 0.6], [3.0, -2.0]]])
    V = np.array([[[10.0, 0.0], [0.0, 0.0]]])
    R = np.array([[0.1, 0.1]])
    sims = [BatchSimulator(model_name, barrier, duration=0.5, control_dt=0.05, substeps=substeps, backend=be)
            for be in ("numpy", "numba")]
    ra, rb = (sim.run(x0, np.array([[2.0, 0.0]]), C, V, R, record=True) for sim in sims)
    assert (ra.meta["backend"], rb.meta["backend"]) == ("numpy", "numba")
    np.testing.assert_allclose(rb.min_clearance, ra.min_clearance, rtol=0, atol=1e-9)
    P = ra.positions[:, 0]  # p_v at the control instants
    t = 0.05 * np.arange(P.shape[0])
    at_instants = np.linalg.norm(C[0, 0] + V[0, 0] * t[:, None] - P, axis=1) - R[0, 0] - sims[0].robot_radius
    assert ra.min_clearance[0] < at_instants.min() - 0.02  # the minimum is between the checks


def test_closed_loop_with_infeasible_steps():
    """The DAQP least-violation rows inside the compiled loop: same counts and states as NumPy."""
    sc = random_scenarios("bicycle", 30, 8, seed=3)
    ra = BatchSimulator("bicycle", "c3bf", duration=2.0, backend="numpy").run(**sc)
    rb = BatchSimulator("bicycle", "c3bf", duration=2.0, backend="numba").run(**sc)
    assert ra.infeasible_steps.sum() > 0
    assert np.array_equal(ra.infeasible_steps, rb.infeasible_steps)
    np.testing.assert_allclose(rb.final_state, ra.final_state, rtol=1e-9, atol=1e-9)


def test_parallel_kernel_equals_serial():
    rng = np.random.default_rng(5)
    model = c3bf.make_model("bicycle")
    args = _batch(rng, model, 300, 9)
    serial = BatchSafetyFilter(model, "c3bf", backend="numba")
    par = BatchSafetyFilter(model, "c3bf", backend="numba", parallel=True)
    assert not serial.parallel and par.parallel
    _same(*serial(*args), *par(*args))
    sc = random_scenarios("unicycle", 40, 5, seed=2)
    ra = BatchSimulator("unicycle", duration=1.0, backend="numba").run(**sc)
    psim = BatchSimulator("unicycle", duration=1.0, backend="numba", parallel=True)
    assert psim.filter.parallel
    rb = psim.run(**sc)
    np.testing.assert_array_equal(ra.final_state, rb.final_state)
    np.testing.assert_array_equal(ra.min_clearance, rb.min_clearance)


@pytest.mark.parametrize("model_name", ("unicycle", "bicycle", "bicycle-exact", "point2d"))
def test_planar_kinematics_kernel_equals_model_point(model_name):
    """The compiled reference-point kinematics == model.point, state by state (p_v, v_v, a_0, B_v, B_p)."""
    from c3bf.batch import _kernels
    from c3bf.batch.filter import _numba_model

    model = c3bf.make_model(model_name)
    kind, param = _numba_model(model)
    X = np.random.default_rng(3).normal(size=(200, model.n)) * 2.0
    pk = model.point(X)
    for i, x in enumerate(X):
        out = _kernels.point(int(kind), param, x)
        np.testing.assert_allclose(out[0:2], pk.position[i], rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(out[2:4], pk.velocity[i], rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(out[4:6], pk.accel_drift[i], rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(np.reshape(out[6:10], (2, 2)), pk.accel_input[i], rtol=1e-14, atol=1e-14)
        Bp = np.zeros((2, 2)) if pk.vel_input is None else pk.vel_input[i]
        assert out[14] == (pk.vel_input is not None)
        np.testing.assert_allclose(np.reshape(out[10:14], (2, 2)), Bp, rtol=1e-14, atol=1e-14)


@pytest.mark.parametrize("tau", (None, 0.8))
def test_horizon_barrier_kernels_equal_value_and_grad(tau):
    """The compiled c3bf-horizon (planar barrier() and any-d barrier_nd()) == HorizonC3BF.value_and_grad, row by row.

    Rows cover the closest approach beyond the horizon (w > 0, outside and inside the
    obstacle), within it, moving apart, at rest, and per-obstacle default horizons.
    """
    from c3bf.batch import _kernels
    from c3bf.batch.filter import BarrierKind, _numba_barrier, _numba_consts

    hz = c3bf.make_barrier("c3bf-horizon", tau=tau, v_max=0.7)
    kind, param = _numba_barrier(hz)
    assert kind == BarrierKind.HORIZON
    consts = _numba_consts(None)
    rng = np.random.default_rng(11)
    beyond = 0
    for d in (2, 3):
        M = 400
        r = rng.uniform(0.05, 1.5, M)
        p = rng.normal(size=(M, d)) * 3.0
        v = rng.normal(size=(M, d)) * rng.choice([1e-4, 0.05, 0.5, 2.0], size=(M, 1))
        p[:40] *= (0.5 * r[:40] / np.linalg.norm(p[:40], axis=1))[:, None]  # inside
        v[40:80] = -p[40:80] * 0.05  # heading straight in, slowly: closest approach late
        v[80:100] = 0.0
        h, hp, hv, flags = hz.value_and_grad(p, v, r, None)
        w = -np.einsum("ij,ij->i", p, v) - hz.horizon(r) * np.einsum("ij,ij->i", v, v)
        beyond += int((w > 0).sum())
        gp, gv = np.empty(d), np.empty(d)
        for i in range(M):
            hn, fn = _kernels.barrier_nd(int(kind), param, p[i], v[i], r[i], np.zeros(d), consts, gp, gv)
            np.testing.assert_allclose([hn, *gp, *gv], [h[i], *hp[i], *hv[i]], rtol=1e-13, atol=1e-13)
            assert fn == flags[i]
            if d == 2:
                out = _kernels.barrier(int(kind), param, p[i, 0], p[i, 1], v[i, 0], v[i, 1], r[i], 0.0, 0.0, consts)
                np.testing.assert_allclose(out[:5], [h[i], *hp[i], *hv[i]], rtol=1e-13, atol=1e-13)
                assert out[5] == flags[i]
    assert beyond >= 100  # the horizon term is exercised, not only the plain C3BF part
