"""Tests of the MuJoCo render hook, the MP4 videos and the physics section of ``c3bf paper``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

pytest.importorskip("mujoco", reason="mujoco is not installed (extra 'physics')")

from c3bf.sim import simulate  # noqa: E402
from c3bf.sim.plants import mujoco as mj_plant  # noqa: E402


def test_render_hook_sees_every_period_and_changes_nothing():
    calls = []

    def hook(plant):
        calls.append((plant.time, plant.mj_data.qpos.copy()))

    base = simulate("unicycle_crossing", duration=1.0, plant="mujoco")
    mj_plant.STEP_HOOKS.append(hook)
    try:
        hooked = simulate("unicycle_crossing", duration=1.0, plant="mujoco")
    finally:
        mj_plant.STEP_HOOKS.remove(hook)
    assert np.array_equal(base.agents[0].x, hooked.agents[0].x)
    assert len(calls) == len(hooked.t)  # the reset and every control period
    np.testing.assert_allclose([c[0] for c in calls], hooked.t, atol=1e-12)


def test_without_offscreen_gl_there_is_no_video_and_one_line(tmp_path, monkeypatch):
    from c3bf.viz import physics_video

    monkeypatch.setattr(physics_video, "_AVAILABLE", (False, "no offscreen OpenGL for MuJoCo (test)"))
    res, video, msg = physics_video.record_mp4("unicycle_crossing", tmp_path / "v.mp4", duration=0.5)
    assert video is None and msg == "no offscreen OpenGL for MuJoCo (test)" and "\n" not in msg
    assert not (tmp_path / "v.mp4").exists() and res.meta["plant"] == "mujoco"


def test_record_mp4_refuses_other_suffixes(tmp_path):
    from c3bf.errors import C3BFInputError
    from c3bf.viz.physics_video import record_mp4

    with pytest.raises(C3BFInputError, match="expected a .mp4 file name"):
        record_mp4("unicycle_crossing", tmp_path / "v.gif")


_PROBE = textwrap.dedent("""
    import json, sys
    from c3bf.viz.physics_video import render_available, record_mp4
    ok, why = render_available()
    if not ok:
        print(json.dumps({"ok": False, "why": why})); sys.exit(0)
    res, video, msg = record_mp4("quadrotor_pole", sys.argv[1], duration=1.0)
    import imageio.v2 as imageio
    frames = [f for f in imageio.get_reader(sys.argv[1])]
    print(json.dumps({"ok": True, "frames": len(frames), "shape": list(frames[0].shape),
                      "periods": len(res.t), "std": float(frames[0].std())}))
""")


def test_mp4_of_a_mujoco_run(tmp_path):
    """In a fresh interpreter (MuJoCo picks its GL backend when it is first imported)."""
    pytest.importorskip("imageio_ffmpeg", reason="imageio-ffmpeg is not installed (extra 'viz')")
    path = tmp_path / "q.mp4"
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    src = os.path.join(os.path.dirname(__file__), "..", "src")
    env["PYTHONPATH"] = os.pathsep.join([os.path.abspath(src), env.get("PYTHONPATH", "")])
    out = subprocess.run([sys.executable, "-c", _PROBE, str(path)], capture_output=True, text=True, env=env,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    info = json.loads(out.stdout.strip().splitlines()[-1])
    if not info["ok"]:
        pytest.skip(f"no offscreen OpenGL here: {info['why']}")
    assert info["frames"] == info["periods"]  # one frame per control period (1 s at 100 Hz, under max_frames)
    assert info["shape"] == [320, 480, 3] and info["std"] > 1.0  # a picture, not a blank frame


def test_paper_physics_section(tmp_path, monkeypatch):
    from c3bf import paper
    from c3bf.viz import physics_video

    monkeypatch.setattr(paper, "PHYSICS_QUICK_DURATION", 1.0)
    monkeypatch.setattr(physics_video, "_AVAILABLE", (False, "no offscreen OpenGL for MuJoCo (test)"))
    assert paper._physics_section(tmp_path, True, ["unicycle_turning"]) is None  # none of the physics scenarios
    md = paper._physics_section(tmp_path, True, ["quadrotor_pole", "unicycle_turning"])
    assert "| quadrotor_pole | c3bf-projection | no |" in md
    assert "No video: no offscreen OpenGL for MuJoCo (test)" in md
    m = json.loads((tmp_path / "physics" / "quadrotor_pole" / "physics_metrics.json").read_text())
    assert m["plant"] == "mujoco" and m["contacts"]["robot"]["agree"]
    pytest.importorskip("matplotlib", reason="matplotlib is not installed (extra 'viz')")
    assert (tmp_path / "physics" / "quadrotor_pole" / "trajectory.png").stat().st_size > 5000
    assert "![quadrotor_pole on MuJoCo](physics/quadrotor_pole/trajectory.png)" in md
