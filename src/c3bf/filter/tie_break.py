"""Tie-breaker for symmetric encounters: a consistent rotation of the reference when the filter stalls the robot.

Two identical robots swapping exactly head-on are a symmetric deadlock for barriers whose constraint has no
sideways component on the line of centres (``hocbf``, ``ho-sqrt``: ``dh/dv = 2 p`` or ``p``): each filter
removes the approach and keeps nothing else, and both stop face to face.  The tie-breaker acts on the
*reference* only, once, for every barrier (it is not part of any barrier, and the QP and its guarantee are
unchanged):

* **stalled**: the vehicle reference point moves slower than ``speed`` (m/s; default
  :data:`STALL_FRACTION` of the model's speed limit) and the filtered command keeps less than
  :data:`PROGRESS` of the reference's commanded acceleration,
  ``<B_v u*, B_v u_ref> < PROGRESS |B_v u_ref|^2``, with ``dv_v/dt = a_0 + B_v u`` (:meth:`Model.point`);
* **rotation**: then the commanded acceleration of the reference is turned clockwise about the vertical by
  ``angle`` (rad, default :data:`ANGLE`: the right-hand rule of the road, every robot keeps right),
  ``a_rot = R_z(-angle) B_v u_ref``, realised by the ``W``-smallest change of the reference,

  .. math::

      u_{rot} = \\mathrm{clip}\\big(u_{ref} + W^{-1} B_v^T (B_v W^{-1} B_v^T)^{+} (a_{rot} - B_v u_{ref})\\big),

  and the QP is solved again with ``u_rot`` in place of ``u_ref`` (``info.tie_break`` is True).

A robot whose ``B_v`` cannot turn its acceleration at rest (the cars: only along the heading) gets no
sideways component from it; ``(B_v W^-1 B_v^T)^+`` then only shortens the command (docs/validity.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from c3bf._checks import fail, number
from c3bf.models.base import Model

__all__ = ["TieBreak", "ANGLE", "STALL_FRACTION", "PROGRESS", "DEFAULT_STALL_SPEED", "make_tie_break"]

#: default rotation of the stalled reference, rad (clockwise seen from above: keep right)
ANGLE = math.pi / 3
#: default stall speed as a fraction of the model's speed limit
STALL_FRACTION = 0.1
#: stall speed when the model states no speed limit, m/s
DEFAULT_STALL_SPEED = 0.05
#: the command is stalled when it keeps less than this fraction of the reference's acceleration
PROGRESS = 0.5


@dataclass(frozen=True)
class TieBreak:
    """The validated tie-breaker options (build with :func:`make_tie_break`).

    Attributes
    ----------
    angle : float
        Clockwise rotation of the reference's commanded acceleration, rad, in ``(0, pi]``.
    speed : float
        Stall speed of the vehicle reference point, m/s (> 0).
    """

    angle: float
    speed: float

    def options(self) -> dict[str, float]:
        """The dict that rebuilds it with :func:`make_tie_break`."""
        return {"angle": self.angle, "speed": self.speed}

    def stalled(self, model: Model, x: np.ndarray, u_ref: np.ndarray, u: np.ndarray) -> np.ndarray | None:
        """``B_v`` at ``x`` if the robot is stalled by the filtered ``u`` (module docstring), else None."""
        pk = model.point(x)
        if float(np.linalg.norm(pk.velocity)) >= self.speed:
            return None
        B = pk.accel_input
        a_ref = B @ u_ref
        norm2 = float(a_ref @ a_ref)
        if not norm2 > 1e-18 or float((B @ u) @ a_ref) >= PROGRESS * norm2:
            return None
        return B

    def rotated(self, B: np.ndarray, u_ref: np.ndarray, W: np.ndarray, lo: np.ndarray | None,
                hi: np.ndarray | None) -> np.ndarray:
        """``u_rot``: the reference with its commanded acceleration ``B u_ref`` turned by ``-angle`` about z."""
        a = B @ u_ref
        c, s = math.cos(self.angle), math.sin(self.angle)
        target = a.copy()
        target[0], target[1] = c * a[0] + s * a[1], -s * a[0] + c * a[1]  # R_z(-angle) a
        Winv_Bt = np.linalg.solve(W, B.T)
        du = Winv_Bt @ (np.linalg.pinv(B @ Winv_Bt) @ (target - a))
        u = u_ref + du
        if lo is not None:
            u = np.minimum(np.maximum(u, lo), hi)
        return u


def make_tie_break(value: Any, model: Model, owner: str = "SafetyFilter") -> TieBreak | None:
    """The tie-breaker of option ``tie_break``: False/None (off), True (defaults), or a dict with ``angle``
    (rad) and/or ``speed`` (m/s).

    Raises
    ------
    C3BFInputError
        Anything else, an unknown key, an angle outside ``(0, pi]`` or a speed that is not > 0.
    """
    if value is None or value is False:
        return None
    limit = model.speed_limit()
    speed = STALL_FRACTION * limit if math.isfinite(limit) else DEFAULT_STALL_SPEED
    angle = ANGLE
    if value is not True:
        if not isinstance(value, dict):
            raise fail(f"{owner} tie_break", "True, False or a dict with 'angle' (rad) and/or 'speed' (m/s)", value)
        unknown = sorted(set(value) - {"angle", "speed"})
        if unknown:
            raise fail(f"{owner} tie_break", "keys among 'angle' (rad) and 'speed' (m/s)", unknown)
        if "angle" in value:
            angle = number(value["angle"], f"{owner} tie_break angle", expected="an angle in (0, pi] rad")
            if not 0.0 < angle <= math.pi:
                raise fail(f"{owner} tie_break angle", "an angle in (0, pi] rad", value["angle"])
        if "speed" in value:
            speed = number(value["speed"], f"{owner} tie_break speed", expected="a speed > 0 m/s")
            if not speed > 0.0 or not math.isfinite(speed):
                raise fail(f"{owner} tie_break speed", "a finite speed > 0 m/s", value["speed"])
    return TieBreak(angle=float(angle), speed=float(speed))
