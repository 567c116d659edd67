"""The batched planar kernel's row loop (:func:`c3bf.batch._kernels.filter_rows`): rows are independent,
the obstacle values are checked in the loop, and the parallel chunks cover every row.

* A batch gives, row for row and bit for bit, what each row gives alone: with a mask whose number of
  present obstacles changes from row to row (the QP's box rows are rewritten only when it changes), for
  every planar model and barrier, with and without ``slack_penalty``.
* Invalid obstacle data (non-finite centres or velocities, radii or axes that are not finite and > 0)
  raises the NumPy backend's message, serial and parallel; masked entries are not read.
* ``parallel=True`` (chunks of ``PARALLEL_CHUNK_ROWS`` rows, dynamic schedule) equals the serial kernel
  bit for bit for batch sizes around the chunk size.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

pytest.importorskip("numba")

from c3bf.batch import BatchSafetyFilter  # noqa: E402
from c3bf.batch import _kernels as kern  # noqa: E402
from c3bf.bench import _batch_arrays, _problems  # noqa: E402
from c3bf.errors import C3BFInputError  # noqa: E402
from c3bf.models import make_model  # noqa: E402

FIELDS = ("status", "h", "Lf_h", "Lg_h", "residual", "active", "slack", "flags", "modified", "r")


def _filter(model_name, barrier="c3bf", **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return BatchSafetyFilter(make_model(model_name), barrier, backend="numba", **kw)


def _same(a, b):
    return np.array_equal(np.asarray(a), np.asarray(b), equal_nan=np.asarray(a).dtype.kind == "f")


def _assert_rows_equal(u, info, i, u1, info1):
    assert np.array_equal(u[i], u1[0]), i
    for f in FIELDS:
        assert _same(getattr(info, f)[i], getattr(info1, f)[0]), (i, f)


def _arrays(model_name, B, seed=1000):
    X, U, C, V, R = _batch_arrays(_problems(model_name, 6, B, seed=seed))
    rng = np.random.default_rng(seed)
    mask = rng.random(C.shape[:2]) < 0.6  # 0 to 6 present obstacles, changing from row to row
    mask[::7] = True
    mask[3::11] = False  # rows without a present obstacle
    axes = np.stack([R * rng.uniform(0.5, 1.0, R.shape), R], axis=-1)
    return X, U, C, V, R, mask, axes


@pytest.mark.parametrize("model_name,barrier,slack", [
    ("unicycle", "c3bf", None), ("bicycle", "c3bf", None), ("point2d", "c3bf", None),
    ("unicycle", "hocbf", None), ("point2d", "ho-sqrt", None), ("bicycle", "ellipse", None),
    ("unicycle", "c3bf-horizon", None), ("unicycle", "c3bf", 50.0)])
def test_masked_rows_in_a_batch_equal_each_row_alone(model_name, barrier, slack):
    X, U, C, V, R, mask, axes = _arrays(model_name, 60)
    kw = {} if slack is None else {"slack_penalty": slack}
    bf = _filter(model_name, barrier, **kw)
    extra = {"axes": axes} if barrier == "ellipse" else {}
    u, info = bf(X, U, C, V, R, mask=mask, **extra)
    n_present = mask.sum(axis=1)
    assert len(set(np.diff(n_present).tolist())) > 3 and (n_present == 0).any()  # the layout changes often
    status = set(np.asarray(info.status).tolist())
    assert "optimal" in status and bool(np.any(~info.modified))
    if barrier != "ellipse":  # (the ellipse barrier leaves these references alone)
        assert bool(np.any(info.modified))
    for i in range(X.shape[0]):
        one = {k: v[i:i + 1] for k, v in extra.items()}
        u1, info1 = bf(X[i:i + 1], U[i:i + 1], C[i:i + 1], V[i:i + 1], R[i:i + 1], mask=mask[i:i + 1], **one)
        _assert_rows_equal(u, info, i, u1, info1)


def _corrupt(kind, C, V, R, axes):
    C, V, R, axes = C.copy(), V.copy(), R.copy(), axes.copy()
    at = (5, 3)
    if kind == "center-nan":
        C[at + (1,)] = np.nan
    elif kind == "center-inf":
        C[at + (0,)] = -np.inf
    elif kind == "velocity-nan":
        V[at + (0,)] = np.nan
    elif kind == "velocity-inf":
        V[at + (1,)] = np.inf
    elif kind == "radius-zero":
        R[at] = 0.0
    elif kind == "radius-negative":
        R[at] = -0.2
    elif kind == "radius-nan":
        R[at] = np.nan
    elif kind == "radius-inf":
        R[at] = np.inf
    elif kind == "axis-zero":
        axes[at + (0,)] = 0.0
    elif kind == "axis-inf":
        axes[at + (1,)] = np.inf
    elif kind == "axis-nan":
        axes[at + (1,)] = np.nan
    return C, V, R, axes, at


KINDS = ("center-nan", "center-inf", "velocity-nan", "velocity-inf", "radius-zero", "radius-negative",
         "radius-nan", "radius-inf", "axis-zero", "axis-inf", "axis-nan")


@pytest.mark.parametrize("parallel", [False, True])
@pytest.mark.parametrize("kind", KINDS)
def test_invalid_obstacle_data_raises_the_numpy_backends_message(kind, parallel):
    X, U, C0, V0, R0, _mask, axes0 = _arrays("unicycle", 12)
    C, V, R, axes, at = _corrupt(kind, C0, V0, R0, axes0)
    barrier = "ellipse" if kind.startswith("axis") else "c3bf"
    extra = {"axes": axes} if barrier == "ellipse" else {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = BatchSafetyFilter(make_model("unicycle"), barrier, backend="numpy")
    with pytest.raises(C3BFInputError) as want:
        ref(X, U, C, V, R, **extra)
    bf = _filter("unicycle", barrier, parallel=parallel)
    with pytest.raises(C3BFInputError) as got:
        bf(X, U, C, V, R, **extra)
    assert str(got.value) == str(want.value)
    # the same entry masked is not read: the batch equals the one with a valid value there
    mask = np.ones(C.shape[:2], dtype=bool)
    mask[at] = False
    u, info = bf(X, U, C, V, R, mask=mask, **extra)
    clean = {"axes": axes0} if barrier == "ellipse" else {}
    u0, info0 = bf(X, U, C0, V0, R0, mask=mask, **clean)
    assert np.all(np.isfinite(u)) and np.array_equal(u, u0)
    for f in FIELDS:
        assert _same(getattr(info, f), getattr(info0, f)), f


@pytest.mark.parametrize("B", [1, kern.PARALLEL_CHUNK_ROWS - 1, kern.PARALLEL_CHUNK_ROWS,
                               kern.PARALLEL_CHUNK_ROWS + 1, 7 * kern.PARALLEL_CHUNK_ROWS + 5])
def test_parallel_chunks_cover_every_row(B):
    X, U, C, V, R, mask, _axes = _arrays("point2d", B, seed=7)
    ser, par = _filter("point2d"), _filter("point2d", parallel=True)
    for m in (None, mask):
        us, is_ = ser(X, U, C, V, R, mask=m)
        up, ip = par(X, U, C, V, R, mask=m)
        assert np.array_equal(us, up)
        for f in FIELDS:
            assert _same(getattr(is_, f), getattr(ip, f)), f
