"""FilterConfig (the validated options shared by the filters), the Status codes, and FilterInfo's fields."""

from __future__ import annotations

import numpy as np
import pytest

import c3bf
from c3bf import Obstacle, SafetyFilter
from c3bf.errors import C3BFInputError
from c3bf.filter import FEAS_TOL, FilterConfig, FilterInfo, Status
from c3bf.filter.info import ObstacleTerms
from c3bf.qp import INF


def test_status_codes_and_labels():
    assert [int(s) for s in (Status.OPTIMAL, Status.INFEASIBLE, Status.ERROR, Status.RELAXED)] == [0, 1, 2, 3]
    assert [str(s) for s in Status] == ["optimal", "infeasible", "error", "relaxed"]
    assert [s.label for s in Status] == ["optimal", "infeasible", "error", "relaxed"]
    f = SafetyFilter(c3bf.make_model("unicycle"), "c3bf")
    _, info = f(np.zeros(5), [0.0, 0.0], [])
    assert info.code is Status.OPTIMAL and str(info.code) == info.status
    assert FEAS_TOL == 1e-7


def test_config_holds_the_validated_values():
    model = c3bf.make_model("unicycle")
    cfg = FilterConfig.from_args(model, "c3bf", 2, [1.0, 3.0], [-1.0, -np.inf], [np.inf, 2.0], 0.1, 0.05, None, "exact")
    assert cfg.gamma == 2.0 and isinstance(cfg.gamma, float)
    np.testing.assert_array_equal(cfg.W, np.diag([1.0, 3.0]))
    np.testing.assert_array_equal(cfg.w_diag, [1.0, 3.0])
    np.testing.assert_array_equal(cfg.lo, [-1.0, -INF])
    np.testing.assert_array_equal(cfg.hi, [INF, 2.0])
    np.testing.assert_array_equal(cfg.u_min, [-1.0, -np.inf])
    assert cfg.robot_radius == 0.1 and cfg.margin == 0.05 and cfg.fallback == "exact"
    assert cfg.barrier.name == "c3bf" and cfg.model is model and cfg.relative_degree == 1
    free = FilterConfig.from_args(model, u_min=-np.inf, u_max=np.inf)
    assert free.lo is None and free.hi is None
    full = FilterConfig.from_args(model, weights=[[2.0, 0.5], [0.5, 1.0]])
    assert full.w_diag is None
    # the model's own bounds are copied, not shared
    assert FilterConfig.from_args(model).u_min is not model.u_min


@pytest.mark.parametrize("kw, match", [
    (dict(gamma=0.0), "gamma"), (dict(gamma="x"), "gamma"), (dict(weights=[1.0, -1.0]), "weights"),
    (dict(weights=[[1.0, 2.0], [0.0, 1.0]]), "symmetric"), (dict(weights=[[1.0, 2.0], [2.0, 1.0]]), "positive-definite"),
    (dict(u_min=[0.0, 0.0], u_max=[-1.0, 1.0]), "u_min <= u_max"), (dict(u_min=[np.nan, 0.0]), "NaN"),
    (dict(u_max=[1.0, 2.0, 3.0]), r"shape \(2,\)"), (dict(margin=-0.1), "margin"), (dict(robot_radius=np.inf), "robot_radius"),
    (dict(slack_penalty=0.0), "slack_penalty"), (dict(fallback="fastest"), "fallback"), (dict(barrier=3), "Barrier"),
])
def test_config_rejects_bad_options(kw, match):
    model = c3bf.make_model("unicycle")
    with pytest.raises(C3BFInputError, match=match):
        FilterConfig.from_args(model, **kw)
    with pytest.raises(C3BFInputError, match=match):
        SafetyFilter(model, **kw)
    with pytest.raises(C3BFInputError, match="BatchSafetyFilter"):
        FilterConfig.from_args(model, owner="BatchSafetyFilter", **kw)


def test_assigned_options_are_validated_and_used():
    model = c3bf.make_model("point2d")
    f = SafetyFilter(model, "c3bf")
    ob = Obstacle([1.5, 0.0], velocity=[-0.2, 0.0], radius=0.3)
    x = np.array([0.0, 0.0, 0.5, 0.0])
    with pytest.raises(C3BFInputError, match="gamma"):
        f.gamma = -1.0
    assert f.gamma == 1.0 and f.config.gamma == 1.0
    f.u_max = [0.1, 0.1]
    assert f.config.hi.tolist() == [0.1, 0.1]
    u, _ = f(x, [1.0, 1.0], [ob])
    assert np.all(u <= 0.1)
    f.W = [2.0, 1.0]
    np.testing.assert_array_equal(f.config.W, np.diag([2.0, 1.0]))
    np.testing.assert_array_equal(f(x, [0.0, 0.0], [ob])[0], f.call_reference(x, [0.0, 0.0], [ob])[0])


def test_info_fields_are_named_and_cached():
    model = c3bf.make_model("quadrotor")
    f = SafetyFilter(model, "c3bf-projection")
    x = np.zeros(12)
    obs = [Obstacle([1.0, 0.2, 0.1], velocity=[-0.4, 0.0, 0.0], radius=0.2),
           Obstacle([0.8, -0.3, 0.0], radius=0.1, axis=[0.0, 0.0, 1.0], height=np.inf)]
    u_ref = (model.u_min + model.u_max) / 2
    u, info = f(x, u_ref, obs)
    _, ref = f.call_reference(x, u_ref, obs)
    assert isinstance(info, FilterInfo) and all(isinstance(t, ObstacleTerms) for t in info.terms)
    assert "h" not in info.__dict__  # not built until read
    h = info.h
    for j, t in enumerate(info.terms):
        assert t.h == pytest.approx(ref.h[j], rel=1e-12)
        assert t.b == pytest.approx(-(ref.Lf_h[j] + f.gamma * ref.h[j]), rel=1e-12)
        np.testing.assert_allclose(t.Lg_h, ref.Lg_h[j], rtol=1e-12, atol=1e-12)
        assert t.r == ref.lie.r[j]
    np.testing.assert_allclose(info.residual, info.Lg_h @ u - info.b, rtol=0, atol=1e-12)
    np.testing.assert_allclose(info.residual, info.Lf_h + info.Lg_h @ u + f.gamma * info.h, rtol=0, atol=1e-9)
    assert info.h is h and info.__dict__["h"] is h  # then cached
    assert info.lie.h is h and info.lie.Lg_h is info.Lg_h


def test_filter_pickles_and_copies():
    import copy
    import pickle

    f = SafetyFilter(c3bf.make_model("bicycle"), "c3bf", gamma=1.5, fallback="penalty", u_max=[1.0, 0.3])
    x = np.array([0.0, 0.0, 0.1, 0.8])
    obs = [Obstacle([1.2, 0.1], velocity=[-0.3, 0.0], radius=0.3), Obstacle([1.0, -0.4], radius=0.2)]
    u, info = f(x, [0.5, 0.0], obs)
    for g in (pickle.loads(pickle.dumps(f)), copy.deepcopy(f)):
        assert g.config.gamma == 1.5 and g.fallback == "penalty"
        ug, ig = g(x, [0.5, 0.0], obs)
        np.testing.assert_array_equal(ug, u)
        assert ig.status == info.status


def test_config_replace_revalidates():
    model = c3bf.make_model("unicycle")
    cfg = FilterConfig.from_args(model, "hocbf", 2.0, [1.0, 2.0], margin=0.1, fallback="penalty")
    again = FilterConfig.from_args(**cfg.options())
    for name in ("gamma", "robot_radius", "margin", "slack_penalty", "fallback", "relative_degree"):
        assert getattr(again, name) == getattr(cfg, name)
    np.testing.assert_array_equal(again.W, cfg.W)
    new = cfg.replace(gamma=0.5, u_max=[0.2, 0.2])
    assert new.gamma == 0.5 and new.hi.tolist() == [0.2, 0.2] and new.margin == 0.1 and cfg.gamma == 2.0
    with pytest.raises(C3BFInputError, match="gamma"):
        cfg.replace(gamma=-2.0)
    with pytest.raises(TypeError, match="unknown option"):
        cfg.replace(gama=1.0)
