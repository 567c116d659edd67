"""Small shared helpers: validated numbers and name registries.

One set of input validators with one behaviour, used wherever user input
enters the library:

* :func:`number` (finite real), :func:`positive` (> 0), :func:`non_negative` (>= 0),
  :func:`integer_at_least` (an integer >= k), :func:`finite_vector` (a flat array of
  ``n`` finite numbers), :func:`real_array` (an array of real numbers of any shape),
  :func:`boolean`;
* ``bool`` and strings are **not** numbers (``True`` is not 1, ``"2.5"`` is not 2.5);
  Python and NumPy reals (and 0-d real arrays) are;
* every failure raises :class:`~c3bf.errors.C3BFInputError` (a ``ValueError``) whose
  message is ``"{what}: expected ..., got ..."`` or, when the caller gives the key
  path of the value, ``"{what}: {path}: expected ..., got ..."`` (e.g.
  ``"my.toml: obstacles[1].radius: expected a finite number > 0, got -0.2"``).

:class:`Registry` raises the same kind of message for unknown names.

Documented limits (``docs/reliability.md``), each refused with one line that
names the number and the way to go beyond it:

* :data:`MAX_SCENARIO_BYTES`: size of a scenario file;
* :data:`MAX_STEPS`: integration steps ``duration / dt`` of one simulation
  (:func:`step_count`; ``allow_long=True``, command line ``--allow-long``);
* :data:`MAX_OBSTACLES`: obstacles in one scenario or one filter call
  (:func:`count_at_most`).
"""

from __future__ import annotations

import math
import numbers
from typing import Any, Callable, Generic, TypeVar

import numpy as np

from c3bf.errors import C3BFInputError

T = TypeVar("T")

__all__ = [
    "number",
    "finite_number",
    "positive",
    "non_negative",
    "non_negative_length",
    "integer_at_least",
    "finite_vector",
    "point_coordinates",
    "real_array",
    "boolean",
    "obstacle_tuple",
    "fail",
    "MAX_SCENARIO_BYTES",
    "MAX_STEPS",
    "MAX_OBSTACLES",
    "step_count",
    "count_at_most",
    "Registry",
]


def fail(what: str, expected: str, got: Any, path: str | None = None, show: bool = True) -> C3BFInputError:
    """The error ``"{what}[: {path}]: expected {expected}, got {got!r}"`` (returned, not raised).

    ``show=False`` leaves out ``", got ..."`` (when ``expected`` already says what arrived).
    """
    where = f"{what}: {path}" if path else what
    tail = f", got {got!r}" if show else ""
    return C3BFInputError(f"{where}: expected {expected}{tail}")


def _real(value: Any) -> float | None:
    """``float(value)`` for a real number that is not a bool; ``None`` for anything else."""
    if isinstance(value, (bool, np.bool_, str, bytes)):
        return None
    if isinstance(value, numbers.Real):
        return float(value)
    if isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "iuf":
        return float(value)
    return None


def number(value: Any, what: str, *, path: str | None = None, expected: str = "a finite number") -> float:
    """``float(value)`` if ``value`` is a finite real number (not a bool, not a string).

    Parameters
    ----------
    value : Any
        What arrived.
    what : str
        The name of the value (or the file it came from) that starts the message.
    path : str, optional
        Key path inside ``what`` (e.g. ``"filter.gamma"``).
    expected : str
        Description of the expectation in the message.
    """
    v = _real(value)
    if v is None or not math.isfinite(v):
        raise fail(what, expected, value, path)
    return v


#: the same as :func:`number` (the name says what it checks)
finite_number = number


def positive(value: Any, what: str, *, path: str | None = None, unit: str = "", allow_inf: bool = False) -> float:
    """``float(value)`` if it is a finite number ``> 0`` (``unit``, e.g. ``"m"``, only for the message).

    ``allow_inf`` also admits ``+inf`` (e.g. the height of an unbounded cylinder).
    """
    expected = ("a number > 0" if allow_inf else "a finite number > 0") + (f" ({unit})" if unit else "")
    if allow_inf and _real(value) == math.inf:
        return math.inf
    v = number(value, what, path=path, expected=expected)
    if v <= 0:
        raise fail(what, expected, value, path)
    return v


def non_negative(value: Any, what: str, *, path: str | None = None, unit: str = "") -> float:
    """``float(value)`` if it is a finite number ``>= 0`` (``unit`` only for the message)."""
    expected = "a finite number >= 0" + (f" ({unit})" if unit else "")
    v = number(value, what, path=path, expected=expected)
    if v < 0:
        raise fail(what, expected, value, path)
    return v


def non_negative_length(value: Any, what: str, *, path: str | None = None) -> float:
    """A finite length ``>= 0``, m (:func:`non_negative` with the unit in the message)."""
    return non_negative(value, what, path=path, unit="m")


def integer_at_least(value: Any, k: int, what: str, *, path: str | None = None) -> int:
    """``int(value)`` if ``value`` is an integer ``>= k``.

    Python and NumPy integers qualify, and floats with an integral value
    (``3.0``); bools and strings do not.
    """
    expected = f"an integer >= {k}"
    v = _real(value)
    if v is None or not math.isfinite(v) or not float(v).is_integer():
        raise fail(what, expected, value, path)
    i = int(value) if isinstance(value, (numbers.Integral, np.integer)) else int(v)
    if i < k:
        raise fail(what, expected, value, path)
    return i


def finite_vector(
    value: Any,
    what: str,
    size: int | None = None,
    *,
    path: str | None = None,
    allow_inf: bool = False,
) -> np.ndarray:
    """``value`` as a 1-D float array of finite numbers (``size`` of them when given).

    A scalar, a list or a 1-D array qualify (a scalar is a vector of size 1);
    bools and strings, as elements or as the whole, do not.  ``allow_inf``
    admits ``+-inf`` (e.g. absent input bounds), never NaN.
    """
    count = f"{size} " if size is not None else ""
    expected = f"a vector of {count}finite numbers" if not allow_inf else f"a vector of {count}numbers (inf allowed)"

    def at(i: int) -> tuple[str, str | None]:  # (what, path) naming element i
        return (what, f"{path}[{i}]") if path else (f"{what}[{i}]", None)

    if isinstance(value, (bool, np.bool_, str, bytes)):
        raise fail(what, expected, value, path)
    if isinstance(value, (list, tuple)):
        for i, e in enumerate(value):
            if isinstance(e, (list, tuple, np.ndarray)):
                raise fail(what, expected + " (a flat list)", value, path)
            if _real(e) is None:
                w, pth = at(i)
                raise fail(w, "a number", e, pth)
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):  # ragged nesting
        raise fail(what, expected, value, path) from None
    if arr.size and arr.dtype.kind not in "iuf":
        raise fail(what, expected, value, path)
    if arr.ndim > 1:
        raise fail(what, expected + f" (a flat list, not shape {arr.shape})", value, path)
    arr = arr.astype(float).reshape(-1)
    if size is not None and arr.size != size:
        raise fail(what, f"{size} numbers, got {arr.size}", value, path, show=False)
    bad = np.isnan(arr) if allow_inf else ~np.isfinite(arr)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        w, pth = at(i)
        raise fail(w, "a finite number" if not allow_inf else "a number (not NaN)", arr[i].item(), pth)
    return arr


def point_coordinates(value: Any, what: str, size: int | None = None) -> np.ndarray:
    """A point of 2 (planar) or 3 (spatial) finite coordinates (``size`` of them when given), as a float array."""
    arr = finite_vector(value, what, size)
    if arr.size not in (2, 3):
        raise fail(what, f"2 (planar) or 3 (spatial) values, got {arr.size}", value, show=False)
    return arr


def _first_non_real(value: Any, index: tuple[int, ...] = ()) -> tuple[tuple[int, ...], Any] | None:
    """``(index, element)`` of the first element of nested lists/tuples that is not a real number, or None."""
    for i, e in enumerate(value):
        if isinstance(e, (list, tuple)):
            bad = _first_non_real(e, index + (i,))
            if bad is not None:
                return bad
        elif isinstance(e, np.ndarray):
            if e.size and e.dtype.kind not in "iuf":
                return index + (i,), e
        elif _real(e) is None:
            return index + (i,), e
    return None


def real_array(value: Any, what: str, *, path: str | None = None, expected: str = "an array of real numbers") -> np.ndarray:
    """``value`` as a float array of any shape if every entry is a real number.

    NumPy arrays must have an integer or floating dtype; nested lists and
    tuples are checked element by element: bools, strings, complex numbers
    and ``None`` are refused, not coerced (``True`` is not 1, ``"0.3"`` is
    not 0.3, ``1+0j`` is not 1).  Finiteness is left to the caller (NaN and
    inf pass).

    Raises
    ------
    C3BFInputError
        ``"{what}: expected {expected}, got ..."`` naming the first bad entry.
    """
    if isinstance(value, (bool, np.bool_, str, bytes)) or value is None:
        raise fail(what, expected, value, path)
    if isinstance(value, (list, tuple)):
        bad = _first_non_real(value)
        if bad is not None:
            idx, e = bad
            where = "".join(f"[{i}]" for i in idx)
            raise fail(what, f"{expected} (entry {where} is not a real number)", e, path)
    elif not isinstance(value, np.ndarray) and _real(value) is None:
        raise fail(what, expected, value, path)
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):  # ragged nesting
        raise fail(what, expected + " (a regular array, not ragged lists)", value, path) from None
    if arr.dtype.kind not in "iuf" and not (arr.size == 0 and arr.dtype.kind in "iufbO"):
        raise fail(what, f"{expected}, got dtype {arr.dtype}", value, path, show=False)
    return arr.astype(float, copy=False)


def boolean(value: Any, what: str, *, path: str | None = None) -> bool:
    """``value`` if it is ``True`` or ``False`` (a Python or NumPy bool; not 0/1, not a string)."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    raise fail(what, "true or false", value, path)


def obstacle_tuple(obstacles: Any, what: str) -> tuple:
    """``tuple(obstacles)`` for a list, tuple or other iterable (e.g. a generator) of obstacles.

    ``None``, a number or a string is refused with one line (the elements
    themselves are checked where they are used).
    """
    if obstacles is None or isinstance(obstacles, (str, bytes)):
        raise fail(what, "a sequence of c3bf.Obstacle (use [] for none)", obstacles)
    try:
        return tuple(obstacles)
    except TypeError:
        raise fail(what, "a sequence of c3bf.Obstacle (use [] for none)", obstacles) from None


#: largest scenario file that is read, bytes (1 MiB; the built-in ones are < 2 KiB)
MAX_SCENARIO_BYTES = 1 << 20
#: most RK4 steps ``duration / dt`` of one simulation unless ``allow_long`` (the built-ins need <= 6,500)
MAX_STEPS = 1_000_000
#: most obstacles in one scenario or one filter call (the built-ins have <= 4)
MAX_OBSTACLES = 1_000


def step_count(
    duration: float, dt: float, what: str, *, path: str | None = None, allow_long: bool = False
) -> int:
    """The number of RK4 steps ``round(duration / dt)``, refused beyond :data:`MAX_STEPS`.

    Parameters
    ----------
    duration, dt : float
        Simulated time and integration step, s (already validated > 0).
    what, path : str
        Where the values came from, for the message.
    allow_long : bool
        Accept any number of steps (command line ``--allow-long``).
    """
    steps = duration / dt
    if not math.isfinite(steps):
        raise fail(what, "a finite number of steps duration / dt", f"{duration} / {dt}", path, show=False)
    n = int(round(steps))
    if n > MAX_STEPS and not allow_long:
        where = f"{what}: {path}" if path else what
        raise C3BFInputError(
            f"{where}: duration {duration:g} s at dt = {dt:g} s is {n:,} integration steps, more than the "
            f"limit of {MAX_STEPS:,}; shorten it, or pass --allow-long (allow_long=True) to run it anyway"
        )
    return n


def count_at_most(count: int, limit: int, what: str, *, hint: str = "") -> int:
    """``count`` if it is ``<= limit``, else an error naming both (``hint``: how to go beyond)."""
    if count > limit:
        tail = f"; {hint}" if hint else ""
        raise C3BFInputError(f"{what}: expected at most {limit:,}, got {count:,}{tail}")
    return count


class Registry(Generic[T]):
    """Name -> class registry behind ``make_model`` / ``make_barrier``.

    Parameters
    ----------
    kind : str
        What is registered, for error messages (``"model"``, ``"barrier"``).
    """

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._items: dict[str, T] = {}

    def register(self, name: str) -> Callable[[T], T]:
        """Class decorator: register the class under ``name`` and set ``cls.name``."""

        def deco(cls: T) -> T:
            cls.name = name  # type: ignore[attr-defined]
            self._items[name] = cls
            return cls

        return deco

    def names(self) -> list[str]:
        """Registered names, sorted."""
        return sorted(self._items)

    def get(self, name: str) -> T:
        """The class registered as ``name``, or a clear error listing the choices."""
        try:
            return self._items[name]
        except (KeyError, TypeError):
            raise C3BFInputError(f"unknown {self.kind} {name!r}; expected one of {self.names()}") from None
