"""Static pictures of a :class:`c3bf.sim.SimResult` (headless, matplotlib Agg).

Every function takes a result and an output path, writes one PNG and returns
its :class:`~pathlib.Path`; :func:`plot_run` writes the standard set into a
directory.  matplotlib is imported inside the functions only.

The collision cone is drawn from the *recorded* data only: apex at the
vehicle reference point ``p_v`` (``AgentTrace.position``), obstacle centre
``p_v + p`` (``AgentTrace.rel_p``) and the radius the filter enforced
(``AgentTrace.r``), so the picture shows exactly the constraint that was
imposed (see :mod:`c3bf.viz.cone`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from c3bf._io import write_figure
from c3bf.errors import C3BFInputError
from c3bf.viz import _common as C
from c3bf.viz.cone import cone_tangent_points, in_cone

__all__ = ["plot_trajectory", "plot_timeseries", "plot_3d", "plot_run", "cone_polygon"]

_CONE_REACH = 1.35  # wedge drawn to 1.35 x the tangent length


def cone_polygon(apex: Any, center: Any, r: float, reach: float = _CONE_REACH) -> np.ndarray | None:
    """Top-view (x-y) triangle of the collision cone, shape (3, 2), or None if ``|p| <= r``.

    Vertices: ``p_v`` and ``p_v + reach (T_pm - p_v)`` with ``T_pm`` from
    :func:`c3bf.viz.cone.cone_tangent_points` (radius ``r`` as enforced).
    """
    tp = cone_tangent_points(apex, center, r)
    if tp is None:
        return None
    a = np.asarray(apex, dtype=float)
    pts = [a, a + reach * (tp[0] - a), a + reach * (tp[1] - a)]
    return np.array([q[:2] for q in pts])


def _cone_pieces(trace: Any, i: int, k: int) -> dict | None:
    """Everything needed to draw agent ``trace``'s cone on obstacle ``k`` at instant ``i``."""
    r = float(np.asarray(trace.r)[i, k])
    apex = np.asarray(trace.position, dtype=float)[i]
    rel_p = np.asarray(trace.rel_p, dtype=float)[i, k]
    rel_v = np.asarray(trace.rel_v, dtype=float)[i, k]
    if not (np.isfinite(r) and r > 0 and np.all(np.isfinite(apex)) and np.all(np.isfinite(rel_p))):
        return None
    center = apex + rel_p
    poly = cone_polygon(apex, center, r)
    w = -rel_v  # vehicle velocity relative to the obstacle: unsafe when it points into the cone
    s = float(np.sqrt(max(float(rel_p @ rel_p) - r * r, 0.0)))
    wn = float(np.linalg.norm(w[:2])) if np.all(np.isfinite(w)) else 0.0
    arrow = None
    if wn > 1e-9:
        length = 0.6 * s if s > 0 else r
        arrow = w[:2] / wn * length
    inside = in_cone(rel_p, rel_v, r) if np.all(np.isfinite(rel_v)) else False
    return {"apex": apex[:2], "center": center[:2], "r": r, "poly": poly, "arrow": arrow, "inside": inside}


def _draw_obstacles_xy(ax: Any, result: Any, span_pts: np.ndarray) -> None:
    from matplotlib.patches import Polygon

    T = len(result.t)
    for j, ob in enumerate(result.obstacles):
        oc = np.asarray(result.obstacle_centers, dtype=float)
        path = oc[:, j] if oc.ndim == 3 and oc.shape[1] > j else np.asarray([ob.center])
        c0, c1 = path[0], path[-1]
        span = C.axis_span(ob, c0, span_pts) if ob.dim == 3 else (-1.0, 1.0)
        label = "obstacle (true shape)" if j == 0 else None
        moving = float(np.linalg.norm(c1 - c0)) > 1e-9
        ax.add_patch(
            Polygon(C.outline_xy(ob, c0, span), closed=True, fc=C.OBSTACLE_COLOR, ec="0.2",
                    alpha=0.25 if moving else 0.55, lw=0.8, label=label if not moving else None)
        )
        if moving:
            ax.add_patch(
                Polygon(C.outline_xy(ob, c1, span), closed=True, fc=C.OBSTACLE_COLOR, ec="0.2",
                        alpha=0.6, lw=0.8, label=label)
            )
            ax.plot(path[:, 0], path[:, 1], ":", color="0.3", lw=1.0,
                    label="obstacle centre path" if j == 0 else None)
            ax.annotate("", xy=c1[:2], xytext=path[max(len(path) - 2, 0), :2] if T > 1 else c0[:2],
                        arrowprops={"arrowstyle": "->", "color": "0.3"})
        if ob.name:
            ax.annotate(ob.name, c1[:2], fontsize=7, color="0.2", ha="center", va="center")


def _draw_cone(ax: Any, pieces: dict, color: str, label: str | None, t: float) -> None:
    from matplotlib.patches import Circle, Polygon

    if pieces["poly"] is not None:
        ax.add_patch(Polygon(pieces["poly"], closed=True, fc=color, ec=color, alpha=0.13, lw=1.0, label=label))
    ring_label = None if pieces["poly"] is not None or label is None else label + " (inside r: no cone)"
    ax.add_patch(Circle(pieces["center"], pieces["r"], fill=False, ls="--", ec=color, lw=1.1, label=ring_label))
    if pieces["arrow"] is not None:
        col = "tab:red" if pieces["inside"] else "tab:green"
        ax.annotate("", xy=pieces["apex"] + pieces["arrow"], xytext=pieces["apex"],
                    arrowprops={"arrowstyle": "-|>", "color": col, "lw": 1.6}, zorder=6)
    ax.annotate(f"t={t:.1f} s", pieces["apex"], xytext=(5, -12), textcoords="offset points", fontsize=7,
                color=color)


_INSTANT_COLORS = ("tab:purple", "tab:cyan", "tab:olive", "tab:brown", "tab:pink")


def plot_trajectory(result: Any, path: str | Path, cone_times: Sequence[float] | None = None) -> Path:
    """Top-view picture of the run: paths, obstacles, goal and collision cones.

    Draws every agent's reference-point path (start ``o``, end ``s``, goal
    ``*``), every scripted obstacle's true shape (at start and, if it moves,
    at the end, with its centre path), and at the chosen instants the cone of
    each agent on its critical obstacle (smallest ``h`` at that instant):
    apex ``p_v``, tangents to the circle of radius ``r = AgentTrace.r`` about
    ``c = p_v + rel_p`` (drawn dashed), and the direction of the vehicle's
    velocity relative to the obstacle, ``-v = v_v - c_dot`` (red if inside the
    cone, i.e. ``h < 0``; green otherwise).  3D results are shown in top view
    (x-y projection).

    Parameters
    ----------
    result : SimResult
    path : str or Path
        Output ``.png`` file.
    cone_times : sequence of float, optional
        Times (s) at which to draw the cones (nearest control instant).
        Default: the start, the instant of minimum ``h`` and the one half-way.

    Returns
    -------
    Path
        The written file.
    """
    C.check_result(result, "plot_trajectory")
    out = C.out_path(path, "plot_trajectory", (".png",))
    plt = C.mpl()
    from matplotlib.lines import Line2D

    fig, ax = plt.subplots(figsize=(8.0, 6.5), dpi=110)
    pts = C.scene_points(result)
    _draw_obstacles_xy(ax, result, pts)
    cone_drawn = False
    multi = len(result.agents) > 1
    from matplotlib.patches import Circle, Polygon

    for a, tr in enumerate(result.agents):
        col = C.agent_color(a)
        P = np.asarray(tr.position, dtype=float)
        ax.plot(P[:, 0], P[:, 1], "-", color=col, lw=1.8, label=f"{tr.name} path ({tr.barrier})", zorder=4)
        ax.plot(P[0, 0], P[0, 1], "o", color=col, ms=7, mec="k", zorder=5)
        ax.plot(P[-1, 0], P[-1, 1], "s", color=col, ms=7, mec="k", zorder=5)
        if tr.goal is not None:
            g = np.asarray(tr.goal, dtype=float).reshape(-1)
            ax.plot(g[0], g[1], "*", color=col, ms=15, mec="k", zorder=5)
        for n, i in enumerate(C.cone_instants(tr, cone_times)):
            k = C.critical_obstacle(tr, i)
            if k is None:
                continue
            pieces = _cone_pieces(tr, i, k)
            if pieces is None:
                continue
            ccol = col if multi else _INSTANT_COLORS[n % len(_INSTANT_COLORS)]
            t_i = float(np.asarray(tr.t)[i])
            oname = tr.obstacle_names[k] if k < len(tr.obstacle_names) else f"obstacle {k}"
            lab = f"{tr.name + ': ' if multi else ''}cone at t={t_i:.1f} s on {oname}, r={pieces['r']:.3g} m"
            ax.add_patch(Circle(P[i, :2], max(float(tr.robot_radius), 1e-3), fc="none", ec=ccol, lw=1.2))
            # the obstacle's true shape at that instant (scripted obstacles only)
            if k < len(result.obstacles):  # scripted obstacles come first (AgentTrace.obstacle_names)
                j = k
                ob = result.obstacles[j]
                cj = C.obstacle_center_at(result, j, i)
                span = C.axis_span(ob, cj, pts) if ob.dim == 3 else (-1.0, 1.0)
                ax.add_patch(Polygon(C.outline_xy(ob, cj, span), closed=True, fill=False, ec=ccol, lw=0.9))
            _draw_cone(ax, pieces, ccol, lab, t_i)
            cone_drawn = True
    handles, labels = ax.get_legend_handles_labels()
    handles += C.endpoint_handles(goal=any(tr.goal is not None for tr in result.agents))
    if cone_drawn:
        handles += [
            Line2D([], [], color="0.3", ls="--", label="inflated circle (enforced r), dashed"),
            Line2D([], [], color="tab:green", marker=">", label="rel. velocity v_v − ċ (outside cone)"),
            Line2D([], [], color="tab:red", marker=">", label="rel. velocity v_v − ċ (inside cone)"),
        ]
    ax.legend(handles=handles, fontsize=7, loc="best", framealpha=0.85)
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    C.decorate_plan_view(ax, result, "trajectory", 10)
    write_figure(out, fig)
    return out


def _status_bad(status: Any) -> np.ndarray:
    st = np.asarray(status).astype(str)
    return np.char.find(np.char.lower(st), "infeas") >= 0


def plot_timeseries(result: Any, path: str | Path) -> Path:
    """Time histories: ``h_j(t)`` (with ``h = 0``), ``u`` vs ``u_ref`` per input channel,
    speed, and true minimum clearance.

    Panels
    ------
    * ``h_j(t)`` for every obstacle ``j`` each agent sees; instants whose filter
      status says infeasible are marked with red crosses on ``h = 0``.
    * one panel per input channel (names and bounds from
      ``c3bf.make_model(trace.model)``): applied ``u`` (solid, step) and ``u_ref`` (dashed).
    * speed of the reference point ``|dp_v/dt|`` (central differences of
      ``AgentTrace.position``), and the state ``v`` when the model has one.
    * ``min_j clearance_j(t)``: distance between the robot's disc/sphere and the
      true obstacle shapes (negative = collision).

    Returns
    -------
    Path
        The written ``.png``.
    """
    C.check_result(result, "plot_timeseries")
    out = C.out_path(path, "plot_timeseries", (".png",))
    import c3bf

    # input panels keyed by (model, channel)
    panels: list[tuple[str, int, str, Any]] = []
    models: dict[str, Any] = {}
    for tr in result.agents:
        if tr.model not in models:
            try:
                models[tr.model] = c3bf.make_model(tr.model)
            except C3BFInputError:
                models[tr.model] = None
            mdl = models[tr.model]
            m = np.asarray(tr.u).shape[1] if np.asarray(tr.u).ndim == 2 else 0
            names = list(mdl.input_names) if mdl is not None and len(mdl.input_names) == m else [
                f"u{c}" for c in range(m)
            ]
            for c, nm in enumerate(names):
                panels.append((tr.model, c, nm, mdl))
    n_pan = 3 + len(panels)
    ncols = 2 if n_pan > 4 else 1
    nrows = int(np.ceil(n_pan / ncols))
    plt = C.mpl()
    fig, axes = plt.subplots(nrows, ncols, figsize=(6.0 * ncols, 2.3 * nrows + 0.8), dpi=100, sharex=True,
                             squeeze=False)
    axs = axes.ravel(order="F") if ncols > 1 else axes.ravel()
    ax_h, ax_in, ax_v, ax_c = axs[0], axs[1:1 + len(panels)], axs[1 + len(panels)], axs[2 + len(panels)]
    multi = len(result.agents) > 1
    units = {C.BARRIER_UNITS.get(getattr(tr, "h_barrier", "") or tr.barrier, "") for tr in result.agents}
    unit = units.pop() if len(units) == 1 else ""
    for a, tr in enumerate(result.agents):
        col = C.agent_color(a)
        t = np.asarray(tr.t, dtype=float)
        h = np.asarray(tr.h, dtype=float)
        K = h.shape[1] if h.ndim == 2 else 0
        styles = ["-", "--", "-.", ":"]
        for k in range(K):
            nm = tr.obstacle_names[k] if k < len(tr.obstacle_names) else f"obstacle {k}"
            lab = f"{tr.name}: {nm}" if multi else nm
            ax_h.plot(t, h[:, k], styles[k % 4], color=col if multi else None, lw=1.2, label=lab)
        bad = _status_bad(tr.status)
        if np.any(bad):
            ax_h.plot(t[bad], np.zeros(int(bad.sum())), "x", color="tab:red", ms=5,
                      label=f"{tr.name}: infeasible" if multi else "infeasible QP")
        u = np.asarray(tr.u, dtype=float)
        ur = np.asarray(tr.u_ref, dtype=float)
        for ax, (mname, c, nm, mdl) in zip(ax_in, panels):
            if mname != tr.model:
                continue
            ax.step(t, u[:, c], where="post", color=col, lw=1.4, label=f"{tr.name} u" if multi else "u (applied)")
            ax.plot(t, ur[:, c], "--", color=col, lw=1.0, alpha=0.8,
                    label=f"{tr.name} u_ref" if multi else "u_ref (reference)")
        P = np.asarray(tr.position, dtype=float)
        if len(t) > 1:
            speed = np.linalg.norm(np.gradient(P, t, axis=0), axis=1)
            ax_v.plot(t, speed, color=col, lw=1.3, label=f"{tr.name} |dp_v/dt|")
        mdl = models.get(tr.model)
        if mdl is not None and "v" in mdl.state_names and np.asarray(tr.x).ndim == 2:
            iv = list(mdl.state_names).index("v")
            ax_v.plot(t, np.asarray(tr.x, dtype=float)[:, iv], "--", color=col, lw=1.0, label=f"{tr.name} state v")
        cl = np.asarray(tr.clearance, dtype=float)
        if cl.ndim == 2 and cl.shape[1] > 0:
            cmin = np.nanmin(np.where(np.isfinite(cl), cl, np.nan), axis=1) if np.any(np.isfinite(cl)) else None
            if cmin is not None:
                j = int(np.nanargmin(cmin))
                ax_c.plot(t, cmin, color=col, lw=1.4, label=f"{tr.name}: min {cmin[j]:.3f} m at {t[j]:.2f} s")
                ax_c.plot(t[j], cmin[j], "v", color=col, mec="k")
    ax_h.axhline(0.0, color="k", lw=0.9)
    ax_h.set_ylabel(f"h [{unit}]" if unit else "h")
    ax_h.set_title("barrier h(t) per obstacle (h ≥ 0 safe)", fontsize=9)
    for ax, (mname, c, nm, mdl) in zip(ax_in, panels):
        if mdl is not None and len(mdl.u_min) > c:
            for b in (mdl.u_min[c], mdl.u_max[c]):
                if np.isfinite(b):
                    ax.axhline(b, color="0.5", ls=":", lw=0.9)
        un = C.INPUT_UNITS.get(nm, "")
        ax.set_ylabel(f"{nm} [{un}]" if un else nm)
        ax.set_title(f"input {nm} ({mname}); dotted = default bounds", fontsize=9)
    ax_v.set_ylabel("speed [m/s]")
    ax_v.set_title("speed of the reference point", fontsize=9)
    ax_c.axhline(0.0, color="tab:red", lw=0.9)
    ax_c.set_ylabel("clearance [m]")
    ax_c.set_title("true min clearance (robot disc to true shapes; < 0 = collision)", fontsize=9)
    for ax in axs[: n_pan]:
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="best", ncol=2 if len(ax.get_lines()) > 6 else 1)
    for ax in axs[n_pan:]:
        ax.set_visible(False)
    for col_i in range(ncols):
        col_axes = [axes[r, col_i] for r in range(nrows) if axes[r, col_i].get_visible()]
        if col_axes:
            col_axes[-1].set_xlabel("t [s]")
            col_axes[-1].xaxis.set_tick_params(labelbottom=True)
    fig.suptitle(C.title_of(result, "time series"), fontsize=10)
    write_figure(out, fig)
    return out


def plot_3d(result: Any, path: str | Path) -> Path:
    """3D view for spatial models (quadrotor, point3d).

    Draws the reference-point paths (start ``o``, end ``s``, goal ``*``), the
    true obstacle surfaces (sphere, axis-aligned ellipsoid, cylinder; an
    unbounded cylinder is cut just beyond the scene) at ``t = 0`` and, when they
    move, at the end, and as a wireframe the inflated sphere of radius
    ``AgentTrace.r`` about the critical obstacle at the instant of minimum ``h``.

    Raises
    ------
    C3BFInputError
        If the result is planar.
    """
    C.check_result(result, "plot_3d")
    if C.dim_of(result) != 3:
        raise C3BFInputError(
            f"plot_3d: expected a 3D result (quadrotor, point3d), got positions of dimension {C.dim_of(result)}"
        )
    out = C.out_path(path, "plot_3d", (".png",))
    plt = C.mpl()
    from matplotlib.lines import Line2D

    fig = plt.figure(figsize=(8.0, 6.5), dpi=110)
    ax = fig.add_subplot(projection="3d")
    pts = C.scene_points(result)
    lim_pts = [pts]
    oc = np.asarray(result.obstacle_centers, dtype=float)
    for j, ob in enumerate(result.obstacles):
        path_c = oc[:, j] if oc.ndim == 3 and oc.shape[1] > j else np.asarray([ob.center])
        span = C.axis_span(ob, path_c[0], pts)
        moving = float(np.linalg.norm(path_c[-1] - path_c[0])) > 1e-9
        for c, alpha in ([(path_c[0], 0.2), (path_c[-1], 0.45)] if moving else [(path_c[0], 0.45)]):
            X, Y, Z = C.surface_grid(ob, c, span)
            ax.plot_surface(X, Y, Z, color="0.55", alpha=alpha, linewidth=0, shade=True)
            lim_pts.append(np.column_stack([X.ravel(), Y.ravel(), Z.ravel()]))
        if moving:
            ax.plot(path_c[:, 0], path_c[:, 1], path_c[:, 2], ":", color="0.3")
    for a, tr in enumerate(result.agents):
        col = C.agent_color(a)
        P = np.asarray(tr.position, dtype=float)
        ax.plot(P[:, 0], P[:, 1], P[:, 2], "-", color=col, lw=1.8, label=f"{tr.name} path ({tr.barrier})")
        ax.plot(*P[0], "o", color=col, mec="k")
        ax.plot(*P[-1], "s", color=col, mec="k")
        if tr.goal is not None:
            g = np.asarray(tr.goal, dtype=float).reshape(-1)
            ax.plot(*g[:3], "*", color=col, ms=14, mec="k")
            lim_pts.append(g[None, :3])
        i = C.argmin_h(tr)
        k = C.critical_obstacle(tr, i) if i is not None else None
        if k is not None:
            r = float(np.asarray(tr.r)[i, k])
            cen = P[i] + np.asarray(tr.rel_p, dtype=float)[i, k]
            if np.isfinite(r) and r > 0 and np.all(np.isfinite(cen)):
                ob = result.obstacles[k] if k < len(result.obstacles) else None
                rel = np.asarray(tr.rel_p, dtype=float)[i, k]
                hb = getattr(tr, "h_barrier", "") or tr.barrier
                projected = abs(float(rel @ ob.axis)) <= 1e-9 * max(1.0, float(np.linalg.norm(rel))) if (
                    ob is not None and ob.kind == "cylinder") else False
                if ob is not None and ob.kind == "cylinder" and ("projection" in hb or projected):
                    # projection barrier: the enforced set is a cylinder of radius r about the axis
                    infl = ob.at(0.0)  # a copy
                    infl.radius = r
                    X, Y, Z = C.surface_grid(infl, cen, C.axis_span(ob, cen, pts), res=12)
                else:
                    u, w = np.meshgrid(np.linspace(0, 2 * np.pi, 25), np.linspace(0, np.pi, 13))
                    X, Y, Z = cen[0] + r * np.cos(u) * np.sin(w), cen[1] + r * np.sin(u) * np.sin(w), cen[2] + r * np.cos(w)
                ax.plot_wireframe(X, Y, Z, color=col, lw=0.4, alpha=0.5)
                ax.plot(*P[i], "D", color=col, mec="k", ms=5)
    allp = np.vstack(lim_pts)
    lo, hi = allp.min(0), allp.max(0)
    mid, half = 0.5 * (lo + hi), float(np.max(0.5 * (hi - lo))) + 0.2  # a cube: equal scale on all axes
    for setter, m_ in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), mid):
        setter(m_ - half, m_ + half)
    ax.set_box_aspect((1.0, 1.0, 1.0))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    handles, _ = ax.get_legend_handles_labels()
    handles += [
        *C.endpoint_handles(goal=any(tr.goal is not None for tr in result.agents)),
        Line2D([], [], color="0.55", lw=6, alpha=0.5, label="obstacle (true shape)"),
        Line2D([], [], color="0.3", lw=0.6, label="inflated sphere/cylinder r at min h (enforced), ◆ robot there"),
    ]
    ax.legend(handles=handles, fontsize=7, loc="upper left")
    ax.set_title(C.title_of(result, "3D view"), fontsize=10)
    write_figure(out, fig)
    return out


def plot_run(result: Any, out_dir: str | Path, animate: bool = False) -> list[Path]:
    """Write the standard pictures of a run into ``out_dir``.

    Files: ``trajectory.png``, ``timeseries.png``, ``3d.png`` (3D models only)
    and ``animation.gif`` when ``animate`` is true (plus ``animation.mp4`` when
    ``imageio-ffmpeg`` is installed, as with the ``viz`` extra).

    Returns
    -------
    list of Path
        The written files, in that order.
    """
    C.check_result(result, "plot_run")
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    paths = [plot_trajectory(result, d / "trajectory.png"), plot_timeseries(result, d / "timeseries.png")]
    if C.dim_of(result) == 3:
        paths.append(plot_3d(result, d / "3d.png"))
    if animate:
        from c3bf.viz.anim import animate as _animate

        from c3bf.viz.anim import mp4_available

        paths.append(_animate(result, d / "animation.gif", also_mp4=True))
        if mp4_available() and (d / "animation.mp4").exists():
            paths.append(d / "animation.mp4")
    return paths
