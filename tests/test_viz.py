"""Tests of c3bf.viz: pictures are valid and not blank, the cone uses the enforced radius, reports are complete."""

from __future__ import annotations

import re
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import c3bf
from c3bf.errors import C3BFInputError
from c3bf.sim.result import AgentTrace, SimResult

pytest.importorskip("matplotlib")
PIL_Image = pytest.importorskip("PIL.Image")

from c3bf.viz import (  # noqa: E402
    animate,
    cone_polygon,
    cone_tangent_points,
    in_cone,
    mp4_available,
    plot_3d,
    plot_run,
    plot_timeseries,
    plot_trajectory,
    write_report,
)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


# ------------------------------------------------------------------ fixtures
def _trace_arrays(P, V, obstacles, centers, robot_radius, r_extra=0.0):
    """h, r, rel_p, rel_v, clearance of a hand-made trace (C3BF formula, notes section 1)."""
    T = len(P)
    r = np.array([[ob.enclosing_radius(robot_radius, projected=True) + r_extra for ob in obstacles]] * T)
    rel_p = centers - P[:, None, :]
    rel_v = np.array([ob.velocity for ob in obstacles])[None] - V[:, None, :]
    s2 = np.einsum("tkd,tkd->tk", rel_p, rel_p) - r**2
    h = np.einsum("tkd,tkd->tk", rel_p, rel_v) + np.linalg.norm(rel_v, axis=2) * np.sqrt(np.maximum(s2, 0.0))
    cl = np.array(
        [[ob.moved_to(centers[i, k]).clearance(P[i], robot_radius) for k, ob in enumerate(obstacles)] for i in range(T)]
    )
    return r, rel_p, rel_v, h, cl


def unicycle_result(T: int = 81, r_extra: float = 0.0) -> SimResult:
    """A unicycle swerving past a static circle, with an ellipse crossing behind."""
    t = np.linspace(0.0, 8.0, T)
    x = 0.5 * t
    y = 0.45 * np.exp(-(((x - 2.0) / 0.7) ** 2))
    dx, dy = np.gradient(x, t), np.gradient(y, t)
    th = np.arctan2(dy, dx)
    v = np.hypot(dx, dy)
    om = np.gradient(np.unwrap(th), t)
    l, rad = 0.05, 0.105
    P = np.column_stack([x + l * np.cos(th), y + l * np.sin(th)])
    V = np.gradient(P, t, axis=0)
    obstacles = [
        c3bf.Obstacle([2.0, 0.0], radius=0.25, name="post"),
        c3bf.Obstacle([3.2, -1.5], velocity=[0.0, 0.15], axes=[0.3, 0.15], name="cart"),
    ]
    centers = np.stack([np.array([ob.center + ob.velocity * ti for ob in obstacles]) for ti in t])
    r, rel_p, rel_v, h, cl = _trace_arrays(P, V, obstacles, centers, rad, r_extra)
    status = np.array(["optimal"] * T, dtype="<U12")
    status[T // 2] = "infeasible"
    ag = AgentTrace(
        name="robot", model="unicycle", barrier="c3bf", robot_radius=rad, t=t,
        x=np.column_stack([x, y, th, v, om]), u=np.column_stack([np.gradient(v, t), np.gradient(om, t)]),
        u_ref=np.column_stack([np.full(T, 0.05), np.zeros(T)]), position=P, h=h, r=r, rel_p=rel_p, rel_v=rel_v,
        clearance=cl, status=status, filter_time_s=np.full(T, 2e-5), slack=np.zeros(T),
        goal=np.array([4.0, 0.0]), obstacle_names=["post", "cart"],
    )
    return SimResult(scenario="unicycle-pass", t=t, agents=[ag], obstacle_centers=centers, obstacles=obstacles,
                     dt=0.01, control_dt=float(t[1] - t[0]))


def point3d_result(T: int = 61) -> SimResult:
    """A point mass hopping over a sphere, past an ellipsoid and an unbounded vertical cylinder."""
    t = np.linspace(0.0, 6.0, T)
    x = 0.6 * t
    P = np.column_stack([x, 0.1 * np.sin(t), 1.0 + 0.6 * np.exp(-(((x - 1.8) / 0.5) ** 2))])
    V = np.gradient(P, t, axis=0)
    obstacles = [
        c3bf.Obstacle([1.8, 0.0, 0.9], radius=0.3, name="ball"),
        c3bf.Obstacle([2.8, 0.6, 1.0], axes=[0.2, 0.3, 0.4], velocity=[0.0, -0.05, 0.0], name="egg"),
        c3bf.Obstacle([0.9, -0.5, 0.0], radius=0.15, axis=[0, 0, 1], name="pole"),
    ]
    centers = np.stack([np.array([ob.center + ob.velocity * ti for ob in obstacles]) for ti in t])
    r, rel_p, rel_v, h, cl = _trace_arrays(P, V, obstacles, centers, 0.07)
    ag = AgentTrace(
        name="drone", model="point3d", barrier="c3bf", robot_radius=0.07, t=t, x=np.column_stack([P, V]),
        u=np.gradient(V, t, axis=0), u_ref=0.5 * np.gradient(V, t, axis=0), position=P, h=h, r=r, rel_p=rel_p,
        rel_v=rel_v, clearance=cl, status=np.array(["optimal"] * T), filter_time_s=np.full(T, 2e-5),
        slack=np.zeros(T), goal=np.array([3.6, 0.0, 1.0]), obstacle_names=["ball", "egg", "pole"],
    )
    return SimResult(scenario="point3d-hop", t=t, agents=[ag], obstacle_centers=centers, obstacles=obstacles,
                     dt=0.01, control_dt=float(t[1] - t[0]))


def assert_valid_image(path: Path, magic: bytes, min_kb: float = 5.0) -> None:
    """The file exists, starts with ``magic``, is not tiny, and is not a blank canvas."""
    assert path.exists(), path
    data = path.read_bytes()
    assert data[: len(magic)] == magic, f"{path}: bad magic {data[:8]!r}"
    assert len(data) > min_kb * 1024, f"{path}: only {len(data)} bytes"
    img = np.asarray(PIL_Image.open(path).convert("RGB"), dtype=float)
    assert img.std() > 10.0, f"{path}: looks blank (pixel std {img.std():.2f})"
    # something other than white/grey: coloured pixels (paths, cones, lines) exist
    sat = img.max(axis=2) - img.min(axis=2)
    assert (sat > 60).mean() > 1e-3, f"{path}: no coloured content"


# ------------------------------------------------------------- cone geometry
@pytest.mark.parametrize("d", [2, 3])
def test_cone_tangent_points_geometry(d):
    rng = np.random.default_rng(3 + d)
    for _ in range(200):
        apex = rng.normal(size=d) * 3
        center = rng.normal(size=d) * 3
        r = rng.uniform(0.05, 1.0)
        dist = np.linalg.norm(center - apex)
        res = cone_tangent_points(apex, center, r)
        if dist <= r:
            assert res is None
            continue
        s = np.sqrt(dist**2 - r**2)
        t_plus, t_minus = res
        assert not np.allclose(t_plus, t_minus)
        for T_ in (t_plus, t_minus):
            assert np.linalg.norm(T_ - center) == pytest.approx(r, rel=1e-9, abs=1e-12)  # on the r-circle
            assert (T_ - apex) @ (T_ - center) == pytest.approx(0.0, abs=1e-9 * dist**2)  # tangent ⟂ radius
            assert np.linalg.norm(T_ - apex) == pytest.approx(s, rel=1e-9)  # tangent length s
        # symmetric about the axis p
        p_hat = (center - apex) / dist
        assert (t_plus - apex) @ p_hat == pytest.approx((t_minus - apex) @ p_hat, rel=1e-9)


def test_cone_tangent_points_inside_and_bad_input():
    assert cone_tangent_points([0, 0], [0.1, 0], 0.5) is None
    with pytest.raises(C3BFInputError, match="r"):
        cone_tangent_points([0, 0], [1, 0], 0.0)
    with pytest.raises(C3BFInputError, match="center"):
        cone_tangent_points([0, 0], [1, 0, 0], 0.3)
    with pytest.raises(C3BFInputError, match="finite"):
        cone_tangent_points([np.nan, 0], [1, 0], 0.3)


def test_in_cone_matches_sign_of_c3bf_h():
    rng = np.random.default_rng(0)
    for _ in range(300):
        p = rng.normal(size=2) * 2
        v = rng.normal(size=2)
        r = 0.3
        if p @ p <= r * r:
            continue
        h = p @ v + np.linalg.norm(v) * np.sqrt(p @ p - r * r)
        if abs(h) > 1e-9:
            assert in_cone(p, v, r) == (h < 0)


def _captured_figures(monkeypatch):
    """Keep every figure saved through Figure.savefig, to inspect the artists drawn."""
    from matplotlib.figure import Figure

    figs = []
    orig = Figure.savefig

    def grab(self, *args, **kwargs):
        figs.append(self)
        return orig(self, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", grab)
    return figs


def test_trajectory_cone_uses_enforced_radius(tmp_path, monkeypatch):
    """The dashed circle and the cone edges use trace.r, not a radius re-derived from the obstacle."""
    from matplotlib.patches import Circle, Polygon

    res = unicycle_result(r_extra=0.123)  # enforced r differs from any enclosing radius
    tr = res.agents[0]
    figs = _captured_figures(monkeypatch)
    times = [1.0, 3.0]
    plot_trajectory(res, tmp_path / "traj.png", cone_times=times)
    ax = figs[-1].axes[0]
    assert any(
        len(ln.get_xdata()) == len(tr.t) and np.allclose(ln.get_xdata(), tr.position[:, 0])
        and np.allclose(ln.get_ydata(), tr.position[:, 1]) for ln in ax.get_lines()
    ), "the path of the vehicle point is not drawn"
    assert ax.get_xlabel() == "x [m]" and ax.get_ylabel() == "y [m]" and ax.get_aspect() == 1.0
    assert res.scenario in ax.get_title() and tr.barrier in ax.get_title()
    dashed = [p for p in ax.patches if isinstance(p, Circle) and p.get_linestyle() == "--"]
    assert len(dashed) == len(times)
    idx = [int(np.argmin(np.abs(tr.t - ti))) for ti in times]
    for i in idx:
        k = int(np.argmin(tr.h[i]))
        center = tr.position[i] + tr.rel_p[i, k]
        match = [c for c in dashed if np.allclose(c.center, center, atol=1e-9)]
        assert match, f"no dashed circle at the obstacle centre p_v + rel_p at t={tr.t[i]}"
        assert match[0].radius == pytest.approx(tr.r[i, k], rel=1e-12)
        # the cone polygon: apex at p_v, both edges at distance r from the centre (tangent lines)
        cones = [p for p in ax.patches if isinstance(p, Polygon) and np.allclose(p.get_xy()[0], tr.position[i])]
        assert cones, "no cone with its apex at the vehicle point"
        xy = cones[0].get_xy()
        for edge_end in xy[1:3]:
            e = (edge_end - xy[0]) / np.linalg.norm(edge_end - xy[0])
            q = center - xy[0]
            dist_line = abs(q[0] * e[1] - q[1] * e[0])
            assert dist_line == pytest.approx(tr.r[i, k], rel=1e-9)


def test_cone_polygon_apex_and_tangents():
    poly = cone_polygon([0.0, 0.0], [2.0, 0.0], 0.5)
    assert np.allclose(poly[0], [0, 0])
    half = np.arcsin(0.5 / 2.0)
    for q in poly[1:]:
        assert abs(np.arctan2(q[1], q[0])) == pytest.approx(half, rel=1e-9)
    assert cone_polygon([0.0, 0.0], [0.2, 0.0], 0.5) is None


# ------------------------------------------------------------------ pictures
def test_plot_trajectory_and_timeseries_png(tmp_path):
    res = unicycle_result()
    p1 = plot_trajectory(res, tmp_path / "a" / "trajectory.png")
    p2 = plot_timeseries(res, tmp_path / "timeseries.png")
    assert p1 == tmp_path / "a" / "trajectory.png"
    assert_valid_image(p1, PNG_MAGIC, 20)
    assert_valid_image(p2, PNG_MAGIC, 20)


def test_timeseries_panels_named_after_model_inputs(tmp_path, monkeypatch):
    figs = _captured_figures(monkeypatch)
    plot_timeseries(unicycle_result(), tmp_path / "ts.png")
    labels = [ax.get_ylabel() for ax in figs[-1].axes if ax.get_visible()]
    for name in c3bf.make_model("unicycle").input_names:
        assert any(lab.startswith(name + " [") for lab in labels), (name, labels)
    assert "clearance [m]" in labels and "speed [m/s]" in labels
    assert any(lab.startswith("h [") for lab in labels)


def test_plot_3d_png_and_top_view(tmp_path):
    res = point3d_result()
    assert_valid_image(plot_3d(res, tmp_path / "3d.png"), PNG_MAGIC, 20)
    assert_valid_image(plot_trajectory(res, tmp_path / "top.png"), PNG_MAGIC, 20)


def test_plot_3d_rejects_planar_and_bad_paths(tmp_path):
    with pytest.raises(C3BFInputError, match="3D"):
        plot_3d(unicycle_result(), tmp_path / "x.png")
    with pytest.raises(C3BFInputError, match=r"\.png"):
        plot_trajectory(unicycle_result(), tmp_path / "x.jpg")
    with pytest.raises(C3BFInputError, match="SimResult"):
        plot_timeseries({"not": "a result"}, tmp_path / "x.png")


def test_animate_gif(tmp_path):
    res = unicycle_result(T=81)
    out = animate(res, tmp_path / "anim.gif", fps=10, max_frames=25)
    assert_valid_image(out, b"GIF89a", 20)
    im = PIL_Image.open(out)
    assert im.n_frames == 25
    first = np.asarray(im.convert("RGB"), dtype=float)
    im.seek(im.n_frames - 1)
    last = np.asarray(im.convert("RGB"), dtype=float)
    assert np.abs(first - last).mean() > 0.5, "frames do not change: nothing moves"


def test_animate_mp4_or_gif_fallback(tmp_path):
    res = unicycle_result(T=31)
    if mp4_available():
        out = animate(res, tmp_path / "anim.mp4", max_frames=10)
        assert out.suffix == ".mp4" and out.read_bytes()[4:8] == b"ftyp"
    else:
        with pytest.warns(UserWarning, match="imageio-ffmpeg"):
            out = animate(res, tmp_path / "anim.mp4", max_frames=10)
        assert out == tmp_path / "anim.gif"
        assert out.read_bytes()[:6] == b"GIF89a"


def test_plot_run_file_sets(tmp_path):
    p2 = plot_run(unicycle_result(), tmp_path / "u")
    assert [p.name for p in p2] == ["trajectory.png", "timeseries.png"]
    p3 = plot_run(point3d_result(T=31), tmp_path / "p", animate=True)
    expected = ["trajectory.png", "timeseries.png", "3d.png", "animation.gif"]
    if mp4_available():  # the viz extra brings imageio-ffmpeg: the same frames as MP4 too
        expected.append("animation.mp4")
        assert (tmp_path / "p" / "animation.mp4").read_bytes()[4:8] == b"ftyp"
    assert [p.name for p in p3] == expected
    for p in p3:
        assert p.exists() and p.stat().st_size > 5000


def test_plot_run_on_simulated_scenario(tmp_path):
    from c3bf.sim import simulate

    res = simulate("unicycle_overtaking", duration=6.0)
    for p in plot_run(res, tmp_path):
        assert_valid_image(p, PNG_MAGIC, 20)


def test_viz_import_is_lazy_and_core_does_not_import_viz():
    code = (
        "import sys, c3bf, c3bf.sim, c3bf.filter, c3bf.geometry;"
        "assert 'c3bf.viz' not in sys.modules, 'core imported viz';"
        "assert 'matplotlib' not in sys.modules, 'core imported matplotlib';"
        "import c3bf.viz;"
        "assert 'matplotlib' not in sys.modules, 'c3bf.viz imported matplotlib at import time'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


# -------------------------------------------------------------------- report
def _entries(tmp_path: Path) -> list[dict]:
    res = unicycle_result(T=41)
    img_dir = tmp_path / "runs" / "unicycle-pass"
    plot_run(res, img_dir / "c3bf")
    plot_run(res, img_dir / "hocbf")
    base = {"collided": False, "min_clearance_m": 0.02, "min_h": -0.01, "reached_goal": True,
            "time_to_goal_s": 7.5, "infeasible_steps": 0, "filter_time_us": {"median": 8.3, "p95": 12.0}}
    return [
        {"scenario": "unicycle-pass", "description": "swerve <past> a post & a cart", "barrier": "c3bf",
         "metrics": base, "images": ["runs/unicycle-pass/c3bf/trajectory.png",
                                     "runs/unicycle-pass/c3bf/timeseries.png"],
         "expect": {"collided": False, "min_clearance_m": [0.0, None]}},
        {"scenario": "unicycle-pass", "barrier": "hocbf", "metrics": {**base, "collided": True,
                                                                       "min_clearance_m": -0.1},
         "images": [str(img_dir / "hocbf" / "trajectory.png")],  # absolute: made relative
         "expect": {"collided": False, "min_clearance_m": {"min": 0.0}}},
        {"scenario": "x<script>alert(1)</script>|pipe", "barrier": "none", "metrics": {"collided": True},
         "images": [], "expect": None},
    ]


def test_report_contains_every_entry_and_existing_images(tmp_path):
    entries = _entries(tmp_path)
    out = tmp_path
    md_path = write_report(entries, out, title="Test <report>",
                           extra_sections=[("Validity", "| model | ok |\n|---|---|\n| unicycle | **yes** |\n")])
    assert md_path == out / "report.md"
    md = md_path.read_text()
    html_text = (out / "report.html").read_text()
    for e in entries:
        assert e["scenario"] in md
        assert e["barrier"] in md
    md_imgs = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    html_imgs = re.findall(r'<img src="([^"]+)"', html_text)
    assert len(md_imgs) == len(html_imgs) == 3
    for src in md_imgs + html_imgs:
        assert not Path(src).is_absolute()
        assert (out / src).exists(), src
    # metrics table: preferred columns, flattened median, expectation verdicts
    assert "filter_time_us_median" in md and "8.3" in md
    assert "| unicycle-pass | c3bf |" in md
    rows = {line.split("|")[2].strip(): line for line in md.splitlines() if line.startswith("| unicycle-pass")}
    assert "met" in rows["c3bf"] and "NOT met" not in rows["c3bf"]
    assert "NOT met" in rows["hocbf"] and "min_clearance_m" in rows["hocbf"]
    # extra section rendered as a table in HTML
    assert "<h2>Validity</h2>" in html_text and "<strong>yes</strong>" in html_text


def test_report_escapes_html_and_markdown(tmp_path):
    entries = _entries(tmp_path)
    write_report(entries, tmp_path, title="T", extra_sections=[("<b>x</b>", "<img src=x onerror=alert(1)>")])
    html_text = (tmp_path / "report.html").read_text()
    assert "<script>" not in html_text and "&lt;script&gt;" in html_text
    assert "<img src=x" not in html_text and "&lt;b&gt;x&lt;/b&gt;" in html_text
    assert "swerve &lt;past&gt; a post &amp; a cart" in html_text
    md = (tmp_path / "report.md").read_text()
    assert "x<script>alert(1)</script>\\|pipe" in md  # the pipe cannot break the table


def test_report_intro_sections_come_before_the_table(tmp_path):
    entries = _entries(tmp_path)
    write_report(entries, tmp_path, title="T", intro_sections=[("Summary", "| a | b |\n|---|---|\n| 1 | 2 |")],
                 extra_sections=[("Later", "text")])
    for name in ("report.md", "report.html"):
        text = (tmp_path / name).read_text()
        assert text.index("Summary") < text.index("Metrics") < text.index("Later")
    with pytest.raises(C3BFInputError, match="intro_sections"):
        write_report(entries, tmp_path, intro_sections=[("only title",)])


def test_report_behavioural_expectations_from_simulation(tmp_path):
    from c3bf.sim import simulate
    from c3bf.sim.metrics import compute_metrics

    res = simulate("unicycle_overtaking", duration=6.0)
    m = compute_metrics(res)
    write_report([{"scenario": "ov", "barrier": "c3bf", "metrics": m, "images": [],
                   "expect": {"no_such_metric_or_behaviour": True, "collided": True}}], tmp_path)
    md = (tmp_path / "report.md").read_text()
    row = next(line for line in md.splitlines() if line.startswith("| ov |"))
    assert "NOT met" in row and "collided" in row


def test_report_rejects_bad_entries(tmp_path):
    with pytest.raises(C3BFInputError, match="scenario"):
        write_report([{"barrier": "c3bf", "metrics": {}}], tmp_path)
    with pytest.raises(C3BFInputError, match="images"):
        write_report([{"scenario": "s", "barrier": "b", "metrics": {}, "images": "a.png"}], tmp_path)
    with pytest.raises(C3BFInputError, match="extra_sections"):
        write_report([], tmp_path, extra_sections=[("only title",)])
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        write_report([{"scenario": "s", "barrier": "b", "metrics": {}, "images": ["missing.png"]}], tmp_path)
    assert any("does not exist" in str(w.message) for w in rec)


def test_two_agents_and_unfiltered_nan_traces(tmp_path):
    """Several agents (one unfiltered, with NaN h/r) are drawn without errors."""
    import dataclasses

    res = unicycle_result(T=41)
    a0 = res.agents[0]
    a1 = dataclasses.replace(a0, name="other", barrier="none", position=a0.position[::-1] + [0.0, 0.6],
                             h=np.full_like(a0.h, np.nan), r=np.full_like(a0.r, np.nan))
    res.agents.append(a1)
    for p in plot_run(res, tmp_path, animate=False):
        assert_valid_image(p, PNG_MAGIC, 20)
    assert_valid_image(animate(res, tmp_path / "a.gif", max_frames=12), b"GIF89a", 10)


@pytest.mark.parametrize("goal", [True, False])
def test_trajectory_legend_lists_goal_only_when_a_goal_is_drawn(tmp_path, monkeypatch, goal):
    """A cruise without a goal (the overtaking scenarios) draws no star, so the legend has no 'goal' entry."""
    import dataclasses

    res = unicycle_result()
    if not goal:
        res = dataclasses.replace(res, agents=[dataclasses.replace(a, goal=None) for a in res.agents])
    figs = _captured_figures(monkeypatch)
    plot_trajectory(res, tmp_path / "traj.png")
    ax = figs[-1].axes[0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    stars = [ln for ln in ax.get_lines() if ln.get_marker() == "*"]
    assert ("goal" in labels) == goal == bool(stars)
