"""Tests of the integrator (c3bf.sim.integrate): RK4 order, zero-order hold, batch axes."""

from __future__ import annotations

import math

import numpy as np
import pytest

import c3bf
from c3bf.errors import C3BFInputError
from c3bf.sim import hold as sim_hold
from c3bf.sim import rk4_step as sim_rk4_step
from c3bf.sim.integrate import hold, rk4_step

MODELS = ("unicycle", "bicycle", "quadrotor", "point2d", "point3d")


def _oscillator(x, u):
    """Harmonic oscillator over batch axes; exact solution (cos t, -sin t) from (1, 0)."""
    return np.stack([x[..., 1], -x[..., 0]], axis=-1)


def test_rk4_is_fourth_order():
    errs = []
    for dt in (0.1, 0.05):
        x = np.array([1.0, 0.0])
        for _ in range(int(round(1.0 / dt))):
            x = rk4_step(_oscillator, x, None, dt)
        errs.append(abs(x[0] - math.cos(1.0)) + abs(x[1] + math.sin(1.0)))
    assert 12.0 < errs[0] / errs[1] < 20.0  # ~2^4


def test_compatibility_names():
    assert sim_rk4_step is rk4_step and sim_hold is hold


def test_hold_is_substeps_rk4_steps_with_the_input_held():
    model = c3bf.make_model("bicycle").plant()
    x0 = np.array([0.1, -0.2, 0.4, 1.2])
    u = np.array([0.5, 0.1])
    seen = []
    out = hold(model.dynamics, x0, u, 0.05, 5, on_substep=lambda x, k: seen.append((k, x.copy())))
    x = x0
    for k in range(5):
        x = rk4_step(model.dynamics, x, u, 0.01)
        assert seen[k][0] == k
        np.testing.assert_array_equal(seen[k][1], x)
    np.testing.assert_array_equal(out, x)
    assert len(seen) == 5
    # without a callback the result is the same
    np.testing.assert_array_equal(hold(model.dynamics, x0, u, 0.05, 5), out)


@pytest.mark.parametrize("bad", [0, -1, 2.5, True, "3"])
def test_hold_rejects_bad_substeps(bad):
    with pytest.raises(C3BFInputError, match="substeps"):
        hold(_oscillator, np.array([1.0, 0.0]), None, 0.1, bad)


@pytest.mark.parametrize("name", MODELS)
def test_batched_steps_equal_row_by_row(tools, name):
    """rk4_step and hold on a (4, 3, n) batch of plants equal the single-robot steps row by row."""
    model = c3bf.make_model(name)
    plant = model.plant()
    rng = np.random.default_rng(21)
    X = np.array([tools.random_state(name, model, rng) for _ in range(12)]).reshape(4, 3, model.n)
    U = rng.uniform(model.u_min, model.u_max, size=(4, 3, model.m))
    step = rk4_step(plant.dynamics, X, U, 0.01)
    held = hold(plant.dynamics, X, U, 0.05, 5)
    assert step.shape == held.shape == X.shape
    for i in range(4):
        for j in range(3):
            np.testing.assert_allclose(step[i, j], rk4_step(plant.dynamics, X[i, j], U[i, j], 0.01),
                                       rtol=1e-13, atol=1e-15)
            np.testing.assert_allclose(held[i, j], hold(plant.dynamics, X[i, j], U[i, j], 0.05, 5),
                                       rtol=1e-12, atol=1e-14)
