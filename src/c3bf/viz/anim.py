"""Animation of a run: moving robots, moving obstacles and the moving collision cone.

Frames are rendered headless with the Agg canvas by blitting: the static
background (faint full paths, goals) is drawn once, and per frame only the
small moving artists are redrawn.  GIFs are written with Pillow; MP4 needs
an ffmpeg from the optional ``imageio-ffmpeg`` package (checked at call time,
never required).
"""

from __future__ import annotations

import importlib.util
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from c3bf._io import atomic_path
from c3bf.errors import C3BFInputError
from c3bf.viz import _common as C
from c3bf.viz.plots import _cone_pieces

__all__ = ["animate", "mp4_available"]


def mp4_available() -> bool:
    """True when ``imageio-ffmpeg`` (which ships an ffmpeg binary) is importable."""
    return importlib.util.find_spec("imageio_ffmpeg") is not None


def _frame_indices(T: int, max_frames: int) -> np.ndarray:
    if T <= max_frames:
        return np.arange(T)
    return np.unique(np.linspace(0, T - 1, max_frames).round().astype(int))


def animate(
    result: Any, path: str | Path, fps: int = 20, max_frames: int = 150, also_mp4: bool = False
) -> Path:
    """Write a top-view animation of the run.

    Each frame shows, at one control instant ``t_i``: the obstacles' true
    shapes at their recorded centres, each robot's disc and trail, and for
    each robot its collision cone on the critical obstacle (smallest ``h_j``):
    apex ``p_v``, tangents to the dashed circle of the enforced radius
    ``AgentTrace.r`` about ``p_v + rel_p``, and the direction of the vehicle's
    velocity relative to that obstacle (red when inside the cone, ``h < 0``).
    At most ``max_frames`` instants, evenly subsampled, are rendered.

    Parameters
    ----------
    result : SimResult
    path : str or Path
        ``.gif`` (Pillow) or ``.mp4`` (needs ``imageio-ffmpeg``; without it a
        warning is issued and a GIF is written next to it with suffix ``.gif``).
    fps : int
        Frames per second of the output.
    max_frames : int
        Upper bound on the number of frames.
    also_mp4 : bool
        With a ``.gif`` path, also write the same frames as ``.mp4`` beside it
        when ``imageio-ffmpeg`` is installed (``mp4_available()``).

    Returns
    -------
    Path
        The written file (its suffix tells which format was written).
    """
    C.check_result(result, "animate")
    out = C.out_path(path, "animate", (".gif", ".mp4"))
    if not (isinstance(fps, (int, np.integer)) and fps > 0):
        raise C3BFInputError(f"animate fps: expected an integer > 0, got {fps!r}")
    if not (isinstance(max_frames, (int, np.integer)) and max_frames >= 2):
        raise C3BFInputError(f"animate max_frames: expected an integer >= 2, got {max_frames!r}")
    if out.suffix.lower() == ".mp4" and not mp4_available():
        warnings.warn("animate: imageio-ffmpeg is not installed, writing a GIF instead of MP4", stacklevel=2)
        out = out.with_suffix(".gif")

    plt = C.mpl()
    from matplotlib.patches import Circle, Polygon

    T = min(len(ag.t) for ag in result.agents)
    frames_idx = _frame_indices(T, int(max_frames))
    pts = C.scene_points(result)
    oc = np.asarray(result.obstacle_centers, dtype=float)

    # figure shaped like the scene: 640 px wide, height a multiple of 16 px (MP4 macro blocks)
    lo, hi = pts[:, :2].min(0), pts[:, :2].max(0)
    ratio = float(np.clip((hi[1] - lo[1] + 1.0) / (hi[0] - lo[0] + 1.0), 0.45, 1.2))
    height_px = int(16 * round((640 * ratio + 80) / 16))
    fig, ax = plt.subplots(figsize=(6.4, height_px / 100), dpi=100)
    # static background: faint full paths, goals, fixed limits
    lim = [pts[:, :2]]
    outlines = []
    for j, ob in enumerate(result.obstacles):
        c0 = C.obstacle_center_at(result, j, 0)
        span = C.axis_span(ob, c0, pts) if ob.dim == 3 else (-1.0, 1.0)
        rel = C.outline_xy(ob, c0, span) - c0[:2]
        outlines.append(rel)
        if oc.ndim == 3 and oc.shape[1] > j:
            lim.append((oc[:, j, None, :2] + rel[None]).reshape(-1, 2))
    for a, tr in enumerate(result.agents):
        P = np.asarray(tr.position, dtype=float)
        ax.plot(P[:, 0], P[:, 1], "-", color=C.agent_color(a), lw=0.8, alpha=0.3)
        if tr.goal is not None:
            g = np.asarray(tr.goal, dtype=float).reshape(-1)
            ax.plot(g[0], g[1], "*", color=C.agent_color(a), ms=13, mec="k")
            lim.append(g[None, :2])
        rad = np.asarray(tr.r, dtype=float)
        rmax = float(np.nanmax(rad)) if rad.size and np.any(np.isfinite(rad)) else 0.0
        lim.append(P[:, :2] + rmax)
        lim.append(P[:, :2] - rmax)
    allp = np.vstack(lim)
    lo, hi = allp.min(0), allp.max(0)
    pad = 0.08 * float(np.max(hi - lo)) + 0.1
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal", adjustable="box")
    C.decorate_plan_view(ax, result, "animation", 8)
    fig.tight_layout()

    # moving artists
    obs_art = [Polygon(rel, closed=True, fc=C.OBSTACLE_COLOR, ec="0.2", alpha=0.6, animated=True) for rel in outlines]
    for art in obs_art:
        ax.add_patch(art)
    agent_art = []
    for a, tr in enumerate(result.agents):
        col = C.agent_color(a)
        trail, = ax.plot([], [], "-", color=col, lw=1.6, animated=True)
        disc = Circle((0, 0), max(float(tr.robot_radius), 1e-3), fc=col, ec="k", alpha=0.8, animated=True)
        cone = Polygon(np.zeros((3, 2)), closed=True, fc=col, ec=col, alpha=0.18, animated=True)
        ring = Circle((0, 0), 1.0, fill=False, ls="--", ec=col, lw=1.0, animated=True)
        arrow, = ax.plot([], [], "-", lw=2.0, animated=True)
        head, = ax.plot([], [], "o", ms=4, animated=True)
        for art in (disc, cone, ring):
            ax.add_patch(art)
        agent_art.append((trail, disc, cone, ring, arrow, head))
    text = ax.text(0.02, 0.97, "", transform=ax.transAxes, va="top", fontsize=8, animated=True)

    canvas = fig.canvas
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    frames: list[np.ndarray] = []
    for i in frames_idx:
        canvas.restore_region(background)
        for j, art in enumerate(obs_art):
            art.set_xy(outlines[j] + C.obstacle_center_at(result, j, int(i))[:2])
            ax.draw_artist(art)
        hmins = []
        for a, tr in enumerate(result.agents):
            trail, disc, cone, ring, arrow, head = agent_art[a]
            P = np.asarray(tr.position, dtype=float)
            trail.set_data(P[: i + 1, 0], P[: i + 1, 1])
            disc.center = tuple(P[i, :2])
            k = C.critical_obstacle(tr, int(i))
            pieces = _cone_pieces(tr, int(i), k) if k is not None else None
            for art in (trail, disc):
                ax.draw_artist(art)
            if pieces is not None:
                oname = tr.obstacle_names[k] if k < len(tr.obstacle_names) else f"obstacle {k}"
                hmins.append(f"{tr.name}→{oname}: h={float(np.asarray(tr.h)[i, k]):+.3f}")
                if pieces["poly"] is not None:
                    cone.set_xy(pieces["poly"])
                    ax.draw_artist(cone)
                ring.center, ring.radius = tuple(pieces["center"]), pieces["r"]
                ax.draw_artist(ring)
                if pieces["arrow"] is not None:
                    colr = "tab:red" if pieces["inside"] else "tab:green"
                    tip = pieces["apex"] + pieces["arrow"]
                    arrow.set_data([pieces["apex"][0], tip[0]], [pieces["apex"][1], tip[1]])
                    head.set_data([tip[0]], [tip[1]])
                    arrow.set_color(colr)
                    head.set_color(colr)
                    ax.draw_artist(arrow)
                    ax.draw_artist(head)
        text.set_text(f"t = {float(np.asarray(result.agents[0].t)[i]):.2f} s   " + "  ".join(hmins))
        ax.draw_artist(text)
        canvas.blit(fig.bbox)
        frames.append(np.asarray(canvas.buffer_rgba())[..., :3].copy())
    plt.close(fig)

    _write_frames(frames, out, fps)
    if also_mp4 and out.suffix.lower() != ".mp4" and mp4_available():
        _write_frames(frames, out.with_suffix(".mp4"), fps)
    return out


def _write_frames(frames: list, out: Path, fps: int) -> None:
    """Encode RGB frames as MP4 (imageio-ffmpeg) or GIF (Pillow, one palette for the clip), atomically."""
    with atomic_path(out) as tmp:  # the clip appears whole or not at all
        _encode_frames(frames, tmp, fps)


def _encode_frames(frames: list, out: Path, fps: int) -> None:
    if out.suffix.lower() == ".mp4":
        import imageio.v2 as iio

        with iio.get_writer(out, fps=int(fps), codec="libx264", macro_block_size=16) as writer:
            for fr in frames:
                writer.append_data(fr)
    else:
        from PIL import Image

        # one palette for the whole clip, built from a few frames (fast, no flicker)
        sample = np.concatenate([frames[k] for k in sorted({0, len(frames) // 2, len(frames) - 1})], axis=0)
        palette = Image.fromarray(sample).quantize(colors=255, method=Image.Quantize.FASTOCTREE)
        images = [Image.fromarray(fr).quantize(palette=palette, dither=Image.Dither.NONE) for fr in frames]
        images[0].save(out, save_all=True, append_images=images[1:], duration=int(round(1000 / fps)), loop=0)
