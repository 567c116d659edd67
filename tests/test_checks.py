"""The shared number validators of c3bf._checks and the callers migrated to them.

One behaviour: bools and strings are not numbers; messages name what was
expected, what arrived and (when given) the key path.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from c3bf import _checks as checks
from c3bf.errors import C3BFInputError


@pytest.mark.parametrize("value", [1, 2.5, -3.0, np.float32(1.5), np.int64(4), np.asarray(0.5)])
def test_number_accepts_python_and_numpy_reals(value):
    assert checks.number(value, "x") == float(value)
    assert isinstance(checks.number(value, "x"), float)


@pytest.mark.parametrize("value", [True, False, np.True_, "2.5", b"1", None, [1.0], np.array([1.0]), math.nan,
                                   math.inf, -math.inf, 1 + 2j])
def test_number_rejects_bools_strings_containers_and_non_finite(value):
    with pytest.raises(C3BFInputError, match=r"^gain: expected a finite number, got "):
        checks.number(value, "gain")


def test_sign_checks_and_messages():
    assert checks.positive(0.1, "r") == 0.1
    assert checks.non_negative(0, "m") == 0.0
    with pytest.raises(C3BFInputError, match=r"^r: expected a finite number > 0 \(m\), got 0$"):
        checks.positive(0, "r", unit="m")
    with pytest.raises(C3BFInputError, match=r"^m: expected a finite number >= 0, got -1e-09$"):
        checks.non_negative(-1e-9, "m")
    with pytest.raises(C3BFInputError, match=r"^f.toml: filter.gamma: expected a finite number > 0, got True$"):
        checks.positive(True, "f.toml", path="filter.gamma")
    assert checks.positive(math.inf, "h", allow_inf=True) == math.inf
    for bad in (math.nan, -math.inf, "inf", 0.0):
        with pytest.raises(C3BFInputError, match="h: expected a number > 0"):
            checks.positive(bad, "h", allow_inf=True)
    assert checks.non_negative_length(0.2, "w") == 0.2
    with pytest.raises(C3BFInputError, match=r"\(m\)"):
        checks.non_negative_length(-0.2, "w")


def test_integer_at_least():
    assert checks.integer_at_least(3, 1, "n") == 3
    assert checks.integer_at_least(np.int32(0), 0, "n") == 0
    assert checks.integer_at_least(4.0, 1, "n") == 4
    assert checks.integer_at_least(2**70, 1, "n") == 2**70  # exact, not through float
    for bad in (0, 2.5, True, "3", math.inf, math.nan, None):
        with pytest.raises(C3BFInputError, match=r"^n: expected an integer >= 1, got "):
            checks.integer_at_least(bad, 1, "n")


def test_finite_vector():
    np.testing.assert_array_equal(checks.finite_vector([1, 2.5], "v", 2), [1.0, 2.5])
    np.testing.assert_array_equal(checks.finite_vector(np.arange(3), "v"), [0.0, 1.0, 2.0])
    np.testing.assert_array_equal(checks.finite_vector(2.0, "v", 1), [2.0])
    np.testing.assert_array_equal(checks.finite_vector([-np.inf, 1.0], "u_min", allow_inf=True), [-np.inf, 1.0])
    cases = [
        (([1.0, 2.0], "v", 3), r"^v: expected 3 numbers, got 2$"),
        (([1.0, True], "v"), r"^v\[1\]: expected a number, got True$"),
        (([1.0, "x"], "f.toml"), r"^f.toml\[1\]: expected a number, got 'x'$"),
        (([1.0, np.nan], "v"), r"^v\[1\]: expected a finite number, got nan$"),
        (([[1.0, 2.0]], "v"), r"^v: expected a vector of finite numbers \(a flat list\)"),
        ((np.ones((2, 2)), "v"), r"^v: expected a vector of finite numbers \(a flat list, not shape \(2, 2\)\)"),
        (("ab", "v"), r"^v: expected a vector of finite numbers, got 'ab'$"),
        ((np.array([True, False]), "v"), r"^v: expected a vector"),
        (([np.nan], "u_max"), r"u_max\[0\]: expected a number \(not NaN\)"),
    ]
    for (args, match) in cases:
        kw = {"allow_inf": True} if args[1] == "u_max" else {}
        with pytest.raises(C3BFInputError, match=match):
            checks.finite_vector(*args, **kw)
    with pytest.raises(C3BFInputError, match=r"^f.toml: robot.state\[2\]: expected a finite number, got inf$"):
        checks.finite_vector([0.0, 1.0, math.inf], "f.toml", 3, path="robot.state")


def test_boolean():
    assert checks.boolean(True, "b") is True and checks.boolean(np.False_, "b") is False
    for bad in (1, 0, "true", None):
        with pytest.raises(C3BFInputError, match=r"^b: expected true or false, got "):
            checks.boolean(bad, "b")


def test_migrated_callers_share_the_behaviour():
    from c3bf.geometry import Obstacle
    from c3bf.study.generators import generate_sample, generate_samples
    from c3bf.study.stats import wilson_interval

    with pytest.raises(C3BFInputError, match="Obstacle radius: expected a finite number > 0 .m., got True"):
        Obstacle([0.0, 0.0], radius=True)
    with pytest.raises(C3BFInputError, match="wilson_interval k: expected an integer >= 0, got True"):
        wilson_interval(True, 3)
    for kw, match in [
        ({"seed": -1}, "generate_sample seed: expected an integer >= 0"),
        ({"index": 1.5}, "generate_sample index: expected an integer >= 0"),
        ({"n_obstacles": (1.5, 3)}, r"n_obstacles\[0\]: expected an integer >= 0"),
        ({"n_obstacles": (1, 2, 3)}, "n_obstacles: expected 2 numbers, got 3"),
        ({"speed_ratio": (0.0, "fast")}, r"speed_ratio\[1\]: expected a number"),
        ({"margin": -0.1}, "generate_sample margin: expected a finite number >= 0"),
    ]:
        args = {"model": "unicycle", "seed": 0, "index": 0, **kw}
        with pytest.raises(C3BFInputError, match=match):
            generate_sample(**args)
    with pytest.raises(C3BFInputError, match="generate_samples indices"):
        generate_samples("unicycle", 0, True)
    assert len(generate_samples("unicycle", 0, np.int64(2))) == 2
