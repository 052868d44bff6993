"""Offscreen rendering: a backend found without a display or MUJOCO_GL, metrics kept and one warning where
none works, and frames a person can read (a lit checker floor, a camera on the pelvis, a translucent ghost)."""

from __future__ import annotations

import json

import imageio_ffmpeg
import numpy as np
import pyarrow.parquet as pq
import pytest

from holodata.formats.holonpz import write_holomotion_npz
from holodata.pack.writer import pack
from holodata.render.video import render_qpos
from tests.conftest import run_holo
from tests.helpers import standing_motion

HEADLESS = ("DISPLAY", "WAYLAND_DISPLAY", "MUJOCO_GL", "PYOPENGL_PLATFORM")
NO_BACKEND = {"MUJOCO_GL": "glfw"}  # GLFW needs a display, and HEADLESS takes it away
TABLES = ("clips.parquet", "clips.csv", "datasets.parquet", "datasets.csv", "summary.json")


@pytest.fixture(scope="module")
def db(tmp_path_factory):
    root = tmp_path_factory.mktemp("render")
    clip = write_holomotion_npz(root / "clips" / "stand.npz", standing_motion(frames=20))
    return pack([clip], root / "db").db_dir


def headless_backend_works() -> bool:
    from holodata.render import offscreen

    return any(offscreen.probe(b) is None for b in offscreen.candidates({}))


def warnings_in(stderr: str) -> list[str]:
    assert "Traceback" not in stderr, stderr
    return [line for line in stderr.splitlines() if line.startswith("warning:")]


def test_backends_are_tried_in_order_and_mujoco_gl_is_honoured():
    from holodata.render import offscreen

    assert offscreen.candidates({}) == ("egl", "osmesa")
    assert offscreen.candidates({"DISPLAY": ":0"}) == ("glfw", "egl", "osmesa")
    assert offscreen.candidates({"MUJOCO_GL": "osmesa", "DISPLAY": ":0"}) == ("osmesa",)
    assert offscreen.candidates({"MUJOCO_GL": "off"}) == ()
    assert offscreen.probe("vulkan") is not None


def test_eval_without_a_display_or_mujoco_gl_finds_a_backend_by_itself(db, tmp_path):
    out = tmp_path / "eval"
    res = run_holo("eval", "--policy", "pd-replay", "--motions", db, "--out", out, "--render", "all",
                   "--video-seconds", "0.1", unset=HEADLESS)
    assert res.returncode == 0, res.stderr
    assert all((out / name).is_file() for name in TABLES)
    video = pq.read_table(out / "clips.parquet").column("video").to_pylist()
    if headless_backend_works():
        assert warnings_in(res.stderr) == [] and (out / video[0]).stat().st_size > 1000
    else:
        assert len(warnings_in(res.stderr)) == 1 and video == [None]


def test_eval_without_any_working_backend_keeps_every_table_and_warns_once(db, tmp_path):
    out = tmp_path / "eval"
    res = run_holo("eval", "--policy", "pd-replay", "--motions", db, "--out", out, "--render", "all",
                   "--video-seconds", "0.1", unset=HEADLESS, env=NO_BACKEND)
    assert res.returncode == 0, res.stderr
    assert all((out / name).is_file() for name in TABLES)
    assert json.loads((out / "summary.json").read_text())["clips"] == 1
    [warning] = warnings_in(res.stderr)
    assert warning.startswith("warning: videos skipped: ") and "glfw" in warning
    assert pq.read_table(out / "clips.parquet").column("video").to_pylist() == [None]
    assert not (out / "videos").exists()


def test_validate_render_without_any_working_backend_reports_and_warns_once(db, tmp_path):
    clip = db.parent / "clips" / "stand.npz"
    video = tmp_path / "stand.mp4"
    res = run_holo("validate", clip, "--render", video, "--json", unset=HEADLESS, env=NO_BACKEND)
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout.strip().splitlines()[-1])[0]["ok"]
    [warning] = warnings_in(res.stderr)
    assert warning.startswith("warning: videos skipped: ")
    assert not video.exists()


def decoded(path) -> np.ndarray:
    """The MP4's frames (N, H, W, 3) uint8, as a player shows them."""
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    w, h = meta["size"]
    return np.stack([np.frombuffer(f, np.uint8).reshape(h, w, 3) for f in reader])


def test_frames_show_a_lit_checker_floor_a_camera_on_the_pelvis_and_a_translucent_ghost(tmp_path):
    stand = standing_motion(frames=2)
    here = decoded(render_qpos(stand.qpos(), stand.fps, tmp_path / "here.mp4"))[-1].astype(float)
    # The floor: the bottom rows beside the robot are lit (not the near-black of an unlit floor) and checkered.
    floor = np.r_[here[-40:, :100], here[-40:, -100:]]
    assert floor.mean() > 100 and floor.std() > 12
    # The camera follows the pelvis: 4 m further on (four checker periods), the frame looks the same.
    far = standing_motion(frames=2, x=4.0)
    there = decoded(render_qpos(far.qpos(), far.fps, tmp_path / "there.mp4"))[-1].astype(float)
    assert np.abs(there - here).mean() < 4.0
    # The reference, half a metre to the side, is a translucent blue ghost: blue where the robot is grey.
    ghost = stand.qpos().copy()
    ghost[:, 1] += 0.5
    both = decoded(render_qpos(stand.qpos(), stand.fps, tmp_path / "ghost.mp4", ghost_qpos=ghost))[-1]
    blue = lambda img: int(((img[..., 2] > img[..., 0] + 60) & (img[..., 2] > img[..., 1] + 20)).sum())  # noqa: E731
    assert blue(here) < 50 and blue(both.astype(float)) > 500
