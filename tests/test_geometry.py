"""Obstacles: kinds, enclosing radius, clearance exactness, motion and errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from c3bf import Obstacle
from c3bf.errors import C3BFInputError
from c3bf.geometry import point_ellipsoid_distance


def test_kinds_and_dims():
    assert Obstacle([0, 0], radius=1).kind == "circle"
    assert Obstacle([0, 0], axes=[1, 2]).kind == "ellipse"
    assert Obstacle([0, 0, 0], radius=1).kind == "sphere"
    assert Obstacle([0, 0, 0], axes=[1, 2, 3]).kind == "ellipsoid"
    cyl = Obstacle([0, 0, 0], radius=0.5, axis=[0, 0, 2], height=3)
    assert cyl.kind == "cylinder" and cyl.dim == 3
    np.testing.assert_allclose(cyl.axis, [0, 0, 1])
    assert Obstacle([0, 0], radius=1).is_static
    assert not Obstacle([0, 0], velocity=[0.1, 0], radius=1).is_static
    assert "ellipse" in repr(Obstacle([0, 0], axes=[1, 2]))


def test_enclosing_radius():
    e = Obstacle([0, 0], axes=[0.3, 0.7])
    assert e.enclosing_radius() == pytest.approx(0.7)
    assert e.enclosing_radius(0.1, 0.05) == pytest.approx(0.85)
    s = Obstacle([0, 0, 0], axes=[0.2, 0.9, 0.4])
    assert s.enclosing_radius(0.07) == pytest.approx(0.97)
    c = Obstacle([0, 0, 0], radius=0.3, axis=[1, 0, 0], height=2.0)
    assert c.enclosing_radius(0.1, projected=True) == pytest.approx(0.4)
    assert c.enclosing_radius(0.1) == pytest.approx(math.hypot(0.3, 1.0) + 0.1)
    inf_cyl = Obstacle([0, 0, 0], radius=0.3, axis=[1, 0, 0])
    assert math.isinf(inf_cyl.enclosing_radius()) and inf_cyl.enclosing_radius(projected=True) == 0.3
    with pytest.raises(C3BFInputError, match=r"robot_radius: expected a finite number >= 0 \(m\), got -0.1"):
        e.enclosing_radius(-0.1)
    with pytest.raises(C3BFInputError, match="margin: expected a finite number >= 0"):
        e.enclosing_radius(0.1, float("nan"))


def test_clearance_circle_sphere_exact():
    c = Obstacle([1.0, 2.0], radius=0.5)
    assert c.clearance([4.0, 6.0]) == pytest.approx(4.5, abs=1e-15)
    assert c.clearance([4.0, 6.0], robot_radius=0.2) == pytest.approx(4.3, abs=1e-15)
    assert c.clearance([1.0, 2.25]) == pytest.approx(-0.25, abs=1e-15)
    s = Obstacle([0, 0, 1], radius=1.0)
    assert s.clearance([2, 3, 7]) == pytest.approx(7.0 - 1.0, abs=1e-14)


def test_clearance_cylinder_exact():
    c = Obstacle([0, 0, 0], radius=1.0, axis=[0, 0, 1], height=4.0)
    assert c.clearance([3, 0, 0]) == pytest.approx(2.0)  # radial
    assert c.clearance([0, 0, 5]) == pytest.approx(3.0)  # above the cap
    assert c.clearance([4, 0, 6]) == pytest.approx(math.hypot(3.0, 4.0))  # nearest the rim
    assert c.clearance([0.5, 0, 0]) == pytest.approx(-0.5)  # inside, nearest the side
    assert c.clearance([0, 0, 1.9]) == pytest.approx(-0.1)  # inside, nearest the cap
    tilted = Obstacle([1, 1, 1], radius=0.5, axis=[1, 1, 0])
    q = np.array([1, 1, 1]) + 3 * np.array([1, -1, 0]) / math.sqrt(2) + 10 * np.array([1, 1, 0])
    assert tilted.clearance(q) == pytest.approx(2.5)  # unbounded along its axis


@pytest.mark.parametrize("axes", [[0.5, 1.5], [1.0, 0.2], [0.3, 0.8, 1.2], [1.0, 1.0, 0.4]])
def test_clearance_ellipse_against_dense_sampling(axes):
    axes = np.asarray(axes, float)
    d = axes.size
    rng = np.random.default_rng(0)
    if d == 2:
        t = np.linspace(0, 2 * np.pi, 200_001)
        boundary = np.c_[axes[0] * np.cos(t), axes[1] * np.sin(t)]
        spacing = 2 * np.pi * axes.max() / 200_000
    else:
        u, w = np.meshgrid(np.linspace(0, np.pi, 801), np.linspace(0, 2 * np.pi, 1601), indexing="ij")
        boundary = np.c_[
            (axes[0] * np.sin(u) * np.cos(w)).ravel(),
            (axes[1] * np.sin(u) * np.sin(w)).ravel(),
            (axes[2] * np.cos(u)).ravel(),
        ]
        spacing = np.pi * axes.max() / 800
    center = rng.normal(size=d)
    ob = Obstacle(center, axes=axes)
    for _ in range(15):
        direction = rng.normal(size=d)
        direction /= np.linalg.norm(direction)
        q = center + direction * rng.uniform(1.05, 3.0) * axes.max()
        brute = np.min(np.linalg.norm(boundary - (q - center), axis=1))
        exact = ob.clearance(q)
        assert exact <= brute + 1e-12  # the sampled points are on the surface
        assert brute - exact <= spacing**2 + 1e-9 * (d == 2) + (spacing if d == 3 else 0)
        if d == 2:
            assert abs(exact - brute) < 1e-8
    # inside: negative, and no deeper than the true penetration (min over the boundary)
    for _ in range(5):
        q = center + rng.uniform(-0.5, 0.5, d) * axes
        inside = ob.clearance(q)
        assert inside < 0
        assert -inside <= np.min(np.linalg.norm(boundary - (q - center), axis=1)) + 1e-12


def test_point_ellipsoid_distance_reduces_to_circle():
    assert point_ellipsoid_distance(np.array([3.0, 4.0]), np.array([1.0, 1.0])) == pytest.approx(4.0, abs=1e-12)


def test_at_moves_with_constant_velocity_and_keeps_shape():
    ob = Obstacle([1, 2, 3], velocity=[0.5, -1, 0], radius=0.3, axis=[0, 1, 0], height=2)
    later = ob.at(2.0)
    np.testing.assert_allclose(later.center, [2, 0, 3])
    np.testing.assert_allclose(ob.center, [1, 2, 3])  # original untouched
    assert later.kind == "cylinder" and later.height == 2 and np.allclose(later.axis, [0, 1, 0])
    np.testing.assert_allclose(ob.at(-1.0).center, [0.5, 3, 3])
    moved = ob.moved_to([0, 0, 0], [1, 1, 1])
    np.testing.assert_allclose(moved.velocity, [1, 1, 1])
    with pytest.raises(C3BFInputError, match="expected 3 numbers, got 2"):
        ob.moved_to([0, 0])


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"center": [0, 0]}, "expected radius"),
        ({"center": [0, 0], "radius": -1}, "expected a finite number > 0"),
        ({"center": [0, 0], "radius": 0}, "> 0"),
        ({"center": [0, 0], "radius": 1, "axes": [1, 1]}, "not both"),
        ({"center": [0, 0, 0, 0], "radius": 1}, "expected 2 .*or 3"),
        ({"center": [np.nan, 0], "radius": 1}, r"center\[0\]: expected a finite number, got nan"),
        ({"center": [0, 0], "velocity": [0, 0, 0], "radius": 1}, "velocity: expected 2 numbers, got 3"),
        ({"center": [0, 0], "velocity": [np.inf, 0], "radius": 1}, "finite"),
        ({"center": [0, 0], "axes": [1, -1]}, "> 0"),
        ({"center": [0, 0], "axes": [1, 1, 1]}, "axes: expected 2 numbers, got 3"),
        ({"center": [0, 0], "radius": 1, "axis": [0, 0, 1]}, "3D center"),
        ({"center": [0, 0, 0], "radius": 1, "axis": [0, 0, 0]}, "non-zero"),
        ({"center": [0, 0, 0], "radius": 1, "axis": [0, 0, 1], "height": -2}, "height"),
        ({"center": [0, 0, 0], "axes": [1, 1, 1], "axis": [0, 0, 1]}, "radius, axis and height"),
        ({"center": "abc", "radius": 1}, "center: expected a vector of finite numbers, got 'abc'"),
        # bools and strings are not numbers
        ({"center": [0, True], "radius": 1}, r"center\[1\]: expected a number, got True"),
        ({"center": [0, 0], "radius": True}, "radius: expected a finite number > 0 .m., got True"),
        ({"center": [0, 0], "radius": "1"}, "radius: expected a finite number > 0 .m., got '1'"),
        ({"center": [0, 0, 0], "radius": 1, "axis": [0, 0, 1], "height": "inf"}, "height: expected a number > 0"),
        ({"center": [0, 0, 0], "radius": 1, "axis": [0, 0, 1], "height": np.nan}, "height: expected a number > 0"),
    ],
)
def test_errors_name_what_was_expected(kwargs, match):
    with pytest.raises(C3BFInputError, match=match):
        Obstacle(**kwargs)


def test_clearance_dimension_error():
    with pytest.raises(C3BFInputError, match="expected a 2D point"):
        Obstacle([0, 0], radius=1).clearance([0, 0, 0])


# ------------------------------------------------------------------------------------------------------
# Obstacles are values: immutable arrays, assignment stores a copy, the packed buffer behind the arrays
# (which the compiled filter copies as the obstacle's row) always equals the attributes.


def _kinds():
    return [
        Obstacle([1.0, -2.0], velocity=[0.3, 0.1], radius=0.4),
        Obstacle([0.5, 2.5], axes=[0.2, 0.7]),
        Obstacle([1.0, 2.0, 3.0], velocity=[0.0, -0.2, 0.1], radius=0.3),
        Obstacle([-1.0, 0.0, 0.5], velocity=[0.1, 0.1, 0.0], axes=[0.3, 0.4, 0.5]),
        Obstacle([0.0, 1.0, 0.0], velocity=[0.2, 0.0, 0.0], radius=0.25, axis=[1.0, 1.0, 0.0], height=3.0),
    ]


def _fresh_rows(ob):
    """The compiled filter's rows of ``ob`` from its attributes: (c, c_dot, r) and, in 3D, with the axis."""
    row = ob.center.tolist() + ob.velocity.tolist() + [ob.radius]
    prow = row + (ob.axis.tolist() if ob.axis is not None else [0.0] * ob.dim) if ob.dim == 3 else None
    return (None if ob.kind == "cylinder" else row), prow


def _assert_rows_fresh(ob, built=True):
    """The cached rows equal the attributes' (``built=False``: or are not built yet, None)."""
    row, prow = _fresh_rows(ob)
    got_row = None if ob._row is None else np.frombuffer(ob._row).tolist()
    got_prow = None if ob._prow is None else np.frombuffer(ob._prow).tolist()
    if not built:
        row = None if got_row is None else row
        prow = None if got_prow is None else prow
    assert got_row == row and got_prow == prow, (ob, got_row, got_prow)


@pytest.mark.parametrize("index", range(5))
def test_obstacle_arrays_are_immutable(index):
    ob = _kinds()[index]
    arrays = {"center": ob.center, "velocity": ob.velocity, "axes": ob.axes}
    if ob.axis is not None:
        arrays["axis"] = ob.axis
    for later in (ob, ob.at(0.7), ob.moved_to(ob.center + 1.0, ob.velocity * 2.0)):
        for name in arrays:
            arr = getattr(later, name)
            with pytest.raises(ValueError, match="read-only"):
                arr[0] = 5.0
            with pytest.raises(ValueError, match="read-only"):
                arr += 1.0
            with pytest.raises(ValueError):
                arr.setflags(write=True)  # on an immutable buffer: writes cannot be re-enabled
    _assert_rows_fresh(ob)


def test_assignment_stores_a_read_only_copy_and_refreshes_the_rows():
    ob = Obstacle([0.0, 0.0], velocity=[0.1, 0.0], radius=0.5)
    mine = np.array([3.0, 4.0])
    ob.center = mine
    assert ob.center is not mine and mine.flags.writeable  # the caller's array stays theirs
    mine[0] = 99.0  # ... and writing into it does not reach the obstacle
    assert ob.center.tolist() == [3.0, 4.0] and not ob.center.flags.writeable
    with pytest.raises(ValueError, match="read-only"):
        ob.center[0] = 1.0
    assert ob._row is None  # dropped by the assignment; the next filter call rebuilds it
    assert ob._kernel_row() == ob._row and np.frombuffer(ob._row).tolist() == [3.0, 4.0, 0.1, 0.0, 0.5]
    ob.radius = 0.25
    assert ob._row is None and np.frombuffer(ob._kernel_row()).tolist() == [3.0, 4.0, 0.1, 0.0, 0.25]
    ob.velocity = [1.0, 2.0]  # a list is stored as given (the filter's checks see it as before)
    assert ob.velocity == [1.0, 2.0] and ob._row is None
    ob.velocity = np.array([1.0, 2.0])
    later = ob.moved_to([1.0, 1.0], [0.0, 0.5])
    assert later.center.tolist() == [1.0, 1.0] and later.velocity.tolist() == [0.0, 0.5]
    _assert_rows_fresh(later, built=False)
    assert later._kernel_row() == later._row
    _assert_rows_fresh(later)
    _assert_rows_fresh(Obstacle([0.0, 0.0], radius=0.1).moved_to([1.0, 1.0], [0.0, 0.5]))
    del ob.name
    assert ob._row is None


def test_at_is_the_array_expression_bit_for_bit():
    rng = np.random.default_rng(11)
    for i in range(400):
        d = 2 + i % 2
        scale = 10.0 ** rng.uniform(-6, 6, size=3)
        c, v = rng.normal(size=d) * scale[0], rng.normal(size=d) * scale[1]
        if i % 5 == 4 and d == 3:
            ob = Obstacle(c, velocity=v, radius=0.2, axis=rng.normal(size=3), height=1.5)
        elif i % 3:
            ob = Obstacle(c, velocity=v, radius=0.3)
        else:
            ob = Obstacle(c, velocity=v, axes=rng.uniform(0.1, 1.0, size=d))
        t = float(rng.normal() * scale[2])
        later = ob.at(t)
        assert later.center.tobytes() == (ob.center + ob.velocity * t).tobytes()
        assert later.velocity is ob.velocity and later.axes is ob.axes and later.kind == ob.kind
        _assert_rows_fresh(later)
        _assert_rows_fresh(later.at(-t))
    # after an assignment the obstacle takes the array expression (its packed buffer was dropped)
    ob = Obstacle([1.0, 2.0], velocity=[0.5, 0.5], radius=0.3)
    ob.velocity = np.array([1.0, -1.0])
    later = ob.at(2.0)
    assert later.center.tolist() == [3.0, 0.0] and later._row is None and not later.center.flags.writeable


@pytest.mark.parametrize("index", range(5))
def test_pickle_and_copy_keep_the_value(index):
    import copy
    import pickle

    ob = _kinds()[index]
    for twin in (pickle.loads(pickle.dumps(ob)), copy.copy(ob), copy.deepcopy(ob)):
        assert type(twin) is Obstacle and repr(twin) == repr(ob)
        for name in ("center", "velocity", "axes", "axis"):
            a, b = getattr(ob, name), getattr(twin, name)
            assert (a is None and b is None) or (a.tolist() == b.tolist() and not b.flags.writeable)
        assert (twin.kind, twin.radius, twin.height, twin.name) == (ob.kind, ob.radius, ob.height, ob.name)
        assert twin._buf == ob._buf  # restored with its packed buffer (the filter's rows, at() in floats)
        _assert_rows_fresh(twin)
        # the packed rows are rebuilt on first use and equal the original's
        row = twin._kernel_row() if ob.kind != "cylinder" else None
        assert row == ob._row
        if ob.dim == 3:
            assert twin._kernel_row_axis([0.0] * 3) == ob._prow
        _assert_rows_fresh(twin.at(0.5), built=False)
        assert twin.at(0.5).center.tolist() == ob.at(0.5).center.tolist()


def test_the_quick_coordinate_path_matches_the_checked_one():
    """Lists/tuples/float64 arrays of finite floats or ints skip the array checks; the values (bit for
    bit) and every error are those of the checked path."""
    from c3bf.geometry import _coords, _vec

    good = ([1, 2], (0.5, -0.0), [1e300, 1e300], np.array([3.0, -4.0, 0.0]), [2 ** 53, -(2 ** 53), 1],
            [np.float64(1.5), 2.0], np.array([1, 2]), [0.1, 0.2, 0.3])
    for value in good:
        assert np.array(_coords(value, "center")).tobytes() == _vec(value, "center").tobytes()
        ob = Obstacle(value, velocity=value, radius=0.5)
        assert ob.center.tobytes() == _vec(value, "center").tobytes() == ob.velocity.tobytes()
    for value, match in (([1e308, 1e308], None), ([10 ** 20, 1.0], "finite numbers"), ([0, True], "expected a number"), ([np.nan, 0.0], "finite"),
                         ([0.0, np.inf], "finite"), ([1, 2, 3, 4], "2 .*or 3"), (["a", 1], "expected a number"),
                         ([[1, 2]], None), (np.array([np.nan, 1.0]), "finite")):
        try:
            expected = _vec(value, "center").tobytes()
        except C3BFInputError as exc:
            with pytest.raises(C3BFInputError, match=match) as got:
                _coords(value, "center")
            assert str(got.value) == str(exc)
        else:
            assert np.array(_coords(value, "center")).tobytes() == expected
    with pytest.raises(C3BFInputError, match="velocity: expected 2 numbers, got 3"):
        Obstacle([0.0, 0.0], velocity=[0.0, 0.0, 0.0], radius=1.0)
    with pytest.raises(C3BFInputError, match="expected 3 numbers, got 2"):
        Obstacle([0.0, 0.0, 0.0], radius=1.0).moved_to([0.0, 0.0])
    for radius in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(C3BFInputError, match="radius: expected a finite number > 0"):
            Obstacle([0.0, 0.0], radius=radius)
