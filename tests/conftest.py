"""Shared helpers for the c3bf tests: an RK4 step, seeded state and obstacle samplers.

The helpers are plain functions exposed through the ``tools`` fixture so that
test modules do not import ``conftest`` directly.

Test tiers: the ``slow`` marker (registered in pyproject.toml) marks the runs of the
whole scenario library, the ``c3bf paper`` report pipeline and the Ray tests;
``make test-fast`` deselects them with ``-m "not slow"``.  Tests that use the Ray
executor are marked here, by name (``ray`` as a word of the test name), so that a
new Ray test cannot be forgotten.
"""

from __future__ import annotations

import re
import types

import numpy as np
import pytest

import c3bf
from c3bf.sim.integrate import rk4_step

MODELS = ("unicycle", "bicycle", "bicycle-steer", "quadrotor", "point2d", "point3d")
BARRIERS = ("c3bf", "c3bf-projection", "hocbf", "ho-sqrt", "ellipse")


def rk4(model, x, u, dt):
    """One RK4 step of the control-affine model ``x_dot = f(x) + g(x) u`` (``dt`` may be negative).

    Uses ``f + g u`` rather than ``model.dynamics``, which for the exact bicycle is not control-affine.
    """
    return rk4_step(lambda z, w: model.f(z) + model.g(z) @ w, x, u, dt)


def random_state(name, model, rng):
    """A state with the reference point near the origin and speeds clearly above 0.05 m/s."""
    if name == "unicycle":
        v = rng.choice([-1, 1]) * rng.uniform(0.1, 0.6)
        return np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), rng.uniform(-3, 3), v, rng.uniform(-2, 2)])
    if name == "bicycle":
        return np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), rng.uniform(-3, 3), rng.uniform(0.2, 2.0)])
    if name == "bicycle-steer":
        return np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), rng.uniform(-3, 3), rng.uniform(0.2, 2.0),
                         rng.uniform(-model.params.delta_max, model.params.delta_max)])
    if name == "quadrotor":
        x = np.zeros(12)
        x[0:3] = rng.uniform(-0.2, 0.2, 3)
        x[3:6] = rng.uniform(-1, 1, 3)
        x[6:8] = rng.uniform(-0.5, 0.5, 2)
        x[8] = rng.uniform(-3, 3)
        x[9:12] = rng.uniform(-2, 2, 3)
        return x
    d = model.dim
    return np.r_[rng.uniform(-0.2, 0.2, d), rng.uniform(-1, 1, d)]


def random_obstacle(barrier_name, model, x, rng, moving=True, speed=1.0):
    """An obstacle clearly outside the inflated radius of the vehicle point at ``x``."""
    d = model.dim
    pv = model.position(x)
    direction = rng.normal(size=d)
    direction /= np.linalg.norm(direction)
    vel = rng.normal(size=d) * speed if moving else np.zeros(d)
    if barrier_name == "c3bf-projection":
        radius = rng.uniform(0.15, 0.4)
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        # distance measured in the plane normal to the axis
        perp = direction - (direction @ axis) * axis
        perp /= np.linalg.norm(perp)
        dist = rng.uniform(1.3, 3.0) * (radius + model.default_radius) + 0.1
        center = pv + dist * perp + rng.uniform(-1, 1) * axis
        return c3bf.Obstacle(center=center, velocity=vel, radius=radius, axis=axis, height=np.inf)
    if barrier_name == "ellipse":
        axes = rng.uniform(0.15, 0.5, d)
        dist = rng.uniform(1.3, 3.0) * (axes.max() + model.default_radius) + 0.1
        return c3bf.Obstacle(center=pv + dist * direction, velocity=vel, axes=axes)
    radius = rng.uniform(0.15, 0.4)
    dist = rng.uniform(1.3, 3.0) * (radius + model.default_radius) + 0.1
    return c3bf.Obstacle(center=pv + dist * direction, velocity=vel, radius=radius)


def pairs():
    """Every defined (model, barrier) pair."""
    out = []
    for m in MODELS:
        dim = c3bf.make_model(m).dim
        for b in BARRIERS:
            if b == "c3bf-projection" and dim != 3:
                continue
            out.append((m, b))
    return out


def matches_reference(filt, x, u_ref, obstacles):
    """Assert that ``filt(x, u_ref, obstacles)`` equals ``filt.call_reference`` on the same problem: the same
    status, ``limits_active`` and ``modified``, ``u`` and the residuals to 1e-6 (scaled); returns the info."""
    u1, i1 = filt(x, u_ref, obstacles)
    u2, i2 = filt.call_reference(x, u_ref, obstacles)
    assert i1.status == i2.status
    assert i1.limits_active == i2.limits_active
    assert i1.modified == i2.modified
    scale = 1.0 + float(np.max(np.abs(u2)))
    np.testing.assert_allclose(u1, u2, rtol=0, atol=1e-6 * scale)
    np.testing.assert_allclose(i1.residual, i2.residual, rtol=1e-6, atol=1e-6 * scale)
    return i1


@pytest.fixture(scope="session")
def tools():
    return types.SimpleNamespace(
        rk4=rk4, random_state=random_state, random_obstacle=random_obstacle, pairs=pairs, MODELS=MODELS,
        matches_reference=matches_reference,
    )


_RAY_TEST = re.compile(r"(^|_)ray(_|$|\[)")


def pytest_collection_modifyitems(config, items):
    """Mark every test with ``ray`` as a word of its name ``slow`` (it starts a Ray cluster)."""
    for item in items:
        if _RAY_TEST.search(item.name):
            item.add_marker(pytest.mark.slow)
