"""MP4 videos of runs on the MuJoCo plant, rendered offscreen (``mujoco.Renderer``).

Offscreen rendering needs an OpenGL backend without a display: EGL (Mesa's
``libegl-mesa0``, or a GPU driver) or OSMesa (``libosmesa6``).  MuJoCo picks
it from the environment variable ``MUJOCO_GL`` when it is imported; this
module sets ``MUJOCO_GL=egl`` unless it is set already (importing it before
anything imports ``mujoco`` is what makes that work).  Where no backend
works, :func:`render_available` says why in one line and
:func:`record_mp4` returns no video (the callers then show the trajectory
plots only).

The frames come from the plant's render hook
(:data:`c3bf.sim.plants.mujoco.STEP_HOOKS`): after a reset and every control
period the recorder copies the robot's configuration and the obstacles'
places into its own ``MjData`` (the simulation's data is never touched),
computes the kinematics and renders a camera that follows the robot.  The MP4
is encoded by ``imageio-ffmpeg`` (extra ``viz``) and written atomically.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

from c3bf import _io  # noqa: E402
from c3bf.errors import C3BFInputError  # noqa: E402

__all__ = ["render_available", "record_mp4", "FrameRecorder"]

#: camera distance (m) and elevation (degrees) per model
_CAMERA = {"unicycle": (4.0, -80.0), "bicycle": (12.0, -75.0), "bicycle-steer": (9.0, -75.0), "quadrotor": (3.0, -30.0)}
_AVAILABLE: tuple[bool, str] | None = None


def render_available() -> tuple[bool, str]:
    """``(True, backend)`` if MuJoCo can render offscreen here (and imageio-ffmpeg can encode), else ``(False, why)``."""
    global _AVAILABLE
    if _AVAILABLE is not None:
        return _AVAILABLE
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        _AVAILABLE = (False, "MP4 needs imageio-ffmpeg (pip install 'c3bf[viz]')")
        return _AVAILABLE
    try:
        import mujoco

        m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom type="sphere" size="0.1"/></worldbody></mujoco>')
        r = mujoco.Renderer(m, 32, 32)
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        r.update_scene(d)
        r.render()
        r.close()
        _AVAILABLE = (True, os.environ.get("MUJOCO_GL", "default"))
    except Exception as exc:  # noqa: BLE001 - any failure means: no offscreen OpenGL here
        why = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        _AVAILABLE = (False, f"no offscreen OpenGL for MuJoCo (MUJOCO_GL={os.environ.get('MUJOCO_GL')}): {why}"[:200])
    return _AVAILABLE


class FrameRecorder:
    """A render hook: frames of the first MuJoCo plant it sees, every ``stride`` control periods.

    Parameters
    ----------
    width, height : int
        Frame size in pixels (multiples of 16 encode without resizing).
    stride : int
        Render every ``stride``-th call (a call is a reset or one control period).
    """

    def __init__(self, width: int = 480, height: int = 320, stride: int = 1) -> None:
        self.width, self.height, self.stride = int(width), int(height), max(1, int(stride))
        self.frames: list[Any] = []
        self._plant: Any = None
        self._calls = 0
        self._renderer: Any = None
        self._data: Any = None
        self._model: Any = None

    def __call__(self, plant: Any) -> None:
        if self._plant is None:
            self._plant = plant
        if plant is not self._plant:
            return
        k = self._calls
        self._calls += 1
        if k % self.stride:
            return
        import mujoco

        from c3bf.sim.plants.scenes import ROBOT_BODY

        m, d = plant.mj_model, plant.mj_data
        if self._model is not m:
            if self._renderer is not None:
                self._renderer.close()
            self._model = m
            # brighter headlight: visual settings only, the physics never reads them
            m.vis.headlight.ambient[:] = (0.45, 0.45, 0.45)
            m.vis.headlight.diffuse[:] = (0.7, 0.7, 0.7)
            self._renderer = mujoco.Renderer(m, self.height, self.width)
            self._data = mujoco.MjData(m)
            self._body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, ROBOT_BODY)
            dist, elev = _CAMERA.get(plant.model.name, (3.0, -50.0))
            self._cam = mujoco.MjvCamera()
            self._cam.distance, self._cam.elevation, self._cam.azimuth = dist, elev, 90.0
        v = self._data
        v.qpos[:] = d.qpos
        v.mocap_pos[:] = d.mocap_pos
        v.mocap_quat[:] = d.mocap_quat
        mujoco.mj_kinematics(m, v)
        self._cam.lookat[:] = v.xpos[self._body]
        self._renderer.update_scene(v, camera=self._cam)
        self.frames.append(self._renderer.render().copy())

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def record_mp4(scenario: Any, path: str | Path, *, barrier: str | None = None, duration: float | None = None,
               fps: float | None = None, max_frames: int = 300, width: int = 480, height: int = 320,
               realism: Any = None) -> tuple[Any, Path | None, str]:
    """Simulate ``scenario`` on the MuJoCo plant and write an MP4 of it.

    Parameters
    ----------
    scenario : Scenario or str
        As for :func:`c3bf.sim.simulate`.
    path : path
        The ``.mp4`` to write (atomically).
    barrier, duration, realism
        As for :func:`c3bf.sim.simulate`.
    fps : float, optional
        Frames per second of the video; default: real time.
    max_frames : int
        At most about this many frames (every ``ceil(periods / max_frames)``-th period).

    Returns
    -------
    (SimResult, Path or None, str)
        The run, the video (``None`` when no offscreen OpenGL or encoder is
        available) and a one-line message saying what was written or why not.
    """
    from c3bf.sim import simulate
    from c3bf.sim.plants.mujoco import STEP_HOOKS
    from c3bf.sim.engine import _as_scenario

    dest = Path(path)
    if dest.suffix.lower() != ".mp4":
        raise C3BFInputError(f"record_mp4 path: expected a .mp4 file name, got {str(dest)!r}")
    sc = _as_scenario(scenario)
    ok, why = render_available()
    if not ok:
        return simulate(sc, barrier, duration=duration, plant="mujoco", realism=realism), None, why
    T = sc.duration if duration is None else float(duration)
    periods = int(round(T * sc.control_rate))
    stride = max(1, math.ceil((periods + 1) / max(1, int(max_frames))))
    rec = FrameRecorder(width, height, stride)
    STEP_HOOKS.append(rec)
    try:
        res = simulate(sc, barrier, duration=duration, plant="mujoco", realism=realism)
    finally:
        STEP_HOOKS.remove(rec)
        rec.close()
    if not rec.frames:
        return res, None, "no frames were rendered"
    import imageio.v2 as imageio

    rate = float(fps) if fps is not None else sc.control_rate / stride
    with _io.atomic_path(dest) as tmp:
        imageio.mimwrite(tmp, rec.frames, format="FFMPEG", fps=rate, codec="libx264", macro_block_size=16,
                         quality=6, ffmpeg_log_level="error")
    return res, dest, f"wrote {dest} ({len(rec.frames)} frames, {rate:g} fps, MUJOCO_GL={os.environ.get('MUJOCO_GL')})"
