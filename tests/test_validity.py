"""The numerical Table I: C3BF valid where the paper says so, the ellipse CBF invalid for acceleration models."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from c3bf.models import make_model
from c3bf.study.validity import degenerate_examples, format_validity, validity_table


@pytest.fixture(scope="module")
def rows():
    return validity_table(samples=400, seed=0)


def _row(rows, barrier, model, obstacle, extra=False):
    hits = [
        r
        for r in rows
        if r["barrier"] == barrier and r["model"] == model and r["obstacle"] == obstacle and r["extra"] == extra
    ]
    assert len(hits) == 1, (barrier, model, obstacle)
    return hits[0]


@pytest.mark.parametrize("obstacle", ["static", "moving"])
@pytest.mark.parametrize("model", ["unicycle", "quadrotor", "point2d", "point3d", "bicycle"])
def test_c3bf_valid_unbounded(rows, model, obstacle):
    r = _row(rows, "c3bf", model, obstacle, extra=model.startswith("point"))
    assert r["n"] == 400
    assert r["fail_unbounded"] == 0.0
    assert r["domain"] == ("C" if model == "bicycle" else "D")
    assert r["inputs_never_entering"] == []


@pytest.mark.parametrize("obstacle", ["static", "moving"])
def test_projection_and_ho_sqrt_valid_for_quadrotor_cylinders(rows, obstacle):
    for barrier in ("c3bf-projection", "ho-sqrt"):
        r = _row(rows, barrier, "quadrotor", obstacle, extra=True)
        assert r["shape"] == "cylinder" and r["fail_unbounded"] == 0.0


@pytest.mark.parametrize("obstacle", ["static", "moving"])
@pytest.mark.parametrize("model", ["unicycle", "quadrotor", "point2d", "point3d"])
def test_ellipse_invalid_for_acceleration_models(rows, model, obstacle):
    r = _row(rows, "ellipse", model, obstacle, extra=model.startswith("point"))
    assert r["fail_unbounded"] > 0
    assert r["fail_bounded"] >= r["fail_unbounded"]
    c = r["counterexample"]
    assert r["counterexample_kind"] == "unbounded"
    assert np.all(np.asarray(c["Lg_h"]) == 0) and c["Lf_h"] + c["h"] < 0
    assert len(r["inputs_never_entering"]) == (4 if model == "quadrotor" else 2 if model != "point3d" else 3)
    if model in ("unicycle", "quadrotor"):
        assert r["agrees"] == "yes"


def test_ellipse_bicycle_static_valid_unbounded_without_acceleration(rows):
    r = _row(rows, "ellipse", "bicycle", "static")
    assert r["fail_unbounded"] == 0.0
    assert r["inputs_never_entering"] == ["a"]
    # ... but a constructed state with the obstacle dead ahead (L_g h = 0) violates it
    assert r["degenerate_counterexample"] is not None and r["agrees"] == "no"
    assert r["fail_bounded"] > 0  # the bounded slip angle is not always enough


def test_hocbf_no_steering_only_at_the_axle(rows):
    assert _row(rows, "hocbf", "unicycle", "static")["inputs_never_entering"] == []
    assert _row(rows, "hocbf", "unicycle l=0", "static", extra=True)["inputs_never_entering"] == ["alpha"]


def test_bicycle_c3bf_on_d_is_an_extra_row(rows):
    r = _row(rows, "c3bf", "bicycle", "moving", extra=True)
    assert r["domain"] == "D" and r["agrees"] == "n/a"


def test_counterexamples_violate_the_condition_at_every_corner_of_the_box(rows):
    """Each recorded counterexample, re-checked independently: the CBF bracket
    ``L_f h + L_g h u + gamma h`` (gamma = 1) is below zero at every corner of the
    model's input box (so its supremum over the box is), and that supremum is the
    recorded ``sup_bounded``; an "unbounded" counterexample also has ``L_g h = 0``."""
    seen = 0
    for r in rows:
        c = r["counterexample"]
        if c is None:
            continue
        seen += 1
        params = {"l": 0.0} if r["model"] == "unicycle l=0" else {}
        model = make_model(r["model"].split()[0], **params)
        lg = np.asarray(c["Lg_h"])
        corners = [c["Lf_h"] + lg @ np.asarray(u) + c["h"]
                   for u in itertools.product(*zip(model.u_min, model.u_max))]
        assert max(corners) == pytest.approx(c["sup_bounded"], rel=1e-12, abs=1e-12)
        assert max(corners) < 0, (r["barrier"], r["model"], r["obstacle"])
        if r["counterexample_kind"] == "unbounded":
            assert np.all(np.abs(lg) <= 1e-9 * (1 + abs(c["Lf_h"])))
    assert seen >= 8


@pytest.mark.parametrize("barrier", ["ellipse", "hocbf"])
def test_bicycle_moving_invalid_only_on_degenerate_set(rows, barrier):
    r = _row(rows, barrier, "bicycle", "moving")
    assert r["fail_unbounded"] == 0.0
    assert r["degenerate_counterexample"] is not None and r["agrees"] == "yes"


def test_degenerate_examples_violate_on_the_set_lg_zero():
    for ex in degenerate_examples():
        lg = np.abs(np.asarray(ex["Lg_h"]))
        assert lg.max() < 1e-12 * (1 + abs(ex["Lf_h"]))
        assert ex["Lf_h + gamma h"] < 0


def test_format_and_determinism(rows):
    text = format_validity(rows)
    assert "paper (Table I)" in text and "agrees" in text
    assert "Valid CBF in C" in text and "Not a valid CBF" in text
    assert len(text.splitlines()) > len(rows)
    again = validity_table(samples=20, seed=3)
    assert [r["fail_bounded"] for r in again] == [r["fail_bounded"] for r in validity_table(samples=20, seed=3)]
    with pytest.raises(ValueError, match="validity_table samples: expected an integer >= 1, got 0"):
        validity_table(samples=0)
    for bad in (True, 2.5, "100"):
        with pytest.raises(ValueError, match="validity_table samples"):
            validity_table(samples=bad)
    with pytest.raises(ValueError, match="validity_table gamma: expected a finite number > 0"):
        validity_table(samples=5, gamma=0.0)


@pytest.mark.parametrize("obstacle", ["static", "moving"])
@pytest.mark.parametrize("model", ["unicycle", "quadrotor", "point2d", "point3d", "bicycle"])
def test_horizon_c3bf_valid_unbounded(rows, model, obstacle):
    """c3bf-horizon (issue 9): no sampled state violates the CBF condition with unbounded input."""
    r = _row(rows, "c3bf-horizon", model, obstacle, extra=True)
    assert r["n"] == 400
    assert r["fail_unbounded"] == 0.0
    assert r["domain"] == ("C" if model == "bicycle" else "D")
    assert r["inputs_never_entering"] == []
    assert r["agrees"] == "n/a"


# ----------------------------------------------------------------------------- {L_g h = 0} for every Table I row
@pytest.fixture(scope="module")
def degenerate():
    from c3bf.study.validity import degenerate_states

    return degenerate_states(seed=0)


def test_degenerate_states_cover_every_table_i_row(degenerate):
    """One answer per paper row: a state rebuilt from the record lies on {L_g h = 0} in the row's domain, with the
    reported Lf h + gamma h; or the set is empty there, with the algebra, and the search finds nothing."""
    from c3bf.barriers import make_barrier
    from c3bf.geometry import Obstacle
    from c3bf.study.validity import DEGENERATE_TOL, EMPTY_DEGENERATE, ROWS

    paper = [s for s in ROWS if not s.extra]
    assert [d["row"] for d in degenerate] == [
        f"{s.barrier} / {s.model} / {'moving' if s.moving else 'static'}" for s in paper]
    for spec, d in zip(paper, degenerate):
        key = (spec.barrier, spec.model, "moving" if spec.moving else "static")
        assert d["empty"] == (key in EMPTY_DEGENERATE)
        if d["empty"]:
            assert not d["found"] and "empty in" in d["reason"], d["row"]
            continue
        assert d["found"], d["row"]
        model = make_model(spec.model)
        kw = {"axes": np.array([0.3, 0.2, 0.25][:model.dim])} if spec.shape == "ellipse" else {"radius": 0.3}
        obs = Obstacle(d["center"], velocity=d["velocity"], **kw)
        lie = make_barrier(spec.barrier).lie(model, np.array(d["x"]), obs)
        scale = np.abs(lie.dh_dp).sum() + np.abs(lie.dh_dv).sum()
        assert np.max(np.abs(lie.Lg_h)) <= DEGENERATE_TOL * scale + 1e-15, d["row"]
        assert lie.Lf_h + lie.h == pytest.approx(d["value"], rel=1e-9, abs=1e-12)
        assert obs.clearance(model.position(np.array(d["x"])), model.default_radius) > 0  # in D
        if spec.domain == "C":
            assert lie.h >= -1e-9
        if spec.paper.startswith("Not a valid"):  # the paper's "not valid" rows: the condition fails on the set
            assert d["value"] < 0, d["row"]
    # the rows the paper calls valid keep the condition on the set where a state exists
    byrow = {d["row"]: d for d in degenerate}
    assert byrow["hocbf / bicycle / static"]["value"] >= 0
    assert byrow["c3bf / bicycle / moving"]["value"] >= -1e-6
