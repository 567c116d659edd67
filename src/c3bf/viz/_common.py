"""Shared helpers of the viz package: validation, shapes, instants, labels.

Only numpy is imported here; matplotlib is imported lazily by the drawing
functions (:func:`mpl`), so importing :mod:`c3bf.viz` stays cheap and headless.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from c3bf.errors import C3BFInputError

#: Units of the input channels by input name (models keep names, not units).
INPUT_UNITS = {
    "a": "m/s²",
    "ax": "m/s²",
    "ay": "m/s²",
    "az": "m/s²",
    "alpha": "rad/s²",
    "beta": "rad",
    "delta": "rad",
    "f1": "N",
    "f2": "N",
    "f3": "N",
    "f4": "N",
}

#: Units of h by barrier name.
BARRIER_UNITS = {
    "c3bf": "m²/s",
    "c3bf-projection": "m²/s",
    "c3bf-horizon": "m²/s",
    "ho-sqrt": "m²/s",
    "hocbf": "m²",
    "ellipse": "1",
}

AGENT_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:pink", "tab:olive")
OBSTACLE_COLOR = "0.45"


def mpl() -> Any:
    """Import matplotlib with the headless Agg backend and return ``pyplot``."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def check_result(result: Any, what: str) -> None:
    """Raise :class:`C3BFInputError` unless ``result`` looks like a ``SimResult`` with agents."""
    for attr in ("scenario", "t", "agents", "obstacle_centers", "obstacles"):
        if not hasattr(result, attr):
            raise C3BFInputError(
                f"{what}: expected a c3bf.sim.SimResult, got {type(result).__name__} (no attribute {attr!r})"
            )
    if len(result.agents) == 0:
        raise C3BFInputError(f"{what}: expected a SimResult with at least one agent, got none")
    for ag in result.agents:
        if np.asarray(ag.position).ndim != 2 or len(ag.position) == 0:
            raise C3BFInputError(
                f"{what}: agent {ag.name!r}: expected position of shape (T, d), got {np.shape(ag.position)}"
            )


def endpoint_handles(goal: bool = True) -> list:
    """Legend handles of the start (o), end (s) and, when ``goal``, goal (*) markers the trajectory plots draw.

    A run whose reference has no goal (a cruise, as in the overtaking scenarios) draws no star, so its
    legend must not list one.
    """
    from matplotlib.lines import Line2D

    handles = [
        Line2D([], [], ls="", marker="o", color="0.6", mec="k", label="start"),
        Line2D([], [], ls="", marker="s", color="0.6", mec="k", label="end"),
    ]
    if goal:
        handles.append(Line2D([], [], ls="", marker="*", color="0.6", mec="k", ms=12, label="goal"))
    return handles


def out_path(path: Any, what: str, suffixes: Sequence[str]) -> Path:
    """Validate the output file name and create its directory."""
    p = Path(path)
    if p.suffix.lower() not in suffixes:
        raise C3BFInputError(f"{what}: expected a file name ending in {list(suffixes)}, got {str(p)!r}")
    p.parent.mkdir(parents=True, exist_ok=True)
    return p


def dim_of(result: Any) -> int:
    return int(np.asarray(result.agents[0].position).shape[1])


def agent_color(i: int) -> str:
    return AGENT_COLORS[i % len(AGENT_COLORS)]


def barrier_label(result: Any) -> str:
    names = []
    for ag in result.agents:
        if ag.barrier not in names:
            names.append(ag.barrier)
    return ", ".join(names)


def title_of(result: Any, what: str) -> str:
    models = ", ".join(dict.fromkeys(ag.model for ag in result.agents))
    return f"{result.scenario} — barrier: {barrier_label(result)} ({models}) — {what}"


def decorate_plan_view(ax: Any, result: Any, what: str, fontsize: float) -> None:
    """Grid, ``x [m]`` / ``y [m]`` labels and the title of a plan view (3D results: "top view")."""
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    view = " (top view)" if dim_of(result) == 3 else ""
    ax.set_title(title_of(result, what + view), fontsize=fontsize)


def obstacle_center_at(result: Any, j: int, i: int) -> np.ndarray:
    """Centre of scripted obstacle ``j`` at control instant ``i``."""
    oc = np.asarray(result.obstacle_centers)
    if oc.ndim == 3 and oc.shape[1] > j and oc.shape[0] > 0:
        return oc[min(i, oc.shape[0] - 1), j]
    return np.asarray(result.obstacles[j].center, dtype=float)


def cone_instants(trace: Any, cone_times: Sequence[float] | None) -> list[int]:
    """Indices of the instants at which cones are drawn.

    Default: up to three instants, taken in this order of preference while
    keeping them at least ``T/10`` samples apart: the instant of minimum ``h``
    (over obstacles), the instant of minimum true clearance, the start, the
    middle and the end.  ``cone_times`` (s) are mapped to the nearest instants.
    """
    t = np.asarray(trace.t, dtype=float)
    T = len(t)
    if T == 0:
        return []
    if cone_times is not None:
        try:
            times = np.asarray(list(cone_times), dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise C3BFInputError(f"cone_times: expected a list of times in s, got {cone_times!r}") from None
        if not np.all(np.isfinite(times)):
            raise C3BFInputError(f"cone_times: expected finite times, got {times.tolist()}")
        return sorted({int(np.argmin(np.abs(t - ti))) for ti in times})
    cands = [argmin_h(trace), argmin_clearance(trace), 0, T // 2, T - 1]
    gap = max(T // 10, 1)
    chosen: list[int] = []
    for c in cands:
        if c is not None and all(abs(c - o) >= gap for o in chosen):
            chosen.append(int(c))
        if len(chosen) == 3:
            break
    return sorted(chosen)


def _argmin_instant(values: Any) -> int | None:
    """Row (control instant) of the minimum finite entry of a per-instant array (None if none)."""
    a = np.asarray(values, dtype=float)
    if a.size == 0 or not np.any(np.isfinite(a)):
        return None
    finite = np.where(np.isfinite(a), a, np.inf)
    return int(np.unravel_index(np.argmin(finite), finite.shape)[0])


def argmin_clearance(trace: Any) -> int | None:
    """Control instant of the minimum finite true clearance (None if none)."""
    return _argmin_instant(trace.clearance)


def argmin_h(trace: Any) -> int | None:
    """Control instant of the minimum finite ``h`` over all obstacles (None if none)."""
    return _argmin_instant(trace.h)


def critical_obstacle(trace: Any, i: int) -> int | None:
    """Obstacle index with the smallest finite ``h`` (and finite ``r > 0``) at instant ``i`` (None if none)."""
    h = np.asarray(trace.h, dtype=float)
    r = np.asarray(trace.r, dtype=float)
    if h.ndim != 2 or h.shape[1] == 0:
        return None
    ok = np.isfinite(h[i]) & np.isfinite(r[i]) & (r[i] > 0)
    row = np.where(ok, h[i], np.inf)
    if not np.any(np.isfinite(row)):
        return None
    return int(np.argmin(row))


# ----------------------------------------------------------------- shapes
def _orthonormal(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(n, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n, e1)


def axis_span(obstacle: Any, center: np.ndarray, points: np.ndarray, pad: float = 0.5) -> tuple[float, float]:
    """Range along a cylinder's axis to draw: its height, or (unbounded) the scene points' span + ``pad``."""
    if obstacle.kind == "cylinder" and np.isfinite(obstacle.height):
        return -0.5 * obstacle.height, 0.5 * obstacle.height
    n = np.asarray(obstacle.axis if obstacle.axis is not None else [0.0, 0.0, 1.0], dtype=float)
    along = (np.asarray(points, dtype=float).reshape(-1, 3) - np.asarray(center, dtype=float)) @ n
    along = along[np.isfinite(along)]
    if along.size == 0:
        return -1.0, 1.0
    return float(along.min()) - pad, float(along.max()) + pad


def surface_grid(
    obstacle: Any, center: np.ndarray, span: tuple[float, float] = (-1.0, 1.0), res: int = 18
) -> tuple[np.ndarray, ...]:
    """Surface of a 3D obstacle as ``(X, Y, Z)`` grids.

    Sphere/ellipsoid: ``c + (a cos u sin w, b sin u sin w, c cos w)``.
    Cylinder: ``c + R (cos u e1 + sin u e2) + z n`` for ``z`` in ``span``
    (see :func:`axis_span`; a finite cylinder uses ``+-H/2``).
    """
    c = np.asarray(center, dtype=float)
    if obstacle.kind == "cylinder":
        n = np.asarray(obstacle.axis, dtype=float)
        e1, e2 = _orthonormal(n)
        u = np.linspace(0, 2 * np.pi, 2 * res)
        z = np.linspace(span[0], span[1], 2)
        U, Z = np.meshgrid(u, z)
        pts = (
            c[:, None, None]
            + obstacle.radius * (np.cos(U)[None] * e1[:, None, None] + np.sin(U)[None] * e2[:, None, None])
            + Z[None] * n[:, None, None]
        )
        return pts[0], pts[1], pts[2]
    ax = np.asarray(obstacle.axes, dtype=float)
    u = np.linspace(0, 2 * np.pi, 2 * res)
    w = np.linspace(0, np.pi, res)
    U, W = np.meshgrid(u, w)
    return (
        c[0] + ax[0] * np.cos(U) * np.sin(W),
        c[1] + ax[1] * np.sin(U) * np.sin(W),
        c[2] + ax[2] * np.cos(W),
    )


def outline_xy(obstacle: Any, center: np.ndarray, span: tuple[float, float] = (-1.0, 1.0)) -> np.ndarray:
    """Closed top-view (x-y) outline of an obstacle's true shape, shape (N, 2).

    2D shapes are drawn exactly (axis-aligned circle / ellipse); 3D shapes by
    the convex hull of their projected surface (all shapes are convex).
    """
    c = np.asarray(center, dtype=float)
    if obstacle.dim == 2:
        u = np.linspace(0, 2 * np.pi, 73)
        ax = np.asarray(obstacle.axes, dtype=float)
        return np.column_stack([c[0] + ax[0] * np.cos(u), c[1] + ax[1] * np.sin(u)])
    X, Y, _ = surface_grid(obstacle, c, span, res=24)
    pts = np.column_stack([X.ravel(), Y.ravel()])
    return convex_hull_2d(pts)


def convex_hull_2d(pts: np.ndarray) -> np.ndarray:
    """Closed convex hull of planar points (monotone chain), shape (N+1, 2)."""
    P = np.unique(np.round(np.asarray(pts, dtype=float), 12), axis=0)
    if len(P) < 3:
        return np.vstack([P, P[:1]])
    P = P[np.lexsort((P[:, 1], P[:, 0]))]

    def cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    lower: list[np.ndarray] = []
    for p in P:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list[np.ndarray] = []
    for p in P[::-1]:
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    hull = np.array(lower[:-1] + upper[:-1])
    return np.vstack([hull, hull[:1]])


def scene_points(result: Any) -> np.ndarray:
    """All finite agent positions and scripted obstacle centres, shape (N, d)."""
    pts = [np.asarray(ag.position, dtype=float) for ag in result.agents]
    oc = np.asarray(result.obstacle_centers, dtype=float)
    if oc.ndim == 3 and oc.size:
        pts.append(oc.reshape(-1, oc.shape[-1]))
    allp = np.vstack(pts)
    return allp[np.all(np.isfinite(allp), axis=1)]
