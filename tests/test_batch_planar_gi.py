"""The planar batched QP's dual active-set method answers exactly as the enumeration, or hands the row to it.

:func:`c3bf.batch._kernels.solve_two_input_gi` (the row solver of ``filter_rows`` with its diagnostics)
is compared, bit for bit and status for status, with :func:`c3bf.qp.enumeration.solve_two_input` on rows
that end in each of its outcomes: a verified active pair (with and without a dropped row), a box corner
(both coordinates fixed), two parallel rows (the dependent pair's Farkas vector), infeasible rows with a
certificate and without its margin (where the enumeration still finds a candidate within its tolerances),
degenerate vertices the verification refuses, and the iteration cap.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

pytest.importorskip("numba")

from c3bf.batch import BatchSafetyFilter  # noqa: E402
from c3bf.batch import _kernels as kern  # noqa: E402
from c3bf.batch import filter as batch_filter  # noqa: E402
from c3bf.bench import _batch_arrays, _problems  # noqa: E402
from c3bf.models import make_model  # noqa: E402
from test_batch_planar_speed import BOX, CONSTS, _cases, _reference  # noqa: E402


def _gi(W, ur, G, g, fixc, fixv, max_iter=kern.GI_MAX_ITER):
    """``(u, ok, outcome, iterations, drops)`` of one row (its own scratch, as filter_rows carves it)."""
    K = g.shape[0]
    gl, cs = np.empty(K), np.empty((K, 4))
    vi = np.empty(K, dtype=np.int64)
    viol1 = np.empty((K, K), dtype=np.bool_)
    xs = np.empty((K * K, 4))
    pij = np.empty((K * K, 2), dtype=np.int64)
    u0, u1, ok, out, nit, nd = kern.solve_two_input_gi(
        float(ur[0]), float(ur[1]), np.ascontiguousarray(G, dtype=float), np.ascontiguousarray(g, dtype=float), K,
        np.asarray(fixc, dtype=np.int64), np.asarray(fixv, dtype=float), np.linalg.inv(W), W, CONSTS, gl, vi, cs,
        viol1, xs, pij, max_iter)
    return np.array([u0, u1]), bool(ok), int(out), int(nit), int(nd)


def _same(W, ur, G, g, fixc, fixv, max_iter=kern.GI_MAX_ITER):
    """Run one row both ways, assert the same bits and status; return (outcome, drops, ok)."""
    u, ok, out, _nit, nd = _gi(W, ur, G, g, fixc, fixv, max_iter)
    un, okn = _reference(W, ur, G, g, fixc, fixv)
    assert ok == okn, (out, G, g, ur)
    assert np.array_equal(u, un), (out, u, un, G, g, ur)
    return out, nd, okn


def _with_box(G, g):
    fixc = np.concatenate([np.full(len(g), -1), BOX[2]])
    fixv = np.concatenate([np.zeros(len(g)), BOX[3]])
    return np.concatenate([G, BOX[0]]), np.concatenate([g, BOX[1]]), fixc, fixv


def _near_infeasible(seed, n):
    """Four or five rows through one point, each moved by its own gap at the tolerance's scale, and a box."""
    rng = np.random.default_rng(seed)
    for c in range(n):
        M = rng.normal(size=(2, 2))
        W = M @ M.T + 0.3 * np.eye(2) if c % 2 else np.eye(2)
        x = rng.uniform(-1.5, 1.5, 2) * np.array([1.0, 1.3])
        nr = int(rng.integers(4, 6))
        ang = rng.uniform(0, 2 * np.pi) + np.linspace(0, 2 * np.pi, nr, endpoint=False) + rng.uniform(-0.4, 0.4, nr)
        N = np.stack([np.cos(ang), np.sin(ang)], 1) * rng.uniform(0.3, 3.0, (nr, 1))
        g = N @ x + 10.0 ** rng.uniform(-10.5, -9.0) * rng.uniform(-1, 1, nr) * np.linalg.norm(N, axis=1)
        E = rng.normal(size=(int(rng.integers(0, 4)), 2))
        G = np.concatenate([N, E])
        g = np.concatenate([g, E @ x - rng.uniform(0.5, 3.0, len(E))])
        perm = rng.permutation(len(g))
        yield (W, x + rng.normal(size=2) * 2.0) + _with_box(G[perm], g[perm])


def test_stage3_rows_end_at_the_enumerations_vertex_or_its_certificate():
    seen = {}
    for W, ur, G, g, fixc, fixv in _cases(8, 1600):
        out, nd, _ok = _same(W, ur, G, g, fixc, fixv)
        key = (out, nd > 0) if out == kern.OUT_PAIR else out
        seen[key] = seen.get(key, 0) + 1
    assert seen.get((kern.OUT_PAIR, False), 0) >= 100, seen  # two rows added, both kept
    assert seen.get((kern.OUT_PAIR, True), 0) >= 10, seen  # a row dropped on the way
    assert seen.get(kern.OUT_CERTIFIED, 0) >= 20, seen  # infeasible, proven with margin
    assert seen.get(kern.OUT_UNVERIFIED, 0) >= 20, seen  # duplicated rows, a third row through the vertex


def test_box_corner_and_box_edge_vertices_take_the_bounds_exactly():
    W = np.array([[2.0, 0.3], [0.3, 1.0]])
    G, g, fixc, fixv = _with_box(np.array([[0.2, -1.0]]), np.array([-9.0]))
    out, _nd, ok = _same(W, np.array([3.0, 3.5]), G, g, fixc, fixv)  # beyond the corner (1.5, 2)
    u, *_ = _gi(W, np.array([3.0, 3.5]), G, g, fixc, fixv)
    assert out == kern.OUT_PAIR and ok and u[0] == 1.5 and u[1] == 2.0
    G, g, fixc, fixv = _with_box(np.array([[-1.0, -1.0]]), np.array([-2.5]))  # u0 + u1 <= 2.5 and u0 <= 1.5
    ur = np.array([3.0, 1.4])
    out, _nd, ok = _same(W, ur, G, g, fixc, fixv)
    u, *_ = _gi(W, ur, G, g, fixc, fixv)
    assert out == kern.OUT_PAIR and ok and u[0] == 1.5 and abs(u[1] - 1.0) < 1e-12


def test_parallel_rows_certified_with_a_box_and_handed_over_without_one():
    rng = np.random.default_rng(3)
    n_cert = n_nomargin = 0
    for c in range(60):
        a = rng.normal(size=2)
        off = rng.normal()
        s = rng.uniform(0.5, 3.0)
        gap = rng.choice([0.3, 1e-3])  # a strip empty by gap: a.u >= off and -s a.u >= -s (off - gap)
        G = np.array([a, -s * a])
        g = np.array([off, -s * (off - gap)])
        ur = rng.normal(size=2)
        W = np.eye(2) if c % 2 else np.diag(rng.uniform(0.3, 3.0, 2))
        out, _nd, ok = _same(W, ur, G, g, np.full(2, -1), np.zeros(2))  # unbounded: no margin is possible
        if out != kern.OUT_ONE:
            assert out == kern.OUT_NO_MARGIN and not ok, out
            n_nomargin += 1
        out, _nd, ok = _same(W, ur, *_with_box(G, g))
        n_cert += out == kern.OUT_CERTIFIED
        assert ok or out in (kern.OUT_CERTIFIED, kern.OUT_NO_MARGIN, kern.OUT_K1), out
    assert n_cert >= 10 and n_nomargin >= 10, (n_cert, n_nomargin)


def test_infeasible_within_the_tolerance_runs_the_enumeration():
    # gaps at the scale of FEAS_REL: the dual method's Farkas vector shows the rows have no common point,
    # but without the margin some candidate of the enumeration passes every row within its tolerance
    seen = {}
    for W, ur, G, g, fixc, fixv in _near_infeasible(11, 1500):
        out, _nd, ok = _same(W, ur, G, g, fixc, fixv)
        seen[(out, ok)] = seen.get((out, ok), 0) + 1
    assert seen.get((kern.OUT_NO_MARGIN, True), 0) >= 5, seen
    assert seen.get((kern.OUT_NO_MARGIN, False), 0) >= 50, seen


@pytest.mark.parametrize("max_iter", [0, 1, 2])
def test_iteration_cap_hands_the_row_to_the_enumeration(max_iter):
    n_cap = 0
    for W, ur, G, g, fixc, fixv in _cases(9, 800):
        out, _nd, _ok = _same(W, ur, G, g, fixc, fixv, max_iter)
        n_cap += out == kern.OUT_CAP
    assert n_cap >= 20, n_cap


def test_bench_rows_of_every_planar_model_bit_for_bit(monkeypatch):
    calls = []
    original = batch_filter.solve_two_input

    def spy(Winv, W, U, G, g, fixed=None):
        u, ok = original(Winv, W, U, G, g, fixed)
        calls.append((W, U, G, g, fixed, u, ok))
        return u, ok

    monkeypatch.setattr(batch_filter, "solve_two_input", spy)
    for name in ("unicycle", "bicycle", "point2d"):
        calls.clear()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            BatchSafetyFilter(make_model(name), "c3bf", backend="numpy")(*_batch_arrays(_problems(name, 10, 400,
                                                                                                   seed=1000)))
        (W, U, G, g, fixed, u_ref, ok_ref), = calls
        seen = {}
        for i in range(U.shape[0]):
            u, ok, out, _nit, _nd = _gi(W, U[i], G[i], g[i], fixed[:, 0], fixed[:, 1])
            assert ok == ok_ref[i] and np.array_equal(u, u_ref[i]), (name, i, out)
            seen[out] = seen.get(out, 0) + 1
        assert seen.get(kern.OUT_PAIR, 0) >= 40 and seen.get(kern.OUT_CERTIFIED, 0) >= 40, (name, seen)
