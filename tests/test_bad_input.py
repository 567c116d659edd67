"""Bad input raises C3BFInputError naming what was expected; bad *situations* never raise or return NaN."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import c3bf
from c3bf import C3BFInputError, Obstacle, SafetyFilter, UnsupportedObstacleError


def _all_finite(u, info):
    assert np.all(np.isfinite(u))
    for name in ("h", "Lf_h", "Lg_h", "residual", "slack"):
        arr = np.asarray(getattr(info, name), dtype=float)
        assert np.all(np.isfinite(arr)), f"info.{name} = {arr}"
    if info.lie is not None:
        for name in ("h", "Lf_h", "Lg_h", "dh_dp", "dh_dv", "p", "v", "r"):
            assert np.all(np.isfinite(getattr(info.lie, name))), name
    assert np.isfinite(info.solve_time_s)


@pytest.fixture
def uni():
    model = c3bf.make_model("unicycle")
    return model, SafetyFilter(model, "c3bf"), Obstacle([1.0, 0.0], velocity=[-0.1, 0.0], radius=0.2)


# ------------------------------------------------------------------ NaN / inf
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nonfinite_state(uni, bad):
    model, filt, obs = uni
    x = np.array([0, 0, 0, 0.2, bad])
    with pytest.raises(C3BFInputError, match="expected finite values") as err:
        filt(x, [0, 0], [obs])
    assert "unicycle" in str(err.value) and "omega" in str(err.value)
    with pytest.raises(C3BFInputError, match="finite"):
        c3bf.make_barrier("c3bf").lie(model, x, obs)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_nonfinite_reference(uni, bad):
    model, filt, obs = uni
    with pytest.raises(C3BFInputError, match="u_ref") as err:
        filt(np.zeros(5), [bad, 0.0], [obs])
    assert "finite" in str(err.value)


@pytest.mark.parametrize("field", ["center", "velocity"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_nonfinite_obstacle(uni, field, bad):
    model, filt, obs = uni
    kwargs = {"center": [1.0, 0.0], "velocity": [0.0, 0.0], "radius": 0.2}
    kwargs[field] = [bad, 0.0]
    with pytest.raises(C3BFInputError, match=rf"Obstacle {field}\[0\]: expected a finite number, got {bad}"):
        Obstacle(**kwargs)
    # an obstacle mutated after construction (e.g. by a perception callback) is caught too
    ob = Obstacle([1.0, 0.0], radius=0.2)
    setattr(ob, field, np.array([bad, 0.0]))
    with pytest.raises(C3BFInputError, match="expected a finite center and velocity"):
        filt(np.zeros(5), [0.0, 0.0], [ob])
    with pytest.raises(C3BFInputError, match="obstacle 0"):
        c3bf.make_barrier("hocbf").lie(model, np.zeros(5), ob)


# ------------------------------------------------------------------ shapes
def test_wrong_shapes(uni):
    model, filt, obs = uni
    with pytest.raises(C3BFInputError, match=r"expected shape \(5,\), got shape \(4,\)"):
        filt(np.zeros(4), [0, 0], [obs])
    with pytest.raises(C3BFInputError, match=r"expected shape \(2,\), got shape \(3,\)"):
        filt(np.zeros(5), [0, 0, 0], [obs])
    with pytest.raises(C3BFInputError, match=r"expected shape \(5,\)"):
        filt(np.zeros((5, 1)), [0, 0], [obs])
    with pytest.raises(C3BFInputError, match="numeric array"):
        filt("state", [0, 0], [obs])
    with pytest.raises(C3BFInputError, match="expected a c3bf.Obstacle, got dict"):
        filt(np.zeros(5), [0, 0], [{"center": [1, 0]}])
    with pytest.raises(C3BFInputError, match=r"weights: expected shape \(2,\) or \(2, 2\)"):
        SafetyFilter(model, weights=np.ones(3))
    with pytest.raises(C3BFInputError, match="positive-definite"):
        SafetyFilter(model, weights=[[1.0, 0.0], [0.0, -1.0]])
    with pytest.raises(C3BFInputError, match="symmetric"):
        SafetyFilter(model, weights=[[1.0, 0.5], [0.0, 1.0]])
    with pytest.raises(C3BFInputError, match=r"u_min: expected shape \(2,\)"):
        SafetyFilter(model, u_min=[0, 0, 0])


# ------------------------------------------------------------------ radii, margins, gains
@pytest.mark.parametrize("kw", [{"robot_radius": -0.1}, {"margin": -0.01}, {"margin": np.inf}, {"robot_radius": "big"}])
def test_negative_radii_and_margins(kw):
    model = c3bf.make_model("unicycle")
    name = next(iter(kw))
    with pytest.raises(C3BFInputError, match=f"{name}: expected a") as err:
        SafetyFilter(model, **kw)
    assert ">= 0" in str(err.value)
    with pytest.raises(C3BFInputError, match=name):
        c3bf.make_barrier("c3bf").lie(model, np.zeros(5), Obstacle([1, 0], radius=0.2), **kw)


@pytest.mark.parametrize("gamma", [0.0, -1.0, np.nan, "x"])
def test_bad_gamma(gamma):
    with pytest.raises(C3BFInputError, match="gamma: expected a"):
        SafetyFilter(c3bf.make_model("point2d"), gamma=gamma)


def test_bad_barrier_options_and_names():
    with pytest.raises(C3BFInputError, match="hocbf k1: expected a"):
        c3bf.make_barrier("hocbf", k1=-1)
    with pytest.raises(C3BFInputError, match="expected one of"):
        c3bf.make_barrier("cone")
    with pytest.raises(C3BFInputError, match="slack_penalty: expected a number > 0"):
        SafetyFilter(c3bf.make_model("point2d"), slack_penalty=0.0)


def test_u_min_above_u_max():
    model = c3bf.make_model("point2d")
    with pytest.raises(C3BFInputError, match=r"expected u_min <= u_max, got u_min=\[1.0, 0.0\]"):
        SafetyFilter(model, u_min=[1.0, 0.0], u_max=[0.5, 1.0])
    with pytest.raises(C3BFInputError, match="NaN"):
        SafetyFilter(model, u_min=[np.nan, 0.0])


# ------------------------------------------------------------------ unsupported obstacles
@pytest.mark.parametrize("barrier", ["c3bf", "c3bf-projection", "hocbf", "ho-sqrt", "ellipse"])
def test_2d_obstacles_to_3d_model(barrier):
    model = c3bf.make_model("quadrotor")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the ellipse barrier warns about its relative degree
        filt = SafetyFilter(model, barrier)
    for ob in (Obstacle([1, 0], axes=[0.2, 0.4]), Obstacle([1, 0], radius=0.2)):
        with pytest.raises(UnsupportedObstacleError, match="expected a 3D obstacle") as err:
            filt(np.zeros(12), np.full(4, model.hover_thrust), [ob])
        assert "sphere, ellipsoid or cylinder" in str(err.value) and ob.kind in str(err.value)


@pytest.mark.parametrize("barrier", ["c3bf", "hocbf", "ho-sqrt", "ellipse"])
def test_cylinder_to_2d_model(barrier):
    model = c3bf.make_model("unicycle")
    cyl = Obstacle([1, 0, 0], radius=0.2, axis=[0, 0, 1], height=1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        filt = SafetyFilter(model, barrier)
    with pytest.raises(UnsupportedObstacleError, match="3D cylinder, expected a 2D obstacle") as err:
        filt(np.zeros(5), [0, 0], [cyl])
    assert "circle or ellipse" in str(err.value)
    assert isinstance(err.value, ValueError)


def test_unbounded_cylinder_needs_projection():
    model = c3bf.make_model("quadrotor")
    cyl = Obstacle([1, 0, 0], radius=0.2, axis=[0, 0, 1])  # infinite height
    with pytest.raises(UnsupportedObstacleError, match="expected a finite height, or use barrier 'c3bf-projection'"):
        c3bf.make_barrier("c3bf").lie(model, np.zeros(12), cyl)
    lie = c3bf.make_barrier("c3bf-projection").lie(model, np.zeros(12), cyl)
    assert np.isfinite(lie.h)


# ------------------------------------------------------------------ bad situations: never raise, never NaN
@pytest.mark.parametrize("barrier", ["c3bf", "hocbf", "ho-sqrt"])
@pytest.mark.parametrize("offset", [0.0, 0.1, 0.3])
def test_obstacle_overlapping_vehicle(barrier, offset):
    model = c3bf.make_model("unicycle")
    filt = SafetyFilter(model, barrier)
    pv = model.position(np.zeros(5))
    for vel in ([0.0, 0.0], [0.3, -0.2]):
        ob = Obstacle(pv + [offset, 0.0], velocity=vel, radius=0.2)
        u, info = filt(np.array([0, 0, 0, 0.1, 0.2]), [0.5, 0.0], [ob])
        assert "inside" in info.flags[0]
        _all_finite(u, info)
        assert np.all(u >= model.u_min) and np.all(u <= model.u_max)


def test_inside_h_is_negative_when_moving():
    model = c3bf.make_model("point2d")
    lie = c3bf.make_barrier("c3bf").lie(model, [0, 0, 0.5, 0.0], Obstacle([0.1, 0.0], radius=0.3))
    assert "inside" in lie.flags and lie.h < 0


@pytest.mark.parametrize("model_name", ["unicycle", "point2d", "point3d", "quadrotor"])
def test_zero_relative_velocity(model_name):
    model = c3bf.make_model(model_name)
    x = np.zeros(model.n)
    d = model.dim
    ob = Obstacle(model.position(x) + np.r_[1.0, np.zeros(d - 1)], radius=0.2)
    filt = SafetyFilter(model, "c3bf")
    u_ref = np.full(model.m, model.hover_thrust) if model_name == "quadrotor" else np.r_[0.5, np.zeros(model.m - 1)]
    u, info = filt(x, u_ref, [ob])
    assert "low_speed" in info.flags[0]
    _all_finite(u, info)
    # an obstacle moving with the vehicle: also zero relative velocity
    x2 = x.copy()
    if model_name.startswith("point"):
        x2[d] = 0.4
        ob2 = Obstacle(ob.center, velocity=np.r_[0.4, np.zeros(d - 1)], radius=0.2)
        u, info = filt(x2, u_ref, [ob2])
        assert "low_speed" in info.flags[0]
        _all_finite(u, info)


def test_infeasible_qp_is_finite_and_reported():
    model = c3bf.make_model("point2d", a_max=0.1)
    filt = SafetyFilter(model, "c3bf")
    obstacles = [Obstacle([0.6, 0.0], velocity=[-2.0, 0.0], radius=0.3), Obstacle([0.6, 0.2], radius=0.3)]
    u, info = filt([0, 0, 1.5, 0], [0.0, 0.0], obstacles)
    assert info.status == "infeasible" and not info.ok
    _all_finite(u, info)
    assert np.all(np.abs(u) <= 0.1)
    assert np.any(info.slack > 0)


@pytest.mark.parametrize("model_name", ["unicycle", "quadrotor", "point2d", "point3d"])
def test_ellipse_on_acceleration_model_warns_and_reports_no_input(model_name):
    model = c3bf.make_model(model_name)
    with pytest.warns(UserWarning, match="relative degree 2"):
        filt = SafetyFilter(model, "ellipse")
    assert c3bf.make_barrier("ellipse").relative_degree(model) == 2
    d = model.dim
    x = np.zeros(model.n)
    ob = Obstacle(model.position(x) + np.r_[1.0, np.zeros(d - 1)], velocity=np.r_[-1.0, np.zeros(d - 1)],
                  axes=np.full(d, 0.3))
    u_ref = np.full(model.m, model.hover_thrust) if model_name == "quadrotor" else np.zeros(model.m)
    u, info = filt(x, u_ref, [ob])
    assert "no_input" in info.flags[0]
    np.testing.assert_array_equal(np.abs(info.Lg_h), 0.0)
    _all_finite(u, info)
    # approaching fast: L_f h + gamma h < 0 and nothing can be done -> not reported as certified
    near = Obstacle(model.position(x) + np.r_[0.5, np.zeros(d - 1)], velocity=np.r_[-3.0, np.zeros(d - 1)],
                    axes=np.full(d, 0.3))
    u, info = filt(x, u_ref, [near])
    assert info.Lf_h[0] + info.h[0] < 0
    assert info.status == "infeasible"
    _all_finite(u, info)


def test_ellipse_on_bicycle_has_input():
    model = c3bf.make_model("bicycle")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no relative-degree warning here
        filt = SafetyFilter(model, "ellipse")
    u, info = filt([0, 0, 0.3, 1.0], [0.0, 0.0], [Obstacle([1.0, 0.5], axes=[0.3, 0.2])])
    assert "no_input" not in info.flags[0]
    assert info.Lg_h[0, 0] == 0.0 and info.Lg_h[0, 1] != 0.0  # beta enters, acceleration does not


def test_many_random_situations_never_nan():
    rng = np.random.default_rng(0)
    for model_name in ("unicycle", "bicycle", "quadrotor", "point2d", "point3d"):
        model = c3bf.make_model(model_name)
        d = model.dim
        for barrier in ("c3bf", "hocbf", "ho-sqrt"):
            filt = SafetyFilter(model, barrier)
            for _ in range(20):
                x = rng.normal(size=model.n) * 0.5
                obs = [Obstacle(model.position(x) + rng.normal(size=d) * 0.4, velocity=rng.normal(size=d),
                                radius=rng.uniform(0.05, 0.5)) for _ in range(int(rng.integers(1, 4)))]
                u_ref = rng.uniform(model.u_min, model.u_max)
                u, info = filt(x, u_ref, obs)
                _all_finite(u, info)
                assert np.all(u >= model.u_min - 1e-12) and np.all(u <= model.u_max + 1e-12)
                assert info.status in ("optimal", "infeasible")
