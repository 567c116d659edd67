"""Lie derivatives of every barrier x model pair against two independent references.

1. A central finite difference of ``lie.h`` along the true model trajectory
   (RK4 of ``f + g u``) with the obstacle *moving* (``obstacle.at(t)``).
2. Sympy: the reference point ``p_v(x)``, ``v_v(x)`` written straight from the
   paper (unicycle eq. 12-13, bicycle eq. 16-17, quadrotor eq. 19 with
   ``R = Rz(psi) Ry(theta) Rx(phi)`` and body rates ``R_dot = R [omega]_x``,
   point masses), ``f`` and ``g`` from the paper's eqs. (1), (4), (5), (24)
   and each barrier ``h(p, v)``; the derivative is taken symbolically and
   composed by the chain rule with the obstacle centre ``c(t) = c0 + cdot t``.
3. The two known bugs (obstacle-motion term dropped; bicycle beta term dropped)
   must be rejected by the finite-difference check.
"""

from __future__ import annotations

import zlib

import numpy as np
import pytest
import sympy as sp

import c3bf
from c3bf.barriers import base as base_module
from c3bf.barriers import cone as cone_module
from c3bf.models import mixer_matrix

MODELS = ("unicycle", "bicycle", "quadrotor", "point2d", "point3d")
BARRIERS = ("c3bf", "c3bf-projection", "c3bf-horizon", "hocbf", "ho-sqrt", "ellipse")
PAIRS = [
    (m, b)
    for m in MODELS
    for b in BARRIERS
    if not (b == "c3bf-projection" and m in ("unicycle", "bicycle", "point2d"))
]
FD_TOL = 1e-5
SYM_TOL = 1e-8
TRIALS = 12


def _fd_rate(tools, model, barrier, x, u, obs, dt):
    xp = tools.rk4(model, x, u, dt)
    xm = tools.rk4(model, x, u, -dt)
    hp = barrier.lie(model, xp, obs.at(dt)).h
    hm = barrier.lie(model, xm, obs.at(-dt)).h
    return (hp - hm) / (2 * dt)


def _dt(model_name):
    return 1e-5 if model_name == "quadrotor" else 1e-4


def _sample(tools, model_name, barrier_name, rng, moving=True):
    """A (model, x, u, obstacle, lie) sample away from the regularisation bands."""
    model = c3bf.make_model(model_name)
    barrier = c3bf.make_barrier(barrier_name)
    while True:
        x = tools.random_state(model_name, model, rng)
        obs = tools.random_obstacle(barrier_name, model, x, rng, moving=moving)
        lie = barrier.lie(model, x, obs)
        P = np.eye(model.dim)
        if barrier_name == "c3bf-projection":
            P = P - np.outer(obs.axis, obs.axis)
        pp, vp = P @ lie.p, P @ lie.v
        if np.linalg.norm(pp) > 1.1 * lie.r and np.linalg.norm(vp) > 0.05:
            used = barrier
            if barrier_name == "c3bf-horizon":
                used, lie = _horizon_case(model, x, obs, lie, rng)
                if used is None:
                    continue
            u = rng.uniform(model.u_min, model.u_max)
            return model, used, x, u, obs, lie


def _horizon_case(model, x, obs, lie, rng):
    """c3bf-horizon with ``tau`` drawn so that both branches are exercised: half the samples
    with the closest approach beyond the horizon (``tau`` = 0.2-0.8 ``t_c``, the added term
    active), half with it inside (``tau`` = 1.3-3 ``t_c``, or a receding obstacle: ``h = h_c3bf``)."""
    t_c = -(lie.p @ lie.v) / (lie.v @ lie.v)
    beyond = rng.uniform() < 0.5
    if beyond and t_c <= 0:
        return None, None
    tau = (rng.uniform(0.2, 0.8) if beyond else rng.uniform(1.3, 3.0)) * t_c if t_c > 0 else rng.uniform(0.5, 3.0)
    barrier = c3bf.make_barrier("c3bf-horizon", tau=tau)
    return barrier, barrier.lie(model, x, obs)


def _rel_err(value, reference, lie, u):
    scale = abs(lie.Lf_h) + float(np.abs(lie.Lg_h * u).sum()) + 1e-6
    return abs(value - reference) / max(abs(reference), scale)


# ---------------------------------------------------------------------------- 1a
@pytest.mark.parametrize("model_name,barrier_name", PAIRS)
def test_lie_matches_finite_difference_moving_obstacle(tools, model_name, barrier_name):
    rng = np.random.default_rng(zlib.crc32(f"{model_name}/{barrier_name}".encode()))
    errs = []
    for _ in range(TRIALS):
        model, barrier, x, u, obs, lie = _sample(tools, model_name, barrier_name, rng)
        assert not obs.is_static
        fd = _fd_rate(tools, model, barrier, x, u, obs, _dt(model_name))
        errs.append(_rel_err(lie.Lf_h + lie.Lg_h @ u, fd, lie, u))
    assert max(errs) < FD_TOL, f"{model_name}/{barrier_name}: max rel err {max(errs):.2e}"


# ---------------------------------------------------------------------------- 1b
def _rot(phi, th, psi):
    Rx = sp.Matrix([[1, 0, 0], [0, sp.cos(phi), -sp.sin(phi)], [0, sp.sin(phi), sp.cos(phi)]])
    Ry = sp.Matrix([[sp.cos(th), 0, sp.sin(th)], [0, 1, 0], [-sp.sin(th), 0, sp.cos(th)]])
    Rz = sp.Matrix([[sp.cos(psi), -sp.sin(psi), 0], [sp.sin(psi), sp.cos(psi), 0], [0, 0, 1]])
    return Rz * Ry * Rx


def _skew(w):
    return sp.Matrix([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


class SymModel:
    """Numeric callables built once from sympy expressions of one model.

    ``pv(x)``, ``vv(x)``, ``Jp(x) = dp_v/dx``, ``Jv(x) = dv_v/dx``, ``f(x)``, ``g(x)``.
    """

    def __init__(self, name: str, model) -> None:
        prm = model.params
        if name == "unicycle":
            X = sp.symbols("x y th v w")
            x, y, th, v, w = X
            l = prm.l
            pv = sp.Matrix([x + l * sp.cos(th), y + l * sp.sin(th)])  # eq. (12)
            vv = sp.Matrix([v * sp.cos(th) - l * sp.sin(th) * w, v * sp.sin(th) + l * sp.cos(th) * w])  # eq. (13)
            f = sp.Matrix([v * sp.cos(th), v * sp.sin(th), w, 0, 0])  # eq. (1)
            g = sp.Matrix([[0, 0], [0, 0], [0, 0], [1, 0], [0, 1]])
        elif name == "bicycle":
            X = sp.symbols("x y th v")
            x, y, th, v = X
            pv = sp.Matrix([x, y])  # eq. (16)
            vv = sp.Matrix([v * sp.cos(th), v * sp.sin(th)])  # eq. (17), heading velocity
            f = sp.Matrix([v * sp.cos(th), v * sp.sin(th), 0, 0])  # eq. (4)
            g = sp.Matrix([[0, -v * sp.sin(th)], [0, v * sp.cos(th)], [0, v / prm.l_r], [1, 0]])
        elif name == "quadrotor":
            X = sp.symbols("x y z vx vy vz phi th psi w1 w2 w3")
            pos, vel = sp.Matrix(X[0:3]), sp.Matrix(X[3:6])
            phi, th, psi = X[6:9]
            w = sp.Matrix(X[9:12])
            R = _rot(phi, th, psi)
            e3l = sp.Matrix([0, 0, prm.l])
            pv = pos + R * e3l  # eq. (19)
            vv = vel + R * _skew(w) * e3l  # d/dt of eq. (19), R_dot = R [w]x (body rates)
            Imat = sp.diag(*prm.inertia)
            M = sp.Matrix(mixer_matrix(prm.layout, prm.arm, prm.c_tau))
            wdot_drift = -Imat.inv() * w.cross(Imat * w)
            # Euler rates: R^T dR/dt = [w]x  =>  w = E(eta) eta_dot, with E from R itself
            self._E = sp.lambdify([X], self._euler_map(R, (phi, th, psi)), "numpy")
            f_top = sp.Matrix.vstack(vel, sp.Matrix([0, 0, -prm.g]))
            f = sp.Matrix.vstack(f_top, sp.zeros(3, 1), wdot_drift)  # eta_dot filled numerically
            gpos = R * sp.Matrix([[0, 0, 0, 0], [0, 0, 0, 0], [1, 1, 1, 1]]) / prm.mass
            g = sp.Matrix.vstack(sp.zeros(3, 4), gpos, sp.zeros(3, 4), Imat.inv() * M)
        else:
            d = model.dim
            X = sp.symbols(" ".join(model.state_names))
            pv = sp.Matrix(X[:d])
            vv = sp.Matrix(X[d:])
            f = sp.Matrix.vstack(sp.Matrix(X[d:]), sp.zeros(d, 1))
            g = sp.Matrix.vstack(sp.zeros(d, d), sp.eye(d))
        Xm = sp.Matrix(X)
        self.name = name
        self._pv = sp.lambdify([X], pv, "numpy")
        self._vv = sp.lambdify([X], vv, "numpy")
        self._Jp = sp.lambdify([X], pv.jacobian(Xm), "numpy", cse=True)
        self._Jv = sp.lambdify([X], vv.jacobian(Xm), "numpy", cse=True)
        self._f = sp.lambdify([X], f, "numpy")
        self._g = sp.lambdify([X], g, "numpy")

    @staticmethod
    def _euler_map(R, eta):
        rates = sp.symbols("r0 r1 r2")
        Rdot = sum((R.diff(e) * r for e, r in zip(eta, rates)), sp.zeros(3, 3))
        W = R.T * Rdot  # = [w]x
        wvec = sp.Matrix([W[2, 1], W[0, 2], W[1, 0]])
        return wvec.jacobian(sp.Matrix(rates))

    def pv(self, x):
        return np.asarray(self._pv(x), float).ravel()

    def vv(self, x):
        return np.asarray(self._vv(x), float).ravel()

    def Jp(self, x):
        return np.asarray(self._Jp(x), float)

    def Jv(self, x):
        return np.asarray(self._Jv(x), float)

    def f(self, x):
        out = np.asarray(self._f(x), float).ravel()
        if self.name == "quadrotor":
            E = np.asarray(self._E(x), float)
            out[6:9] = np.linalg.solve(E, np.asarray(x[9:12], float))
        return out

    def g(self, x):
        return np.asarray(self._g(x), float)


class SymBarrier:
    """``h(p, v)``, ``dh/dp``, ``dh/dv`` from sympy (parameters: r, semi-axes A, axis n)."""

    def __init__(self, name: str, d: int) -> None:
        p = sp.Matrix(sp.symbols(f"p0:{d}", real=True))
        v = sp.Matrix(sp.symbols(f"v0:{d}", real=True))
        r = sp.Symbol("r", positive=True)
        A = sp.Matrix(sp.symbols(f"A0:{d}", positive=True))
        n = sp.Matrix(sp.symbols(f"n0:{d}", real=True))

        def norm(z):
            return sp.sqrt((z.T * z)[0])

        tau = sp.Symbol("tau", positive=True)
        if name == "c3bf":
            h = (p.T * v)[0] + norm(v) * sp.sqrt((p.T * p)[0] - r**2)
        elif name == "c3bf-horizon":  # C3BF + w_+^2 / (|v| s - <p, v>), w = -<p, v> - tau |v|^2
            pv, s = (p.T * v)[0], sp.sqrt((p.T * p)[0] - r**2)
            w = -pv - tau * (v.T * v)[0]
            h = pv + norm(v) * s + sp.Piecewise((w**2 / (norm(v) * s - pv), w > 0), (0, True))
        elif name == "c3bf-projection":
            P = sp.eye(d) - n * n.T
            pp, vp = P * p, P * v
            h = (pp.T * vp)[0] + norm(vp) * sp.sqrt((pp.T * pp)[0] - r**2)
        elif name == "hocbf":
            k1 = c3bf.make_barrier("hocbf").k1
            h = 2 * (p.T * v)[0] + k1 * ((p.T * p)[0] - r**2)
        elif name == "ho-sqrt":
            k = c3bf.make_barrier("ho-sqrt").k
            h = (p.T * v)[0] + k * sp.sqrt((p.T * p)[0] - r**2)
        elif name == "ellipse":
            h = sum((p[i] / A[i]) ** 2 for i in range(d)) - 1
        else:  # pragma: no cover
            raise AssertionError(name)
        args = [list(p), list(v), r, list(A), list(n), tau]
        self._h = sp.lambdify(args, h, "numpy")
        self._hp = sp.lambdify(args, sp.Matrix([h]).jacobian(p), "numpy", cse=True)
        self._hv = sp.lambdify(args, sp.Matrix([h]).jacobian(v), "numpy", cse=True)

    def __call__(self, p, v, r, A, n, tau=1.0):
        h = float(self._h(p, v, r, A, n, tau))
        hp = np.asarray(self._hp(p, v, r, A, n, tau), float).ravel()
        hv = np.asarray(self._hv(p, v, r, A, n, tau), float).ravel()
        return h, hp, hv


@pytest.fixture(scope="module")
def sym_models():
    return {name: SymModel(name, c3bf.make_model(name)) for name in MODELS}


@pytest.fixture(scope="module")
def sym_barriers():
    return {(b, d): SymBarrier(b, d) for b in BARRIERS for d in (2, 3) if not (b == "c3bf-projection" and d == 2)}


def sym_lie(sm, sb, model, x, obs, barrier=None):
    """Reference ``h, Lf h, Lg h`` by the chain rule through the symbolic Jacobians."""
    rr = model.default_radius
    c, cdot = obs.center, obs.velocity
    p = c - sm.pv(x)
    v = cdot - sm.vv(x)
    d = model.dim
    n = obs.axis if obs.axis is not None else np.zeros(d)
    # cylinder (projected): its radius; circle/sphere/ellipse: the largest semi-axis; + w/2
    r = obs.radius + rr
    A = obs.axes + rr
    tau = barrier.horizon(r) if hasattr(barrier, "horizon") else 1.0
    h, hp, hv = sb(p, v, r, A, n, tau)
    # p = c - p_v(x), v = cdot - v_v(x), c_dot = cdot, cdot_dot = 0
    dh_dx = -(hp @ sm.Jp(x) + hv @ sm.Jv(x))
    Lf = dh_dx @ sm.f(x) + hp @ cdot
    Lg = dh_dx @ sm.g(x)
    return h, Lf, Lg


def test_symbolic_model_matches_library_functions(tools, sym_models):
    """The sympy f, g, p_v, v_v are the library's (a check of the reference itself)."""
    rng = np.random.default_rng(1)
    for name in MODELS:
        model = c3bf.make_model(name)
        sm = sym_models[name]
        for _ in range(5):
            x = tools.random_state(name, model, rng)
            np.testing.assert_allclose(sm.f(x), model.f(x), rtol=1e-12, atol=1e-10)
            np.testing.assert_allclose(sm.g(x), model.g(x), rtol=1e-12, atol=1e-10)
            pk = model.point(x)
            np.testing.assert_allclose(sm.pv(x), pk.position, rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(sm.vv(x), pk.velocity, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("model_name,barrier_name", PAIRS)
def test_lie_matches_sympy(tools, sym_models, sym_barriers, monkeypatch, model_name, barrier_name):
    # compare the exact barrier: switch the |v| regularisation off (tested separately below)
    monkeypatch.setattr(cone_module, "SPEED_EPS", 0.0)
    monkeypatch.setattr(base_module, "SPEED_EPS", 0.0)  # read at call time by c3bf-horizon
    rng = np.random.default_rng(7 + len(model_name) * 31 + len(barrier_name))
    model = c3bf.make_model(model_name)
    sm = sym_models[model_name]
    sb = sym_barriers[(barrier_name, model.dim)]
    for moving in (False, True):
        for _ in range(6):
            _, barrier, x, u, obs, lie = _sample(tools, model_name, barrier_name, rng, moving=moving)
            h, Lf, Lg = sym_lie(sm, sb, model, x, obs, barrier)
            scale = abs(Lf) + np.abs(Lg).sum() + 1e-9
            assert abs(lie.h - h) <= SYM_TOL * max(1.0, abs(h))
            assert abs(lie.Lf_h - Lf) <= SYM_TOL * scale, (lie.Lf_h, Lf)
            np.testing.assert_allclose(lie.Lg_h, Lg, rtol=0, atol=SYM_TOL * scale)


def test_speed_regularisation_is_small_and_conservative(tools):
    """With the default ``eps`` the C3BF value is below the exact one by at most eps * s."""
    rng = np.random.default_rng(3)
    for model_name in ("unicycle", "point3d"):
        for _ in range(10):
            model, barrier, x, u, obs, lie = _sample(tools, model_name, "c3bf", rng)
            p, v = lie.p, lie.v
            s = np.sqrt(p @ p - lie.r**2)
            exact = p @ v + np.linalg.norm(v) * s
            assert lie.h <= exact + 1e-12
            assert exact - lie.h <= cone_module.SPEED_EPS * s + 1e-12


# ---------------------------------------------------------------------------- 1c
def _fd_errors(tools, model_name, barrier_name, rng, mutate, trials=10):
    errs = []
    for _ in range(trials):
        model, barrier, x, u, obs, lie = _sample(tools, model_name, barrier_name, rng)
        Lf, Lg = mutate(model, x, obs, lie)
        fd = _fd_rate(tools, model, barrier, x, u, obs, _dt(model_name))
        errs.append(_rel_err(Lf + Lg @ u, fd, lie, u))
    return np.array(errs)


@pytest.mark.parametrize("model_name,barrier_name", [("unicycle", "c3bf"), ("quadrotor", "c3bf"), ("bicycle", "c3bf")])
def test_fd_check_rejects_dropped_obstacle_motion_term(tools, model_name, barrier_name):
    """``Lf h - dh/dp . c_dot`` (what a peer library computes) must fail the FD check."""
    rng = np.random.default_rng(11)

    def drop_motion(model, x, obs, lie):
        return lie.Lf_h - lie.dh_dp @ obs.velocity, lie.Lg_h

    bad = _fd_errors(tools, model_name, barrier_name, rng, drop_motion)
    assert np.median(bad) > 1e3 * FD_TOL, bad
    good = _fd_errors(tools, model_name, barrier_name, rng, lambda m, x, o, lie: (lie.Lf_h, lie.Lg_h))
    assert good.max() < FD_TOL


@pytest.mark.parametrize("barrier_name", ["c3bf", "hocbf", "ellipse"])
def test_fd_check_rejects_dropped_beta_term(tools, barrier_name):
    """The bicycle's ``-dh/dp B_p`` contribution to ``Lg h`` must not be skipped."""
    rng = np.random.default_rng(12)

    def drop_beta(model, x, obs, lie):
        Bp = model.point(x).vel_input
        return lie.Lf_h, lie.Lg_h + lie.dh_dp @ Bp

    bad = _fd_errors(tools, "bicycle", barrier_name, rng, drop_beta)
    assert np.median(bad) > 1e3 * FD_TOL, bad
