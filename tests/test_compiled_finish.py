"""issue 8: the compiled final-status rule (batch._kernels.finish_row_general, used by the compiled single call
and the batched kernels) is c3bf.filter.info.finish_step's, case by case."""

from __future__ import annotations

import numpy as np
import pytest

from c3bf.filter.info import FEAS_TOL, MODIFIED_TOL, ObstacleTerms, finish_step

pytest.importorskip("numba", reason="the compiled rule needs numba")

from c3bf.batch import _kernels  # noqa: E402

LABELS = {0: "optimal", 1: "infeasible", 2: "error", 3: "relaxed"}


def _cases(rng, m, N):
    lo, hi = -rng.uniform(0.5, 3, size=m), rng.uniform(0.5, 3, size=m)
    ur = rng.uniform(lo - 1, hi + 1)
    uc = np.clip(ur, lo, hi)
    Lg = rng.normal(size=(N, m))
    kind = rng.integers(0, 5)
    if kind == 0:  # a one-ulp move of clip(u_ref)
        u = np.nextafter(uc, np.inf)
    elif kind == 1:  # a move just inside / outside MODIFIED_TOL
        u = uc + rng.choice([0.5, 2.0]) * MODIFIED_TOL * (1 + np.abs(uc))
    elif kind == 2:  # outside the box
        u = hi + 1e-3
    elif kind == 3:  # NaN
        u = np.full(m, np.nan)
    else:
        u = rng.uniform(lo, hi)
    # b so that some rows hold with a residual near the tolerance, some are violated
    res = rng.choice([1.0, 0.0, -0.5, -2.0], size=N) * FEAS_TOL * (1 + np.abs(Lg @ np.nan_to_num(u)))
    b = Lg @ np.nan_to_num(u) - res
    return lo, hi, ur, u, Lg, b


@pytest.mark.parametrize("relaxed", [False, True])
def test_compiled_finish_rule_is_finish_step(relaxed):
    rng = np.random.default_rng(8)
    seen = set()
    for _ in range(400):
        m, N = int(rng.integers(1, 5)), int(rng.integers(0, 5))
        lo, hi, ur, u, Lg, b = _cases(rng, m, N)
        terms = tuple(ObstacleTerms(0.0, -bj, tuple(a), bj, 0, (0.0,), (0.0,), (0.0,), (0.0,), 0.0)
                      for a, bj in zip(Lg.tolist(), b.tolist()))
        u_py, st_py, res_py, mod_py = finish_step(ur.tolist(), u.tolist(), "optimal", terms, lo.tolist(), hi.tolist(),
                                                  relaxed)
        uk = u.reshape(1, m).copy()
        code = np.zeros(1, dtype=np.int8)
        residual, slack, active = np.empty((1, N)), np.empty((1, N)), np.empty((1, N), dtype=bool)
        modified = np.empty(1, dtype=bool)
        _kernels.finish_row_general(0, ur.reshape(1, m), Lg.reshape(1, N, m), b.reshape(1, N), lo, hi, relaxed,
                                    FEAS_TOL, uk, code, residual, active, slack, modified)
        assert LABELS[int(code[0])] == st_py
        assert uk[0].tolist() == list(u_py)
        assert residual[0].tolist() == list(res_py)
        assert bool(modified[0]) == mod_py
        seen.add(st_py)
    assert {"optimal", "error", "relaxed" if relaxed else "infeasible"} <= seen
