"""Exception classes of c3bf.

All errors raised for bad user input derive from :class:`C3BFInputError`, itself a
``ValueError``, so ``except ValueError`` keeps working for callers that do not
import c3bf's classes.
"""

from __future__ import annotations


class C3BFError(Exception):
    """Base class of c3bf's own exceptions."""


class C3BFInputError(C3BFError, ValueError):
    """Bad input at an API boundary: the message names what was expected and what arrived."""


class UnsupportedObstacleError(C3BFInputError):
    """A barrier was given an obstacle shape (or dimension) it cannot handle."""


class ScenarioError(C3BFInputError):
    """A scenario file is malformed; the message names the file and the key."""
