"""c3bf.qp.enumeration.solve_two_input: many two-input QPs at once, exactly, by active-set enumeration."""

from __future__ import annotations

import numpy as np

from c3bf.qp import solve_daqp
from c3bf.qp.enumeration import solve_two_input


def _problems(rng, B, K, degenerate):
    G = rng.normal(size=(B, K, 2))
    g = rng.normal(size=(B, K)) - 0.3
    if degenerate and K >= 3:
        G[:, 1] = 3.0 * G[:, 0]  # parallel rows
        g[:, 1] = 3.0 * g[:, 0]
        G[:, 2] = G[:, 0]  # duplicate row
        g[:, 2] = g[:, 0]
    return G, g


def test_against_daqp_with_full_and_diagonal_weights():
    rng = np.random.default_rng(17)
    n_ok = n_bad = 0
    for Wm in (np.array([[2.0, 0.3], [0.3, 1.0]]), np.diag([0.5, 4.0])):
        for K, degenerate in ((1, False), (3, True), (6, False), (9, True)):
            B = 150
            G, g = _problems(rng, B, K, degenerate)
            U = rng.normal(size=(B, 2)) * 2
            u, ok = solve_two_input(np.linalg.inv(Wm), Wm, U, G, g)
            for i in range(B):
                ref = solve_daqp(Wm, U[i], G[i], g[i], None, None)
                assert ok[i] == (ref.status == "optimal"), (K, i)
                if ok[i]:
                    n_ok += 1
                    np.testing.assert_allclose(u[i], ref.u, rtol=0, atol=1e-7)
                    assert np.all(G[i] @ u[i] - g[i] >= -1e-9 * (1 + np.abs(g[i])))
                else:
                    n_bad += 1
                    np.testing.assert_array_equal(u[i], U[i])  # u_ref where infeasible
    assert n_ok > 500 and n_bad > 20


def test_box_rows_land_exactly_on_their_bounds():
    """Box edges as rows with ``fixed``: a candidate with a box row active has that coordinate exactly at the bound."""
    rng = np.random.default_rng(3)
    B = 300
    lo, hi = np.array([-1.0, -0.4]), np.array([0.7, 1.3])
    cbf = rng.normal(size=(B, 2, 2))
    gc = rng.normal(size=(B, 2))
    box = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    G = np.concatenate([cbf, np.broadcast_to(box, (B, 4, 2))], axis=1)
    g = np.concatenate([gc, np.broadcast_to([lo[0], lo[1], -hi[0], -hi[1]], (B, 4))], axis=1)
    fixed = np.array([[-1, 0.0], [-1, 0.0], [0, lo[0]], [1, lo[1]], [0, hi[0]], [1, hi[1]]])
    U = rng.normal(size=(B, 2)) * 3
    W = np.eye(2)
    u, ok = solve_two_input(W, W, U, G, g, fixed)
    on_bound = 0
    for i in range(B):
        ref = solve_daqp(W, U[i], cbf[i], gc[i], lo, hi)
        assert ok[i] == (ref.status == "optimal"), i
        if ok[i]:
            np.testing.assert_allclose(u[i], ref.u, rtol=0, atol=1e-7)
            assert np.all(u[i] >= lo) and np.all(u[i] <= hi)  # exactly inside, no rounding past a bound
            on_bound += int(np.any(np.isin(u[i], np.concatenate([lo, hi]))))
    assert on_bound > 50
