"""The exact infeasible-QP fallback :func:`c3bf.qp.solve_least_violation_exact` (``fallback="exact"``).

On infeasible problems taken from real filter calls (quadrotor and unicycle,
many close obstacles, random states) and on synthetic ill-conditioned ones
(column scales over 5 decades, row scales over 3, parallel rows), the
violation ``V(u) = sum max(0, b - A u)^2`` it reaches is never worse than an
independent minimisation (scipy.optimize on the box-rescaled problem, tests/_reference.py) by
more than 1e-6 relative; the answer is finite, inside the box and reported
as ``"infeasible"``.  The tie-break (nearest ``u_ref`` in the ``W`` metric
among the minimisers) is checked where the minimiser set is known exactly.
"""

from __future__ import annotations

import numpy as np
import pytest

import c3bf
from c3bf import Obstacle, SafetyFilter
from c3bf.qp import _violation, solve_daqp, solve_least_violation, solve_least_violation_exact

from _reference import reference_least_violation



def ref_violation(A: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """Independent ``min V`` over the box (scipy.optimize on the box-rescaled problem, tests/_reference.py)."""
    return reference_least_violation(A, b, lo, hi)[0]


def _viol(A, b, u):
    return float(np.sum(np.maximum(b - A @ u, 0.0) ** 2))


def _filter_problems(model_name: str, count: int, seed: int) -> list:
    """Infeasible CBF-QPs of real filter calls: random states, 5-50 obstacles 0.5-3 m around."""
    model = c3bf.make_model(model_name)
    filt = SafetyFilter(model, "c3bf", limits=False)
    rng = np.random.default_rng(seed)
    d = model.dim
    out = []
    for _ in range(4000):
        x = np.zeros(model.n)
        if model_name == "quadrotor":
            x[3:6] = rng.normal(size=3) * 0.8
            x[6:9] = rng.normal(size=3) * 0.3
            x[9:12] = rng.normal(size=3)
            u_ref = np.full(4, model.hover_thrust) * rng.uniform(0.5, 1.5, 4)
        else:  # unicycle: heading, speed
            x[2] = rng.uniform(-np.pi, np.pi)
            x[3] = rng.uniform(0.0, 1.5)
            u_ref = rng.uniform(model.u_min, model.u_max)
        pos = model.position(x)
        dirs = rng.normal(size=(int(rng.integers(5, 51)), d))
        obs = [Obstacle(pos + e / np.linalg.norm(e) * rng.uniform(0.5, 3.0), velocity=rng.normal(size=d) * 0.5,
                        radius=float(rng.uniform(0.1, 0.4))) for e in dirs]
        A, b, _ = filt.constraints(x, obs)
        if b.size and solve_daqp(filt.W, u_ref, A, b, filt._lo, filt._hi).status == "infeasible":
            out.append((filt.W, u_ref, A, b, filt._lo, filt._hi))
            if len(out) == count:
                break
    assert len(out) == count, "generator found too few infeasible problems"
    return out


def _synthetic_problems(count: int, seed: int) -> list:
    """Ill-conditioned infeasible QPs: column scales 1e-2..1e3, row scales 0.1..100, parallel rows."""
    rng = np.random.default_rng(seed)
    out = []
    i = 0
    while len(out) < count:
        i += 1
        m, k = int(rng.integers(2, 5)), int(rng.integers(3, 51))
        Q = rng.normal(size=(m, m))
        W = Q @ Q.T + 0.3 * np.eye(m) if i % 2 else np.diag(rng.uniform(0.2, 3.0, m))
        col = 10.0 ** rng.uniform(-2, 3, m) if i % 3 else np.ones(m)
        A = rng.normal(size=(k, m)) * col * 10.0 ** rng.uniform(-1, 2, (k, 1))
        if i % 4 == 0:  # parallel rows: non-unique minimisers
            A[1] = 2.0 * A[0]
        lo, hi = -rng.uniform(0.5, 3.0, m), rng.uniform(0.5, 3.0, m)
        u_ref = rng.normal(size=m) * 2
        b = A @ rng.uniform(lo, hi) + rng.normal(size=k) * np.abs(A).sum(axis=1) * rng.uniform(0.1, 2.0)
        if solve_daqp(W, u_ref, A, b, lo, hi).status == "infeasible":
            out.append((W, u_ref, A, b, lo, hi))
    return out


def _check_exact(problems: list) -> None:
    worst = 0.0
    for W, u_ref, A, b, lo, hi in problems:
        res = solve_least_violation_exact(W, u_ref, A, b, lo, hi)
        assert res.status == "infeasible"
        assert np.all(np.isfinite(res.u)) and np.all(res.u >= lo) and np.all(res.u <= hi)
        np.testing.assert_allclose(res.slack, np.maximum(b - A @ res.u, 0.0), rtol=0, atol=0)
        ours, best = _viol(A, b, res.u), ref_violation(A, b, lo, hi)
        worst = max(worst, (ours - best) / max(best, 1e-300))
    assert worst <= 1e-6, f"violation {worst:.3g} relative above the independent minimum"


@pytest.mark.parametrize("model_name", ["quadrotor", "unicycle"])
def test_fallback_exact_on_filter_problems(model_name):
    _check_exact(_filter_problems(model_name, 30, seed=11))


def test_fallback_exact_on_ill_conditioned_problems():
    _check_exact(_synthetic_problems(60, seed=5))


@pytest.mark.parametrize("full_w", [False, True])
def test_tie_break_nearest_reference_in_w_metric(full_w):
    """``u_0 >= 5`` (twice, scaled) in ``[-1, 1]^2``: minimisers ``{1} x [-1, 1]``; nearest ``u_ref`` in ``W``."""
    W = np.array([[2.0, 0.6], [0.6, 1.0]]) if full_w else np.diag([2.0, 0.5])
    A = np.array([[1.0, 0.0], [3.0, 0.0]])
    b = np.array([5.0, 15.0])
    lo, hi = -np.ones(2), np.ones(2)
    for u_ref in (np.array([0.0, 0.3]), np.array([-2.0, -0.8]), np.array([0.5, 4.0])):
        res = solve_least_violation_exact(W, u_ref, A, b, lo, hi)
        # on u_0 = 1: minimise W_11 (u_1 - r_1)^2 + 2 W_01 (1 - r_0)(u_1 - r_1) -> u_1 = r_1 - W_01 (1 - r_0) / W_11
        u1 = np.clip(u_ref[1] - W[0, 1] * (1.0 - u_ref[0]) / W[1, 1], -1.0, 1.0)
        np.testing.assert_allclose(res.u, [1.0, u1], rtol=0, atol=1e-9)
        assert res.status == "infeasible"


def test_unbounded_inputs():
    """No box: the minimiser set of ``V`` is unbounded; the answer is still finite and exact."""
    rng = np.random.default_rng(3)
    for _ in range(10):
        A = rng.normal(size=(6, 3)) * 10.0 ** rng.uniform(-1, 2, (6, 1))
        b = np.abs(A).sum(axis=1)
        A[3:] = -A[:3]  # opposite half-spaces that cannot both hold
        u_ref = rng.normal(size=3)
        res = solve_least_violation_exact(np.eye(3), u_ref, A, b, None, None)
        assert res.status == "infeasible" and np.all(np.isfinite(res.u))
        best = reference_least_violation(A, b, None, None)[0]
        assert _viol(A, b, res.u) <= best * (1 + 1e-6) + 1e-9


@pytest.mark.parametrize("model_name", ["unicycle", "quadrotor"])
def test_filter_exact_fallback_never_worse_than_penalty(model_name):
    """SafetyFilter(fallback="exact"), fast path and reference path, on infeasible filter calls."""
    rng = np.random.default_rng(5)
    model = c3bf.make_model(model_name)
    exact = SafetyFilter(model, "c3bf", fallback="exact", limits=False)
    penalty = SafetyFilter(model, "c3bf", fallback="penalty", limits=False)
    seen = 0
    for _ in range(200):
        if seen >= 8:
            break
        x = np.zeros(model.n)
        if model_name == "unicycle":
            x[2:5] = rng.uniform(-3, 3), rng.uniform(-0.3, 0.3), rng.uniform(-1, 1)
        else:
            x[2] = 1.0
            x[3:6] = rng.uniform(-1, 1, 3)
        d = model.dim
        pv = model.position(x)
        obs = []
        for _ in range(12):  # obstacles 0.6-1.5 m away, rushing at the robot at 0.5-3 m/s
            e = rng.normal(size=d)
            e /= np.linalg.norm(e)
            obs.append(Obstacle(center=pv + rng.uniform(0.6, 1.5) * e, velocity=-rng.uniform(0.5, 3.0) * e, radius=0.2))
        u_ref = rng.uniform(model.u_min, model.u_max)
        up, ip = penalty(x, u_ref, obs)
        if ip.status != "infeasible":
            continue
        seen += 1
        A, b, _ = exact.constraints(x, obs)
        for call in (exact, exact.call_reference):
            ue, ie = call(x, u_ref, obs)
            assert ie.status == "infeasible"
            assert np.all(np.isfinite(ue)) and np.all(ue >= model.u_min - 1e-12) and np.all(ue <= model.u_max + 1e-12)
            assert _violation(A, b, ue) <= _violation(A, b, up) * (1 + 1e-6) + 1e-12
            # the compiled kernel (numba installed) or the numpy method: same answer to 1e-7 of the box
            direct = solve_least_violation_exact(exact.W, u_ref, A, b, exact._lo, exact._hi)
            np.testing.assert_allclose(ue, direct.u, rtol=0, atol=1e-7 * float(np.max(model.u_max - model.u_min)))
    assert seen >= 3


def test_filter_fallback_option_is_validated():
    with pytest.raises(c3bf.C3BFInputError, match="fallback"):
        SafetyFilter(c3bf.make_model("unicycle"), "c3bf", fallback="fastest")


# ------------------------------------------------------------------ the default: compiled when numba imports
from c3bf.qp import least_violation as lv  # noqa: E402
from c3bf.qp import solve_least_violation_auto  # noqa: E402


def test_default_fallback_is_the_exact_one():
    f = SafetyFilter(c3bf.make_model("unicycle"), "c3bf")
    assert f.fallback == "exact" and f.config.least_violation is solve_least_violation_auto
    assert SafetyFilter(c3bf.make_model("unicycle"), "c3bf", fallback="penalty").config.least_violation is solve_least_violation


@pytest.mark.parametrize("compiled", [True, False], ids=["numba", "numpy"])
def test_exact_fallback_compiled_and_numpy_agree(compiled, monkeypatch):
    """``fallback="exact"``: the compiled kernel when numba imports, else the numpy method; same answers.

    Tolerance: the violation ``V`` never above the numpy method's by more than 1e-6 relative, ``u`` within
    1e-7 of the box width (the tie-break picks the same minimiser); status always "infeasible".
    """
    calls = []
    if compiled:
        pytest.importorskip("numba")
        kernels = lv._compiled_kernels()
        assert kernels is not None
        kernel = kernels.least_violation

        def spy(*args):
            calls.append(1)
            return kernel(*args)

        monkeypatch.setattr(kernels, "least_violation", spy)
    else:
        monkeypatch.setattr(lv, "_compiled", False)  # as without numba
    problems = (_filter_problems("quadrotor", 40, seed=31) + _filter_problems("unicycle", 40, seed=37)
                + _synthetic_problems(150, seed=41))
    worst_v = worst_u = 0.0
    for W, u_ref, A, b, lo, hi in problems:
        res = solve_least_violation_auto(W, u_ref, A, b, lo, hi)
        ref = solve_least_violation_exact(W, u_ref, A, b, lo, hi)
        assert res.status == "infeasible" == ref.status
        assert np.all(np.isfinite(res.u)) and np.all(res.u >= lo) and np.all(res.u <= hi)
        np.testing.assert_allclose(res.slack, np.maximum(b - A @ res.u, 0.0), rtol=0, atol=0)
        ours, theirs = _viol(A, b, res.u), _viol(A, b, ref.u)
        worst_v = max(worst_v, (ours - theirs) / max(theirs, 1e-300))
        worst_u = max(worst_u, float(np.max(np.abs(res.u - ref.u) / (hi - lo))))
    assert worst_v <= 1e-6 and worst_u <= 1e-7, (worst_v, worst_u)
    assert len(calls) == (len(problems) if compiled else 0)
