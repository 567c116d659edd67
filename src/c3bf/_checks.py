"""Small shared helpers: validated numbers and name registries.

Both raise :class:`~c3bf.errors.C3BFInputError` messages that name what was
expected and what arrived.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Generic, TypeVar

from c3bf.errors import C3BFInputError

T = TypeVar("T")


def positive(value: Any, what: str) -> float:
    """``float(value)`` if it is finite and > 0, else a clear error naming ``what``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise C3BFInputError(f"{what}: expected a number > 0, got {value!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise C3BFInputError(f"{what}: expected a finite number > 0, got {value!r}")
    return v


def non_negative_length(value: Any, what: str) -> float:
    """``float(value)`` if it is a finite length >= 0 (m), else a clear error naming ``what``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise C3BFInputError(f"{what}: expected a number >= 0 (m), got {value!r}") from None
    if not math.isfinite(v) or v < 0:
        raise C3BFInputError(f"{what}: expected a finite number >= 0 (m), got {value!r}")
    return v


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
