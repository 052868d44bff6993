"""Offscreen MP4 rendering of robot clips: a lit checker floor, a camera that follows the pelvis, and an
optional reference drawn as a translucent ghost (MuJoCo's renderer; ffmpeg from the imageio-ffmpeg wheel).

The OpenGL backend is the one `holodata.render.offscreen` finds working here (EGL or OSMesa without a display).
"""

from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path

import mujoco
import numpy as np

from holodata.core.errors import HoloError
from holodata.core.files import atomic_write
from holodata.core.robot import RobotSpec, g1
from holodata.render import offscreen

# Floor squares of 0.5 m (one checker texture, 2x2 squares, per metre), light enough to see feet and shadows.
FLOOR_RGB = ((0.82, 0.84, 0.86), (0.62, 0.65, 0.70))
GHOST_RGBA = (0.25, 0.55, 1.0, 0.35)  # the reference: translucent blue over the robot's own colours
CAMERA = {"distance": 2.8, "elevation": -18.0, "azimuth": 135.0}
# The camera's look-at point follows the pelvis with this time constant (s), so gait bounce does not shake it.
FOLLOW_TAU_S = 0.3


def scene_model(spec: RobotSpec | None = None, width: int = 320, height: int = 240) -> mujoco.MjModel:
    """The robot's MJCF with a visual-only checker floor, a sky, a shadow-casting sun and a bright headlight."""
    spec = spec or g1()
    mj = mujoco.MjSpec.from_file(str(spec.xml_path))
    mj.add_texture(name="holo_sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
                   builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT, rgb1=[0.75, 0.85, 0.95], rgb2=[0.95, 0.97, 1.0],
                   width=64, height=64)
    mj.add_texture(name="holo_grid", type=mujoco.mjtTexture.mjTEXTURE_2D,
                   builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, rgb1=list(FLOOR_RGB[0]), rgb2=list(FLOOR_RGB[1]),
                   width=256, height=256)
    grid = mj.add_material(name="holo_grid", texrepeat=[1.0, 1.0], texuniform=True)
    grid.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "holo_grid"
    mj.worldbody.add_geom(name="holo_floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[50.0, 50.0, 0.05],
                          material="holo_grid", contype=0, conaffinity=0, group=0)
    # One shadow-casting sun, nearly overhead so that a foot's shadow meets the foot at contact, that moves
    # with the pelvis (its shadow map covers a few metres around the robot, so shadows stay sharp wherever
    # the clip goes). It replaces the MJCF's own lights, which would fill the shadows in.
    for light in list(mj.lights):
        mj.delete(light)
    mj.body(spec.body_names[0]).add_light(
        name="holo_sun", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, mode=mujoco.mjtCamLight.mjCAMLIGHT_TRACK,
        pos=[-0.5, -0.3, 3.0], dir=[0.15, 0.1, -1.0], diffuse=[0.5, 0.5, 0.5], specular=[0.1, 0.1, 0.1],
        castshadow=True)
    mj.stat.extent = 2.0  # metres the shadow map and the clip planes are scaled to (not the 100 m floor)
    mj.visual.map.shadowclip = 5.0  # the shadow map spans ±10 m around the robot
    mj.visual.headlight.ambient = [0.3, 0.3, 0.3]
    mj.visual.headlight.diffuse = [0.3, 0.3, 0.3]
    mj.visual.headlight.specular = [0.05, 0.05, 0.05]
    mj.visual.quality.shadowsize = 2048
    mj.visual.global_.offwidth = max(width, mj.visual.global_.offwidth)
    mj.visual.global_.offheight = max(height, mj.visual.global_.offheight)
    return mj.compile()


def render_frames(qpos: np.ndarray, fps: float, spec: RobotSpec | None = None, video_fps: float = 25.0,
                  width: int = 320, height: int = 240, ghost_qpos: np.ndarray | None = None,
                  backend: str | None = None) -> np.ndarray:
    """RGB frames (N, height, width, 3) uint8 of qpos (T, 36) sampled at `fps`, at `video_fps`.

    `ghost_qpos` (T, 36), e.g. the reference in an eval video, is drawn as a translucent ghost. `backend`:
    an OpenGL backend known to work (default: `offscreen.choose()`).
    """
    if backend is None:
        backend, why = offscreen.choose()
        if backend is None:
            raise HoloError(None, why)
    model = scene_model(spec, width, height)
    data = mujoco.MjData(model)
    ghost = mujoco.MjData(model) if ghost_qpos is not None else None
    idx = np.minimum((np.arange(0.0, qpos.shape[0] / fps, 1.0 / video_fps) * fps).astype(int), qpos.shape[0] - 1)
    ctx = offscreen.gl_context(backend, width, height)
    con = None
    try:
        con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, con)
        scene = mujoco.MjvScene(model, maxgeom=2 * model.ngeom + 100)
        option, perturb = mujoco.MjvOption(), mujoco.MjvPerturb()
        cam = mujoco.MjvCamera()
        cam.distance, cam.elevation, cam.azimuth = CAMERA["distance"], CAMERA["elevation"], CAMERA["azimuth"]
        rect = mujoco.MjrRect(0, 0, width, height)
        frames = np.empty((len(idx), height, width, 3), dtype=np.uint8)
        follow = 1.0 - np.exp(-1.0 / (video_fps * FOLLOW_TAU_S))
        lookat = np.asarray(qpos[idx[0], :3], dtype=np.float64)
        for n, t in enumerate(idx):
            data.qpos[:] = qpos[t]
            _place(model, data)
            lookat = lookat + follow * (data.qpos[:3] - lookat)
            cam.lookat[:] = lookat
            mujoco.mjv_updateScene(model, data, option, perturb, cam, mujoco.mjtCatBit.mjCAT_ALL, scene)
            if ghost is not None:
                ghost.qpos[:] = ghost_qpos[t]
                _place(model, ghost)
                first = scene.ngeom
                mujoco.mjv_addGeoms(model, ghost, option, perturb, mujoco.mjtCatBit.mjCAT_DYNAMIC, scene)
                for g in range(first, scene.ngeom):
                    scene.geoms[g].rgba[:] = GHOST_RGBA
            mujoco.mjr_render(rect, scene, con)
            mujoco.mjr_readPixels(frames[n], None, rect, con)
            frames[n] = frames[n, ::-1]  # OpenGL rows run bottom-up
    finally:
        if con is not None:
            con.free()
        ctx.free()
    return frames


def _place(model: mujoco.MjModel, data: mujoco.MjData) -> None:
    """Body poses from qpos, and the light that tracks the pelvis (mj_camlight needs the subtree centres)."""
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    mujoco.mj_camlight(model, data)


def render_qpos(qpos: np.ndarray, fps: float, out: str | os.PathLike, spec: RobotSpec | None = None,
                video_fps: float = 25.0, width: int = 320, height: int = 240,
                ghost_qpos: np.ndarray | None = None, backend: str | None = None) -> Path:
    """`render_frames` written to the MP4 `out` (H.264), atomically."""
    out = Path(out)
    try:
        frames = render_frames(qpos, fps, spec, video_fps, width, height, ghost_qpos, backend)
    except HoloError as e:
        raise HoloError(out, e.problem) from None
    write_mp4(frames, video_fps, out)
    return out


def write_mp4(frames: np.ndarray, fps: float, out: str | os.PathLike) -> Path:
    """RGB frames (N, H, W, 3) uint8 → an H.264 MP4 by ffmpeg; its failure (a full disk) is one line."""
    import imageio_ffmpeg

    out = Path(out)
    n, height, width, _ = frames.shape
    with atomic_write(out) as tmp:
        cmd = [imageio_ffmpeg.get_ffmpeg_exe(), "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24",
               "-s", f"{width}x{height}", "-r", f"{fps:g}", "-i", "-", "-an", "-c:v", "libx264", "-pix_fmt",
               "yuv420p", "-crf", "23", "-fflags", "+bitexact", "-f", "mp4", str(tmp)]
        run = subprocess.run(cmd, input=np.ascontiguousarray(frames).tobytes(), capture_output=True)
        if run.returncode != 0:
            lines = run.stderr.decode(errors="replace").strip().splitlines()
            why = lines[-1] if lines else signal.strsignal(-run.returncode) if run.returncode < 0 \
                else f"exit status {run.returncode}"
            raise OSError(f"ffmpeg: {why}")
    return out


def first_frame(path: str | os.PathLike) -> np.ndarray:
    """The first frame of a video file as RGB (H, W, 3) uint8 (ffmpeg from the imageio-ffmpeg wheel)."""
    import imageio_ffmpeg

    try:
        frames = imageio_ffmpeg.read_frames(str(path))
        meta = next(frames)
        frame = next(frames)
        frames.close()
    except (RuntimeError, OSError, StopIteration) as e:
        raise HoloError(path, f"not a readable video ({' '.join(str(e).split()) or 'no frames'})") from None
    width, height = meta["size"]
    return np.frombuffer(frame, dtype=np.uint8).reshape(height, width, 3)
