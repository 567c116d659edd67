"""Vehicle models: shapes, parameters, helpers, the quadrotor's hover and mixer, point kinematics."""

from __future__ import annotations

import math

import numpy as np
import pytest

import c3bf
from c3bf.errors import C3BFInputError
from c3bf.models import Bicycle, BicycleExact, mixer_matrix, rotation_zyx, slip_to_steering, steering_to_slip

ALL = ("unicycle", "bicycle", "bicycle-exact", "quadrotor", "point2d", "point3d")
EXPECTED = {
    "unicycle": (5, 2, 2),
    "bicycle": (4, 2, 2),
    "bicycle-exact": (4, 2, 2),
    "quadrotor": (12, 4, 3),
    "point2d": (4, 2, 2),
    "point3d": (6, 3, 3),
}


@pytest.mark.parametrize("name", ALL)
def test_shapes_names_bounds(tools, name):
    model = c3bf.make_model(name)
    n, m, d = EXPECTED[name]
    assert (model.n, model.m, model.dim) == (n, m, d)
    assert len(model.state_names) == n and len(set(model.state_names)) == n
    assert len(model.input_names) == m and len(set(model.input_names)) == m
    assert model.u_min.shape == (m,) and model.u_max.shape == (m,)
    assert np.all(np.isfinite(model.u_min)) and np.all(np.isfinite(model.u_max))
    assert np.all(model.u_min < model.u_max)
    rng = np.random.default_rng(0)
    x = tools.random_state(name.replace("-exact", ""), model, rng)
    assert model.f(x).shape == (n,)
    assert model.g(x).shape == (n, m)
    pk = model.point(x)
    assert pk.position.shape == (d,) and pk.velocity.shape == (d,)
    assert pk.accel_drift.shape == (d,) and pk.accel_input.shape == (d, m)
    assert pk.vel_input is None or pk.vel_input.shape == (d, m)
    assert model.default_radius > 0


def test_available_models_and_unknown_name():
    assert set(ALL) <= set(c3bf.available_models())
    with pytest.raises(C3BFInputError, match="expected one of"):
        c3bf.make_model("tricycle")


@pytest.mark.parametrize(
    "name,bad",
    [
        ("unicycle", {"l": -0.1}),
        ("unicycle", {"a_max": 0.0}),
        ("unicycle", {"radius": float("nan")}),
        ("bicycle", {"l_r": 0.0}),
        ("bicycle", {"delta_max": 2.0}),
        ("quadrotor", {"mass": -1.0}),
        ("quadrotor", {"thrust_to_weight": 0.9}),
        ("quadrotor", {"inertia": (1e-5, 0.0, 1e-5)}),
        ("quadrotor", {"layout": "h"}),
        ("point2d", {"a_max": -1.0}),
        ("point3d", {"radius": -0.1}),
    ],
)
def test_parameter_validation(name, bad):
    with pytest.raises(C3BFInputError) as err:
        c3bf.make_model(name, **bad)
    msg = str(err.value)
    assert name.split("-")[0] in msg and ("expected" in msg or "must" in msg)


def test_unknown_parameter_is_named():
    # issue 10: a one-line C3BFInputError (a ValueError) naming the parameter and the known ones, not a TypeError
    with pytest.raises(C3BFInputError, match=r"unknown parameter\(s\) \['wheelbase'\].*expected some of .*'l_r'"):
        c3bf.make_model("bicycle", wheelbase=0.4)
    with pytest.raises(C3BFInputError, match=r"\['foo'\].*'omega_max'"):
        c3bf.make_model("unicycle", foo=1)


def test_steering_slip_round_trip():
    model = c3bf.make_model("bicycle")
    p = model.params
    delta = np.linspace(-p.delta_max, p.delta_max, 41)
    beta = model.steering_to_slip(delta)
    np.testing.assert_allclose(model.slip_to_steering(beta), delta, atol=1e-12)
    np.testing.assert_allclose(slip_to_steering(steering_to_slip(delta, 0.1, 0.3), 0.1, 0.3), delta, atol=1e-12)
    # eq. (3) at one value, and the bound is the slip at the steering limit
    assert math.isclose(float(steering_to_slip(0.3, 0.2, 0.2)), math.atan(0.5 * math.tan(0.3)))
    assert math.isclose(model.u_max[1], float(model.steering_to_slip(p.delta_max)))


def test_exact_bicycle_equals_small_slip_at_zero_beta_and_differs_at_large_beta():
    small, exact = Bicycle(), BicycleExact()
    assert isinstance(small.plant(), BicycleExact)
    rng = np.random.default_rng(2)
    for _ in range(10):
        x = np.array([*rng.uniform(-1, 1, 2), rng.uniform(-3, 3), rng.uniform(0.2, 2)])
        u0 = np.array([rng.uniform(-5, 5), 0.0])
        np.testing.assert_allclose(exact.dynamics(x, u0), small.dynamics(x, u0), atol=1e-14)
        u1 = np.array([u0[0], 0.4])
        diff = np.abs(exact.dynamics(x, u1) - small.dynamics(x, u1))
        assert diff.max() > 1e-3 * x[3]
        # the second-order terms: v(cos(th+b) - cos th + b sin th) ~ -v b^2/2 cos th
        th, v, b = x[2], x[3], 0.4
        np.testing.assert_allclose(
            exact.dynamics(x, u1)[0], v * math.cos(th + b), rtol=1e-14
        )
        np.testing.assert_allclose(exact.dynamics(x, u1)[2], v / exact.params.l_r * math.sin(b), rtol=1e-14)


@pytest.mark.parametrize("layout", ["x", "+"])
def test_quadrotor_hover(layout):
    model = c3bf.make_model("quadrotor", layout=layout)
    x = np.zeros(12)
    x[0:3] = (1.0, -2.0, 0.5)
    x[8] = 0.7  # any yaw is level
    u = np.full(4, model.hover_thrust)
    np.testing.assert_allclose(model.f(x) + model.g(x) @ u, 0.0, atol=1e-12)
    assert model.u_min[0] <= model.hover_thrust <= model.u_max[0]
    # tilted: no longer an equilibrium
    x[6] = 0.2
    assert np.abs(model.dynamics(x, u)[3:6]).max() > 0.1


@pytest.mark.parametrize("layout", ["x", "+"])
def test_quadrotor_angular_accel_input_is_the_body_rate_input_map(layout):
    model = c3bf.make_model("quadrotor", layout=layout, inertia=(1e-5, 2e-5, 4e-5))
    J = model.angular_accel_input
    np.testing.assert_allclose(J, model.mixer / np.array([1e-5, 2e-5, 4e-5])[:, None], rtol=1e-15)
    x = np.zeros(12)
    x[9:12] = (0.3, -0.2, 0.5)
    u = np.array([0.05, 0.07, 0.06, 0.08])
    # omega_dot = d_0 + J u: the input part of the model's own dynamics
    np.testing.assert_allclose(model.dynamics(x, u)[9:12] - model.f(x)[9:12], J @ u, rtol=1e-12)
    with pytest.raises(ValueError):  # read-only: the model's own matrix cannot be changed through it
        J[0, 0] = 1.0
    with pytest.raises(AttributeError):
        model.angular_accel_input = J


def test_mixer_plus_rows_match_paper():
    L, ct = 0.05, 0.01
    M = mixer_matrix("+", L, ct)
    np.testing.assert_array_equal(M[0], L * np.array([1, 0, -1, 0]))
    np.testing.assert_array_equal(M[1], L * np.array([0, 1, 0, -1]))
    np.testing.assert_array_equal(M[2], ct * np.array([1, -1, 1, -1]))
    assert np.linalg.matrix_rank(np.vstack([np.ones(4), M])) == 4


def test_mixer_x_layout_signs_follow_rotor_positions():
    """Torque of rotor i at body position r_i with thrust along +z: tau = r_i x (0, 0, f)."""
    L, ct = 0.0397, 0.025
    M = mixer_matrix("x", L, ct)
    a = L / math.sqrt(2)
    # Crazyflie: M1 front-right, M2 back-right, M3 back-left, M4 front-left (x forward, y left)
    positions = np.array([[a, -a, 0], [-a, -a, 0], [-a, a, 0], [a, a, 0]])
    # yaw reaction: diagonal rotors spin the same way, so signs alternate; the library's documented
    # convention puts M1/M3 negative (counter-clockwise propellers react clockwise on the body)
    spin = np.array([-1, 1, -1, 1])
    for i in range(4):
        tau = np.cross(positions[i], [0.0, 0.0, 1.0])
        np.testing.assert_allclose(M[0:2, i], tau[0:2], atol=1e-15)
        assert np.sign(M[2, i]) == spin[i]
        assert abs(M[2, i]) == pytest.approx(ct)
    # diagonally opposite rotors cancel roll and pitch; pairs sum to zero yaw
    np.testing.assert_allclose(M @ np.ones(4), 0.0, atol=1e-15)
    assert np.linalg.matrix_rank(np.vstack([np.ones(4), M])) == 4


def test_mixer_plus_signs_follow_rotor_positions():
    L = 0.05
    M = mixer_matrix("+", L, 0.01)
    positions = np.array([[0, L, 0], [-L, 0, 0], [0, -L, 0], [L, 0, 0]])  # rotor 1 on +y, 2 on -x, ...
    for i in range(4):
        tau = np.cross(positions[i], [0.0, 0.0, 1.0])
        np.testing.assert_allclose(M[0:2, i], tau[0:2], atol=1e-15)


def test_rotation_is_zyx_and_orthonormal():
    rng = np.random.default_rng(4)
    for _ in range(5):
        phi, th, psi = rng.uniform(-1, 1, 3)

        def rx(a):
            return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])

        def ry(a):
            return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])

        def rz(a):
            return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])

        R = rotation_zyx(phi, th, psi)
        np.testing.assert_allclose(R, rz(psi) @ ry(th) @ rx(phi), atol=1e-15)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)


def test_quadrotor_euler_rates_are_body_rates(tools):
    """``R^T dR/dt = [omega]_x`` along f: the Euler-rate map inverts the body-rate definition."""
    model = c3bf.make_model("quadrotor")
    rng = np.random.default_rng(5)
    for _ in range(5):
        x = tools.random_state("quadrotor", model, rng)
        dt = 1e-6
        eta_dot = model.f(x)[6:9]
        Rp = rotation_zyx(*(x[6:9] + dt * eta_dot))
        Rm = rotation_zyx(*(x[6:9] - dt * eta_dot))
        Rdot = (Rp - Rm) / (2 * dt)
        W = model.rotation(x).T @ Rdot
        w = x[9:12]
        np.testing.assert_allclose(W, [[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]], atol=1e-7)


@pytest.mark.parametrize("name", ["unicycle", "bicycle", "quadrotor", "point2d", "point3d"])
def test_point_kinematics_against_finite_differences(tools, name):
    """``dp_v/dt = v_v + B_p u`` and ``dv_v/dt = a_0 + B_v u`` along the model trajectory."""
    model = c3bf.make_model(name)
    rng = np.random.default_rng(6)
    dt = 1e-5
    for _ in range(8):
        x = tools.random_state(name, model, rng)
        u = rng.uniform(model.u_min, model.u_max)
        xp, xm = tools.rk4(model, x, u, dt), tools.rk4(model, x, u, -dt)
        pk = model.point(x)
        dp = (model.point(xp).position - model.point(xm).position) / (2 * dt)
        dv = (model.point(xp).velocity - model.point(xm).velocity) / (2 * dt)
        Bp = np.zeros((model.dim, model.m)) if pk.vel_input is None else pk.vel_input
        np.testing.assert_allclose(dp, pk.velocity + Bp @ u, rtol=1e-7, atol=1e-7)
        expect = pk.accel_drift + pk.accel_input @ u
        np.testing.assert_allclose(dv, expect, rtol=1e-6, atol=1e-6 * (1 + np.abs(expect).max()))
        assert (pk.vel_input is not None) == model.input_in_velocity


def test_bicycle_heading_velocity_is_not_com_velocity():
    """The paper's v_rel uses the heading velocity; with beta != 0 the CoM moves differently."""
    model = c3bf.make_model("bicycle")
    x = np.array([0.0, 0.0, 0.3, 1.5])
    u = np.array([0.0, 0.2])
    pk = model.point(x)
    np.testing.assert_allclose(pk.velocity, 1.5 * np.array([math.cos(0.3), math.sin(0.3)]))
    assert np.linalg.norm(model.dynamics(x, u)[0:2] - pk.velocity) > 0.2


def test_unicycle_offset_point():
    model = c3bf.make_model("unicycle", l=0.1)
    x = np.array([1.0, 2.0, math.pi / 2, 0.3, 1.0])
    pk = model.point(x)
    np.testing.assert_allclose(pk.position, [1.0, 2.1], atol=1e-15)
    np.testing.assert_allclose(pk.velocity, [-0.1, 0.3], atol=1e-15)


def test_check_state_and_input_messages():
    model = c3bf.make_model("unicycle")
    with pytest.raises(C3BFInputError, match=r"expected shape \(5,\)"):
        model.check_state([0, 0, 0])
    with pytest.raises(C3BFInputError, match="finite"):
        model.check_input([np.nan, 0])


def _rows_of(tools, name, model, shape, rng):
    base = name.replace("-exact", "")
    X = np.array([tools.random_state(base, model, rng) for _ in range(int(np.prod(shape)))]).reshape(shape + (model.n,))
    U = rng.uniform(model.u_min, model.u_max, size=shape + (model.m,))
    return X, U


# A batch is computed with numpy's trigonometric functions, a single state with math's; they can differ in
# the last bit (np.tan vs math.tan here), hence the tight tolerance instead of equality.
_TIGHT = dict(rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("name", ALL)
def test_batched_model_equals_row_by_row(tools, name):
    """point / f / g / dynamics / plant dynamics over a (4, 3, n) batch equal the single-state values."""
    model = c3bf.make_model(name)
    plant = model.plant()
    rng = np.random.default_rng(11)
    X, U = _rows_of(tools, name, model, (4, 3), rng)
    n, m, d = model.n, model.m, model.dim
    F, G, XD, PD = model.f(X), model.g(X), model.dynamics(X, U), plant.dynamics(X, U)
    pk = model.point(X)
    assert F.shape == (4, 3, n) and G.shape == (4, 3, n, m) and XD.shape == PD.shape == (4, 3, n)
    assert pk.position.shape == pk.velocity.shape == pk.accel_drift.shape == (4, 3, d)
    assert pk.accel_input.shape == (4, 3, d, m)
    assert (pk.vel_input is None) == (not model.input_in_velocity)
    for i in range(4):
        for j in range(3):
            x, u = X[i, j], U[i, j]
            np.testing.assert_allclose(F[i, j], model.f(x), **_TIGHT)
            np.testing.assert_allclose(G[i, j], model.g(x), **_TIGHT)
            np.testing.assert_allclose(XD[i, j], model.dynamics(x, u), **_TIGHT)
            np.testing.assert_allclose(PD[i, j], plant.dynamics(x, u), **_TIGHT)
            one = model.point(x)
            for field in ("position", "velocity", "accel_drift", "accel_input", "vel_input"):
                got, want = getattr(pk, field), getattr(one, field)
                if want is None:
                    assert got is None
                else:
                    np.testing.assert_allclose(got[i, j], want, **_TIGHT, err_msg=field)
    # an input shared by the whole batch broadcasts like a per-row input
    np.testing.assert_allclose(plant.dynamics(X, U[0, 0]), plant.dynamics(X, np.broadcast_to(U[0, 0], U.shape)),
                               **_TIGHT)
    # an empty batch keeps its shape
    assert model.point(X[:0]).position.shape == (0, 3, d) and model.f(X[:0]).shape == (0, 3, n)


@pytest.mark.parametrize("name", ALL)
def test_point_unpacks_in_field_order(name):
    model = c3bf.make_model(name)
    x = np.zeros(model.n)
    pk = model.point(x)
    p, v, a0, Bv, Bp = pk
    assert p is pk.position and v is pk.velocity and a0 is pk.accel_drift
    assert Bv is pk.accel_input and Bp is pk.vel_input


@pytest.mark.parametrize("name", ALL)
def test_batched_model_rejects_wrong_last_axis(name):
    model = c3bf.make_model(name)
    with pytest.raises(C3BFInputError, match=rf"expected shape \({model.n},\) or \(\.\.\., {model.n}\)"):
        model.point(np.zeros((3, model.n + 1)))
    with pytest.raises(C3BFInputError, match="expected shape"):
        model.f(np.zeros((2, 3, model.n - 1)))
    with pytest.raises(C3BFInputError, match="expected shape"):
        model.g(1.0)
    with pytest.raises(C3BFInputError, match="numeric"):
        model.point([["a"] * model.n])


def test_rotation_zyx_over_batch_axes():
    rng = np.random.default_rng(12)
    ang = rng.uniform(-1, 1, (5, 2, 3))
    R = rotation_zyx(ang[..., 0], ang[..., 1], ang[..., 2])
    assert R.shape == (5, 2, 3, 3)
    for i in range(5):
        for j in range(2):
            np.testing.assert_allclose(R[i, j], rotation_zyx(*ang[i, j].tolist()), **_TIGHT)
    # a scalar angle broadcasts against arrays
    np.testing.assert_allclose(rotation_zyx(0.3, ang[:, 0, 1], 0.0)[2], rotation_zyx(0.3, float(ang[2, 0, 1]), 0.0),
                               **_TIGHT)


def test_check_states_accepts_batches_and_rejects_non_finite():
    model = c3bf.make_model("unicycle")
    assert model.check_states(np.zeros((2, 3, 5))).shape == (2, 3, 5)
    with pytest.raises(C3BFInputError, match="finite"):
        model.check_states(np.full((2, 5), np.nan))
    with pytest.raises(C3BFInputError, match="expected shape"):
        model.check_states(np.zeros((2, 4)))


@pytest.mark.parametrize("name", ["unicycle", "bicycle", "quadrotor", "point2d", "point3d"])
def test_dynamics_is_f_plus_g_u(tools, name):
    """Models that write x_dot out (for speed) still give exactly f(x) + g(x) u, single and batched."""
    model = c3bf.make_model(name)
    rng = np.random.default_rng(13)
    X, U = _rows_of(tools, name, model, (4, 3), rng)
    want = model.f(X) + np.einsum("...ij,...j->...i", model.g(X), U)
    np.testing.assert_allclose(model.dynamics(X, U), want, rtol=1e-15, atol=1e-15)
    for x, u in zip(X.reshape(-1, model.n), U.reshape(-1, model.m)):
        np.testing.assert_allclose(model.dynamics(x, u), model.f(x) + model.g(x) @ u, rtol=1e-15, atol=1e-15)
    with pytest.raises(C3BFInputError, match="expected shape"):
        model.dynamics(X, U[..., :-1])


@pytest.mark.parametrize("name", ["unicycle", "bicycle-steer", "point2d", "point3d"])
def test_input_matrix_of_the_integrator_models(name):
    """Their inputs are the rates of the last m states: ``g = [0; I_m]``, for one state and for a batch."""
    model = c3bf.make_model(name)
    X = np.random.default_rng(2).normal(size=(3, model.n)) * 0.3
    want = np.vstack([np.zeros((model.n - model.m, model.m)), np.eye(model.m)])
    np.testing.assert_array_equal(model.g(X[0]), want)
    np.testing.assert_array_equal(model.g(X), np.broadcast_to(want, (3, model.n, model.m)))
    with pytest.raises(C3BFInputError, match=f"{model.name} state x: expected shape"):
        model.g(X[:, :-1])


@pytest.mark.parametrize("name", ["unicycle", "bicycle", "bicycle-exact", "bicycle-steer", "point2d", "quadrotor"])
def test_speed_is_the_speed_the_limits_bound(name):
    """``speed`` is ``|v|`` (state 3) for the unicycle and the bicycles -- not ``|v_v|``, which for the
    unicycle's body centre also carries ``l omega`` --, the velocity's norm for a point mass, and the
    centre of mass's ``|p_dot|`` for the quadrotor (not its reference point's)."""
    model = c3bf.make_model(name)
    X = np.random.default_rng(9).normal(size=(5, model.n)) * 0.4
    if name == "quadrotor":
        want = np.linalg.norm(X[:, 3:6], axis=1)
    elif name.startswith("point"):
        want = np.linalg.norm(X[:, 2:], axis=1)
    else:
        want = np.abs(X[:, 3])
    np.testing.assert_allclose(model.speed(X), want, rtol=1e-15, atol=0)
    one = model.speed(X[0])
    assert isinstance(one, float) and one == pytest.approx(want[0], rel=1e-15)
