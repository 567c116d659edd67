"""Acceptance tests of issue 3: every built-in scenario, with C3BF and unfiltered.

* with its own filter (C3BF) every scenario ends without collision and shows the
  behaviour its ``[expect]`` table names (reversing, braking, overtaking, ...);
* unfiltered (``barrier="none"``) every scenario collides: the reference drives
  into the obstacle, so the scenario really tests the filter;
* the ``fast`` scenarios: the HOCBF collides or goes infeasible, C3BF does neither;
* halving ``dt`` changes the minimum clearance of the static scenarios by < 1 mm.

Runs are cached in module-scoped fixtures.  The library runs are marked ``slow``
(``make test-fast`` leaves them out; ``make test`` runs them).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from c3bf.scenarios import list_scenarios, load_scenario
from c3bf.sim import simulate
from c3bf.sim.metrics import check_expectations, compute_metrics

NAMES = [s.name for s in list_scenarios()]
FAST = [n for n in NAMES if "fast" in n]
STATIC = [n for n in NAMES if not any(o.velocity.any() for o in load_scenario(n).obstacles)
          and len(load_scenario(n).agents) == 1]



@pytest.fixture(scope="module")
def run():
    """``run(name, barrier=None, dt_scale=1.0) -> metrics``, cached for the module."""
    cache: dict = {}

    def _run(name: str, barrier: str | None = None, dt_scale: float = 1.0) -> dict:
        key = (name, barrier, dt_scale)
        if key not in cache:
            sc = load_scenario(name)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                res = simulate(sc, barrier, dt=sc.dt * dt_scale)
            cache[key] = compute_metrics(res)
        return cache[key]

    return _run


def test_library_is_complete():
    """The built-in library covers what issue 3 asks for."""
    models = {load_scenario(n).model for n in NAMES}
    assert models == {"unicycle", "bicycle", "bicycle-steer", "quadrotor", "point2d", "point3d"}
    for model in ("unicycle", "bicycle"):
        ex = [load_scenario(n).expect for n in NAMES if load_scenario(n).model == model]
        for key in ("turns", "stops_short", "reverse", "overtakes"):
            assert any(e.get(key) for e in ex), (model, key)
    multi_agent = [len(load_scenario(n).agents) for n in NAMES]
    assert 2 in multi_agent and 4 in multi_agent
    assert FAST
    assert any(load_scenario(n).barrier == "c3bf-projection" for n in NAMES)
    for n in NAMES:
        sc = load_scenario(n)
        # keeps `c3bf paper` cheap: filter calls and RK4 steps per run
        assert sc.control_steps * len(sc.agents) <= 4000, n
        assert sc.control_steps * sc.substeps <= 8000, n


@pytest.mark.slow  # the whole scenario library
@pytest.mark.parametrize("name", NAMES)
def test_c3bf_safe_and_behaviour(run, name):
    sc = load_scenario(name)
    m = run(name)
    assert m["aborted"] is None
    checks = check_expectations(m, sc.expect)
    failed = {k: v[1] for k, v in checks.items() if not v[0]}
    assert not failed, f"{name}: {failed}"
    assert not m["collided"] and m["min_clearance_m"] > 0


@pytest.mark.slow  # the whole scenario library
@pytest.mark.parametrize("name", NAMES)
def test_unfiltered_collides(run, name):
    sc = load_scenario(name)
    if sc.expect.get("collides_without_filter", True) is False:
        pytest.skip("scenario declares that the reference alone is safe")
    m = run(name, "none")
    assert m["collided"], f"{name}: the reference alone misses the obstacle (min clearance {m['min_clearance_m']})"


@pytest.mark.slow  # the whole scenario library
@pytest.mark.parametrize("name", FAST)
def test_fast_hocbf_goes_infeasible_c3bf_does_not(run, name):
    """HOCBF goes infeasible; it collides only with steering-favouring QP weights; C3BF neither collides nor goes
    infeasible.

    What these two scenarios show (issue 12): in ``unicycle_fast_oncoming`` (weights ``[10, 0.1]``) the HOCBF
    collides; in ``point2d_fast_oncoming`` (``W = I``) it goes infeasible but stays clear, so "HOCBF fails"
    there means infeasible, not unsafe.  Over a grid of offsets and speeds the answer depends on the
    setting (weights, gamma, limits): see the fast-oncoming records of ``c3bf claims`` (docs/claims.md).
    """
    h = run(name, "hocbf")
    sc = load_scenario(name)
    assert h["infeasible_steps"] > 0
    w = sc.agents[0].filter.weights
    identity = w is None or all(v == 1.0 for v in w)
    assert h["collided"] == (not identity)
    c = run(name, "c3bf")
    assert not c["collided"]
    assert c["infeasible_steps"] == 0
    assert c["min_clearance_m"] > sc.agents[0].filter.margin - 1e-3


@pytest.mark.slow  # the whole scenario library
@pytest.mark.parametrize("name", STATIC)
def test_half_dt_changes_min_clearance_below_1mm(run, name):
    a = run(name)["min_clearance_m"]
    b = run(name, None, 0.5)["min_clearance_m"]
    assert abs(a - b) < 1e-3
