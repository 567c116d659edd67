"""issue 10: BatchSafetyFilter reports cylinders seen through their enclosing sphere ("enclosed"), as SafetyFilter."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import c3bf
from c3bf import Obstacle, SafetyFilter
from c3bf.barriers import FLAG_ENCLOSED
from c3bf.batch import BatchSafetyFilter, obstacle_arrays
from c3bf.errors import C3BFInputError

BACKENDS = ["numpy", pytest.param("numba", marks=pytest.mark.skipif(
    not c3bf.batch.filter.numba_available(), reason="the numba backend needs numba"))]


@pytest.mark.parametrize("backend", BACKENDS)
def test_batch_flags_enclosed_cylinders_as_the_single_filter(backend):
    model = c3bf.make_model("point3d")
    obs = [Obstacle([2.0, 0.3, 0.0], radius=0.2, axis=[0.0, 0.0, 1.0], height=3.0),
           Obstacle([1.5, -1.0, 0.2], radius=0.3)]
    x = np.array([0.0, 0.0, 0.0, 0.5, 0.0, 0.0])
    ur = np.array([1.0, 0.0, 0.0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, si = SafetyFilter(model, "c3bf", limits=False)(x, ur, obs)
    arrays = obstacle_arrays(obs, "c3bf")
    assert arrays["enclosed"].tolist() == [True, False]
    batch = BatchSafetyFilter(model, "c3bf", backend=backend)
    _, bi = batch(x[None], ur[None], **arrays)
    assert [bi.flag_names(0, j) for j in range(2)] == list(si.flags)
    assert bi.flags[0, 0] & FLAG_ENCLOSED and not bi.flags[0, 1] & FLAG_ENCLOSED
    # a masked entry is never flagged
    _, bm = batch(x[None], ur[None], **arrays, mask=np.array([False, True]))
    assert bm.flags[0, 0] == 0


def test_enclosed_must_be_a_bool_array_of_the_obstacle_shape():
    batch = BatchSafetyFilter(c3bf.make_model("point3d"), "c3bf", backend="numpy")
    x, ur = np.zeros((1, 6)), np.zeros((1, 3))
    with pytest.raises(C3BFInputError, match="enclosed: expected a bool array"):
        batch(x, ur, np.ones((2, 3)), None, np.ones(2), enclosed=[1, 0])
    with pytest.raises(C3BFInputError, match="enclosed: expected a bool array"):
        batch(x, ur, np.ones((2, 3)), None, np.ones(2), enclosed=np.array([True]))
