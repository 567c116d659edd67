"""The fast paths of the compiled single call (c3bf._numba.single) give the same bits as the general ones.

* The planar branch (``d = m = 2``: the scalar barrier of the batched planar kernel and
  ``_planar_pair``) equals :func:`c3bf.batch._kernels.pair_terms` bit for bit, on random pairs of every
  barrier kind, with and without ``B_p``, at rest, inside, in the boundary band and overflowing; and a
  whole step through it equals the same step through the general d-dimensional branch (reached by
  marking the constants as projecting, with zero axes: no pair is projected).
* ``filter_one_arrays`` builds its obstacle block in the workspace: it equals ``filter_one`` on the block
  packed by hand, bit for bit (semi-axes, static obstacles, projection axes normalised, zero axes not
  projected), also after a larger call used the workspace.
* A non-finite value anywhere in the obstacle block defers, in both branches.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

pytest.importorskip("numba")

from numba import njit  # noqa: E402

import c3bf  # noqa: E402
from c3bf import Obstacle, SafetyFilter  # noqa: E402
from c3bf._numba import single as kernel  # noqa: E402
from c3bf.batch import _kernels as rows  # noqa: E402
from c3bf.batch.filter import _numba_consts  # noqa: E402

PLANAR = ("unicycle", "bicycle", "point2d", "bicycle-steer")
PLANAR_BARRIERS = ("c3bf", "hocbf", "ho-sqrt", "ellipse", "c3bf-horizon")


@njit(cache=False)
def _pair_both(bkind, bparam, consts, gamma, p, v, r, ax, a0, BV, BP, has_bp):
    """(the scalar planar pair, pair_terms) as two rows of 11 floats (h, L_f h, b, flags, usable, dh/dp,
    dh/dv, L_g h)."""
    out = np.empty((2, 11))
    hh, lf, bj, fl, ok, hp0, hp1, hv0, hv1, g0, g1 = kernel._planar_pair(
        bkind, bparam, consts, gamma, p[0], p[1], v[0], v[1], r, ax[0], ax[1], a0[0], a0[1], BV[0, 0], BV[0, 1],
        BV[1, 0], BV[1, 1], BP[0, 0], BP[0, 1], BP[1, 0], BP[1, 1], has_bp)
    out[0, 0], out[0, 1], out[0, 2], out[0, 3], out[0, 4] = hh, lf, bj, float(fl), 1.0 if ok else 0.0
    out[0, 5], out[0, 6], out[0, 7], out[0, 8], out[0, 9], out[0, 10] = hp0, hp1, hv0, hv1, g0, g1
    pp, vp, hp, hv, lg = np.empty(2), np.empty(2), np.empty(2), np.empty(2), np.empty(2)
    hh, lf, bj, fl, ok = rows.pair_terms(bkind, bparam, consts, gamma, p, v, r, ax, np.zeros(2), False, a0, BV, BP,
                                         has_bp, pp, vp, hp, hv, lg)
    out[1, 0], out[1, 1], out[1, 2], out[1, 3], out[1, 4] = hh, lf, bj, float(fl), 1.0 if ok else 0.0
    out[1, 5], out[1, 6], out[1, 7], out[1, 8], out[1, 9], out[1, 10] = hp[0], hp[1], hv[0], hv[1], lg[0], lg[1]
    return out


def _bits(a):
    return np.ascontiguousarray(a, dtype=float).view(np.int64)


def _random_pair(rng, case):
    p = rng.normal(size=2) * 2.0
    v = rng.normal(size=2)
    r = float(rng.uniform(0.1, 1.0))
    if case == 1:  # (nearly) at rest: the regularised speed
        v = v * 10.0 ** rng.uniform(-9, -2)
    elif case == 2:  # inside the obstacle or in the boundary band
        p = p / np.linalg.norm(p) * r * rng.uniform(0.2, 1.02)
    elif case == 3:  # magnitudes beyond MAGNITUDE_MAX or overflowing terms: refused
        p = p * 10.0 ** rng.uniform(140, 200)
    elif case == 4:  # exact zeros (signed zeros of the sums)
        p[int(rng.integers(0, 2))] = 0.0
        v[:] = 0.0 if rng.random() < 0.5 else v
    return p, v, r


def test_planar_pair_equals_pair_terms_bit_for_bit():
    """Every barrier kind, with and without B_p, in every regime: the same 11 numbers, bit for bit."""
    consts = _numba_consts(None)
    rng = np.random.default_rng(11)
    kinds = ((rows.C3BF, 0.0), (rows.HOCBF, 1.5), (rows.HO_SQRT, 2.0), (rows.ELLIPSE, 0.0), (rows.HORIZON, 1.2),
             (rows.HORIZON, -2.0))
    n = 0
    for bkind, bparam in kinds:
        for trial in range(300):
            p, v, r = _random_pair(rng, trial % 5)
            ax = rng.uniform(0.1, 1.0, size=2)
            a0 = rng.normal(size=2)
            BV = rng.normal(size=(2, 2))
            BP = rng.normal(size=(2, 2))
            if trial % 7 == 0:
                BV[0, :] = 0.0  # a zero row: L_g h entries of rounding-noise size
            for has_bp in (False, True):
                out = _pair_both(bkind, bparam, consts, 1.0, p, v, r, ax, a0, BV, BP, has_bp)
                np.testing.assert_array_equal(_bits(out[0]), _bits(out[1]),
                                              err_msg=f"kind {bkind} p {p} v {v} r {r} has_bp {has_bp}")
                n += 1
    assert n == 2 * 300 * len(kinds)


def _filter(model_name, barrier, **kw):
    kw.setdefault("limits", False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return SafetyFilter(c3bf.make_model(model_name), barrier, **kw)


def _obstacles(rng, d, n, near):
    obs = []
    for _ in range(n):
        c = near + rng.normal(size=d) * 0.8
        v = rng.normal(size=d) * 0.5 if rng.random() < 0.8 else np.zeros(d)
        if rng.random() < 0.5:
            obs.append(Obstacle(c, velocity=v, radius=rng.uniform(0.05, 0.5)))
        else:
            obs.append(Obstacle(c, velocity=v, axes=rng.uniform(0.05, 0.5, size=d)))
    return obs


def _run(c, P, x, u_ref, block):
    N = block.shape[0]
    u, T = np.empty(c.m), np.empty((N, c.tcols))
    WS, IWS = kernel.workspace(c.m, c.d, 16)
    code = kernel.filter_one(P, x, u_ref, block, u, T, WS, IWS)
    return code, u, T, WS[:2 * kernel.LR_ROWS].copy()


@pytest.mark.parametrize("model_name", PLANAR)
@pytest.mark.parametrize("barrier", PLANAR_BARRIERS)
def test_planar_branch_equals_general_branch(model_name, barrier):
    """A step through the scalar planar branch equals the same step through the general branch, bit for bit:
    code, u, the terms buffer and the limit buffer (random states, 0-9 obstacles, many infeasible)."""
    f = _filter(model_name, barrier)
    c = f._compiled
    assert c is not None and c.d == 2 and c.m == 2 and not c.projects
    P_general = c.P.copy()
    P_general[kernel._PROJ] = 1.0  # the general branch; zero axes: no obstacle is projected
    model = f.config.model
    rng = np.random.default_rng(zlib_seed(model_name, barrier))
    lo = np.where(np.isfinite(model.u_min), model.u_min, -3.0)
    hi = np.where(np.isfinite(model.u_max), model.u_max, 3.0)
    codes = set()
    for _ in range(60):
        x = rng.normal(size=model.n) * 0.5
        u_ref = rng.uniform(lo, hi)
        obs = _obstacles(rng, 2, int(rng.integers(0, 10)), model.position(x))
        block = np.array([c._row(ob) for ob in obs], dtype=float).reshape(len(obs), c.cols)
        wide = np.hstack([block, np.zeros((len(obs), 2))])
        fast = _run(c, c.P, x, u_ref, block)
        slow = _run(c, P_general, x, u_ref, wide)
        assert fast[0] == slow[0]
        for a, b in zip(fast[1:], slow[1:]):
            np.testing.assert_array_equal(_bits(a), _bits(b))
        codes.add(fast[0] & 7)
    assert 0 in codes  # optimal steps were compared (and, for most pairs of model and barrier, infeasible ones)


def zlib_seed(*names):
    import zlib

    return zlib.crc32("/".join(names).encode())


def _block_by_hand(c, C, V, R, AX, PN):
    N, d = C.shape
    cols = [C, V if V.shape[0] == N else np.zeros((N, d)), R[:, None]]
    if c.needs_axes:
        cols.append(AX if AX.shape[0] == N else np.repeat(R[:, None], d, axis=1))
    if c.projects:
        Q = PN if PN.shape[0] == N else np.zeros((N, d))
        norm = np.sqrt((Q * Q).sum(axis=1))
        Q = np.where(norm[:, None] > 0, Q / np.where(norm > 0, norm, 1.0)[:, None], Q)
        cols.append(Q)
    return np.ascontiguousarray(np.hstack(cols))


@pytest.mark.parametrize("model_name,barrier", [("quadrotor", "c3bf-projection"), ("point3d", "ellipse"),
                                                ("unicycle", "ellipse"), ("bicycle", "c3bf")])
def test_arrays_block_in_the_workspace_equals_filter_one(model_name, barrier):
    """filter_one_arrays (its obstacle block written into the workspace) equals filter_one on the block built
    by hand, bit for bit: semi-axes or radii, static obstacles, projection axes normalised and zero axes not
    projected; the calls alternate between 12 and fewer obstacles on one workspace."""
    f = _filter(model_name, barrier)
    c = f._compiled
    model = f.config.model
    rng = np.random.default_rng(zlib_seed(model_name, barrier, "arrays"))
    d = c.d
    WS, IWS = kernel.workspace(c.m, d, 16)
    none = np.empty((0, d))
    for trial in range(40):
        x = rng.normal(size=model.n) * 0.5
        if model_name == "quadrotor":
            x[6:9] *= 0.5
        lo = np.where(np.isfinite(model.u_min), model.u_min, -3.0)
        hi = np.where(np.isfinite(model.u_max), model.u_max, 3.0)
        u_ref = rng.uniform(lo, hi)
        N = 12 if trial % 2 == 0 else int(rng.integers(0, 6))
        C = model.position(x) + rng.normal(size=(N, d)) * 0.8
        V = rng.normal(size=(N, d)) * 0.5 if trial % 3 else none
        R = rng.uniform(0.05, 0.5, size=N)
        AX = rng.uniform(0.05, 0.5, size=(N, d)) if (c.needs_axes and trial % 4) else none
        PN = none
        if c.projects and trial % 5:
            PN = rng.normal(size=(N, d)) * 3.0
            PN[rng.random(N) < 0.4] = 0.0  # zero rows: not projected
        u1, T1 = np.empty(c.m), np.empty((N, c.tcols))
        code1 = kernel.filter_one_arrays(c.P, x, u_ref, C, V, R, AX, PN, u1, T1, WS, IWS)
        L1 = WS[:2 * kernel.LR_ROWS].copy()
        code2, u2, T2, L2 = _run(c, c.P, x, u_ref, _block_by_hand(c, C, V, R, AX, PN))
        assert code1 == code2
        for a, b in ((u1, u2), (T1, T2), (L1, L2)):
            np.testing.assert_array_equal(_bits(a), _bits(b))


@pytest.mark.parametrize("model_name,barrier", [("point2d", "ellipse"), ("unicycle", "c3bf"),
                                                ("quadrotor", "c3bf-projection"), ("point3d", "ellipse")])
def test_a_non_finite_obstacle_value_defers_in_both_branches(model_name, barrier):
    """NaN or +-inf in any column of any obstacle row makes the kernel defer (the validating path raises);
    the same block with finite values does not."""
    f = _filter(model_name, barrier)
    c = f._compiled
    model = f.config.model
    rng = np.random.default_rng(3)
    x = np.zeros(model.n)
    u_ref = np.zeros(model.m)
    obs = _obstacles(rng, c.d, 3, model.position(x) + 2.0)
    block = np.array([c._row(ob) for ob in obs], dtype=float)
    assert _run(c, c.P, x, u_ref, block)[0] != kernel.DEFER
    for j in range(block.shape[0]):
        for k in range(block.shape[1]):
            for bad in (np.nan, np.inf, -np.inf):
                b = block.copy()
                b[j, k] = bad
                assert _run(c, c.P, x, u_ref, b)[0] == kernel.DEFER, (j, k, bad)
