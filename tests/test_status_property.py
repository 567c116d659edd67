"""Randomised property test of the filter's status (issue 10, "Status must be verified").

Random models, states, 1-20 moving obstacles, weights, bounds with some entries removed, margins, gammas
and some huge magnitudes.  For every case:

* ``u`` is finite and inside the bounds;
* status ``"optimal"`` implies an independent re-evaluation holds: per obstacle
  ``make_barrier(...).lie(...)`` and ``L_f h + L_g h u + gamma h >= -FEAS_TOL (1 + |b| + sum |L_g h_i u_i|)``
  with the dot product in exact rational arithmetic;
* a ``u_ref`` inside the bounds that meets every constraint with room comes back unchanged
  (``u == u_ref``, ``modified`` False);
* a case with an overflowing magnitude is never ``"optimal"``;
* the reference path (:meth:`SafetyFilter.call_reference`) and the batched filter (numpy backend, and
  numba when installed) return the same status and the same ``u`` (to 1e-6 (1 + |u|)).

The default tier runs a fixed seed (fast); ``-m slow`` runs a larger sample.
"""

import warnings
from fractions import Fraction

import numpy as np
import pytest

import c3bf
from c3bf.batch import BatchSafetyFilter
from c3bf.batch.filter import numba_available
from c3bf.filter.info import FEAS_TOL
from c3bf.geometry import Obstacle

MODELS = ["unicycle", "bicycle", "bicycle-steer", "quadrotor", "point2d", "point3d"]
#: single vs batch agreement on u
U_TOL = 1e-6
BACKENDS = ["numpy"] + (["numba"] if numba_available() else [])


def _case(rng: np.random.Generator):
    name = MODELS[rng.integers(len(MODELS))]
    model = c3bf.make_model(name)
    lo, hi = model.u_min.copy(), model.u_max.copy()
    if rng.random() < 0.3:  # remove some bounds (as the docs allow)
        k = rng.integers(model.m)
        if rng.random() < 0.5:
            lo[k] = -np.inf
        else:
            hi[k] = np.inf
    kw = dict(
        gamma=float(rng.choice([0.3, 1.0, 3.0])),
        margin=float(rng.choice([0.0, 0.1])),
        u_min=lo, u_max=hi,
        weights=None if rng.random() < 0.4 else rng.uniform(0.2, 5.0, model.m),
        limits=False,  # the obstacle QP's promises; the state-limit rows have their own tests (test_limits.py)
    )
    x = rng.normal(size=model.n)
    if name == "quadrotor":
        x[6:9] *= 0.3
        x[2] += 2.0
    span = np.where(np.isfinite(hi - lo), hi - lo, 4.0)
    mid = np.where(np.isfinite(lo + hi), 0.5 * (lo + hi), np.where(np.isfinite(lo), lo + 2.0, hi - 2.0))
    mid = np.where(np.isfinite(mid), mid, 0.0)
    ur = mid + span * rng.uniform(-0.6, 0.6, model.m)
    d = model.dim
    obstacles = []
    huge = False
    for _ in range(int(rng.integers(1, 21))):
        direction = rng.normal(size=d)
        center = x[:d] + direction / np.linalg.norm(direction) * rng.uniform(0.5, 8.0)
        velocity = rng.normal(size=d)
        radius = float(rng.uniform(0.1, 1.0))
        if rng.random() < 0.015:  # some huge magnitudes
            which = rng.integers(3)
            if which == 0:
                center = center * 1e160
            elif which == 1:
                velocity = velocity * 1e160
            else:
                radius = 1e200
            huge = True
        obstacles.append(Obstacle(center=center, radius=radius, velocity=velocity))
    return model, kw, x, ur, obstacles, huge


def _exact_residual(lie, u, gamma):
    """``L_f h + L_g h u + gamma h`` in exact arithmetic, and its scale ``1 + |b| + sum |L_g h_i u_i|``."""
    lg = [Fraction(float(a)) for a in lie.Lg_h]
    uu = [Fraction(float(a)) for a in u]
    b = -(Fraction(float(lie.Lf_h)) + Fraction(gamma) * Fraction(float(lie.h)))
    dot = sum(a * e for a, e in zip(lg, uu))
    return float(dot - b), 1.0 + abs(float(b)) + float(sum(abs(a * e) for a, e in zip(lg, uu)))


def _check(seed: int) -> str:
    rng = np.random.default_rng(seed)
    model, kw, x, ur, obstacles, huge = _case(rng)
    filt = c3bf.SafetyFilter(model, **kw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        u, info = filt(x, ur, obstacles)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        u_ref_path, info_ref_path = filt.call_reference(x, ur, obstacles)
    lo, hi = filt.u_min, filt.u_max
    where = f"seed {seed}: {model.name}, {len(obstacles)} obstacles, status {info.status}, u {u}"
    assert np.all(np.isfinite(u)), where
    assert info_ref_path.status == info.status, f"{where}; reference path {info_ref_path.status}"
    assert np.all(np.abs(u_ref_path - u) <= U_TOL * (1.0 + np.abs(u))), f"{where}; reference path u {u_ref_path}"
    assert np.all(u >= lo) and np.all(u <= hi), where
    if huge:
        assert info.status != "optimal", where
        _check_batch(model, kw, x, ur, obstacles, u, info, where)
        return info.status
    bar = filt.barrier
    lies = [bar.lie(model, x, ob, filt.robot_radius, filt.margin) for ob in obstacles]
    if info.status == "optimal":
        for lie in lies:
            res, scale = _exact_residual(lie, u, filt.gamma)
            assert res >= -FEAS_TOL * scale, f"{where}: independent residual {res} (scale {scale})"
    if np.all((ur >= lo) & (ur <= hi)):
        room = [(_exact_residual(lie, ur, filt.gamma)) for lie in lies]
        if all(r > 1e-6 * s for r, s in room):
            assert info.status == "optimal" and np.array_equal(u, ur) and not info.modified, where
    _check_batch(model, kw, x, ur, obstacles, u, info, where)
    return info.status


def _check_batch(model, kw, x, ur, obstacles, u, info, where) -> None:
    """The batched filter (numpy backend, and the compiled one when numba is installed) on the same problem."""
    C = np.array([[ob.center for ob in obstacles]])
    V = np.array([[ob.velocity for ob in obstacles]])
    R = np.array([[ob.radius for ob in obstacles]])
    for backend in BACKENDS:
        fb = BatchSafetyFilter(model, backend=backend, **kw)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            ub, ib = fb(x[None], ur[None], centers=C, velocities=V, radii=R)
        assert ib.status[0] == info.status, f"{where}; batch {backend} {ib.status[0]} {ub[0]}"
        assert np.all(np.abs(ub[0] - u) <= U_TOL * (1.0 + np.abs(u))), f"{where}; batch {backend} u {ub[0]}"


def test_status_property_fixed_seed():
    statuses = [_check(seed) for seed in range(150)]
    assert "optimal" in statuses and "infeasible" in statuses  # the sample exercises both outcomes


@pytest.mark.slow
def test_status_property_large():
    for seed in range(1000, 4000):
        _check(seed)
