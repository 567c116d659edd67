"""The batched kernels' memory handling: borrowed views, the output block, the compiled obstacle check."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("numba")

from numba import njit  # noqa: E402

from c3bf.batch import BatchSafetyFilter  # noqa: E402
from c3bf.batch import _kernels  # noqa: E402
from c3bf.batch.filter import _output_arrays  # noqa: E402
from c3bf.errors import C3BFInputError  # noqa: E402
from c3bf.models import make_model  # noqa: E402


@njit(cache=False)
def _write_through_borrowed(a, out):
    """Write through a borrowed view (and a slice of it) and read it back through the owner."""
    v = _kernels._borrow(a)
    v[0, 1] = 7.0
    w = v[1]
    w[0] = -3.0
    _kernels._keep(a)
    out[0] = a[0, 1]
    out[1] = a[1, 0]
    out[2] = v.shape[0] * 10 + v.shape[1]


def test_borrowed_view_aliases_its_array():
    a = np.zeros((2, 3))
    out = np.zeros(3)
    _write_through_borrowed(a, out)
    assert a[0, 1] == 7.0 and a[1, 0] == -3.0  # the same memory
    assert out.tolist() == [7.0, -3.0, 23.0]  # same shape, read back through the owner


@pytest.mark.parametrize("B,N,m", [(5, 3, 2), (4, 1, 4), (3, 0, 3)])
def test_output_arrays_are_disjoint_contiguous_and_typed(B, N, m):
    arrs = _output_arrays(B, N, m)
    shapes = [(B, N)] * 7 + [(B, N, m), (B, m), (B, N), (B,), (B,)]
    dtypes = [np.float64] * 6 + [np.int64, np.float64, np.float64, np.bool_, np.bool_, np.int8]
    for a, shp, dt in zip(arrs, shapes, dtypes):
        assert a.shape == shp and a.dtype == dt and a.flags.c_contiguous
    if B * N:  # u is its own array: keeping it does not keep the per-pair block alive
        assert not np.shares_memory(arrs[8], arrs[0].base)
    # write a distinct pattern into each array, then check none overwrote another
    for k, a in enumerate(arrs):
        a[...] = (k % 2 == 1) if a.dtype == np.bool_ else k + 1
    for k, a in enumerate(arrs):
        want = (k % 2 == 1) if a.dtype == np.bool_ else k + 1
        assert np.all(a == want), k


@pytest.mark.parametrize("model_name", ["point3d", "quadrotor"])
def test_compiled_obstacle_check_reads_every_coordinate(model_name):
    bf = BatchSafetyFilter(make_model(model_name), "c3bf", backend="numba")
    B, N = 3, 2
    X = np.zeros((B, bf.model.n))
    if model_name == "quadrotor":
        U = np.full((B, 4), bf.model.hover_thrust)
    else:
        U = np.zeros((B, bf.m))
    C = np.tile(np.array([[2.0, 0.0, 0.0], [0.0, 2.0, 1.0]]), (B, 1, 1))
    V = np.zeros((B, N, 3))
    R = np.full((B, N), 0.3)
    u, info = bf(X, U, C, V, R)
    assert np.all(np.isfinite(u))
    for name, arr, idx in (("centers", C, (1, 1, 2)), ("velocities", V, (2, 0, 2))):
        bad = arr.copy()
        bad[idx] = np.nan  # the third coordinate only
        args = {"centers": C, "velocities": V, name: bad}
        with pytest.raises(C3BFInputError, match=name):
            bf(X, U, args["centers"], args["velocities"], R)
    with pytest.raises(C3BFInputError, match="radii"):
        bf(X, U, C, V, np.where(np.arange(N) == 1, -0.1, 0.3) * np.ones((B, 1)))
    mask = np.ones((B, N), dtype=bool)
    mask[1, 1] = False
    bad = C.copy()
    bad[1, 1, 2] = np.nan  # masked entries are padding: not read, not checked
    u2, _ = bf(X, U, bad, V, R, mask=mask)
    assert np.all(np.isfinite(u2))
