"""`holo view`: the G1 in headless Chromium on viser's page (its pixels differ from an empty scene, and another
frame gives another picture); bad input is one line and no server."""

from __future__ import annotations

import dataclasses
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import ROOT, run_holo
from tests.test_report import CHROMIUM, requires_chromium

viser = pytest.importorskip("viser", reason="viser not installed (pip install 'holo[view]'); holo view needs it")

# viser's page: the 3D canvas fills the window; its control panel sits top right and a notice about software
# WebGL top left. The robot stands in the middle, below both.
WINDOW = (900, 600)
CANVAS = (slice(200, 600), slice(0, 560))  # rows, columns


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


@pytest.fixture(scope="module")
def clip(tmp_path_factory) -> Path:
    """A standing G1 that squats and raises its arms over 50 frames."""
    from holodata.core.robot import g1
    from holodata.formats.holonpz import write_holomotion_npz
    from tests.helpers import standing_motion

    spec = g1()
    motion = standing_motion(50)
    dof = motion.dof_pos.copy()
    ramp = np.linspace(0.0, 1.0, 50)[:, None]
    for name, angle in (("left_knee_joint", 1.2), ("right_knee_joint", 1.2), ("left_shoulder_roll_joint", 1.4),
                        ("right_shoulder_roll_joint", -1.4)):
        dof[:, spec.joint_names.index(name)] = (ramp * angle)[:, 0]
    path = tmp_path_factory.mktemp("view") / "squat.npz"
    write_holomotion_npz(path, dataclasses.replace(motion, dof_pos=dof), spec)
    return path


def serving(args: list[str], port: int) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, *args], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not listening(port):
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() < deadline, "the viewer did not start within 120 s"
        time.sleep(0.5)
    return proc


def screenshot(port: int) -> np.ndarray:
    from matplotlib.image import imread

    with tempfile.TemporaryDirectory() as profile:
        shot = Path(profile) / "shot.png"
        # Software WebGL (SwiftShader): there is no GPU here.
        cmd = [CHROMIUM, "--headless", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
               "--disable-quic", "--no-first-run", "--disable-background-networking", "--disable-component-update",
               "--disable-sync", f"--user-data-dir={profile}", f"--window-size={WINDOW[0]},{WINDOW[1]}",
               "--virtual-time-budget=10000", f"--screenshot={shot}", f"http://127.0.0.1:{port}/"]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stderr[-2000:]
        return imread(shot)[..., :3][CANVAS]


def changed(a: np.ndarray, b: np.ndarray) -> float:
    """Share of pixels that differ clearly between two pictures."""
    return float(np.mean(np.abs(a - b).max(axis=-1) > 0.1))


# The viewer's scene without the robot: the same floor, seen from the same camera as the clip's frame 0.
EMPTY = """
import sys, time, viser
from holodata.formats.holonpz import read_holomotion_npz
from holodata.render.viewer import add_floor, look_at
pelvis = read_holomotion_npz(sys.argv[1]).qpos()[0, :3]
server = viser.ViserServer("127.0.0.1", int(sys.argv[2]), verbose=False)
add_floor(server)
server.on_client_connect(lambda client: look_at(client, pelvis))
time.sleep(600)
"""


@requires_chromium
def test_the_canvas_shows_the_robot_and_another_frame_moves_it(clip):
    shots = {}
    runs = {"empty": ["-c", EMPTY, str(clip)],
            "first": ["-m", "cli.app", "view", str(clip), "--frame", "0", "--port"],
            "last": ["-m", "cli.app", "view", str(clip), "--frame", "49", "--port"]}
    for name, args in runs.items():
        port = free_port()
        proc = serving([*args, str(port)], port)
        try:
            shots[name] = screenshot(port)
        finally:
            proc.terminate()
            proc.wait(timeout=30)
    # Measured here: the robot covers 3.4 % of the region, and frames 0 and 49 differ in 2.3 % of it.
    assert changed(shots["first"], shots["empty"]) > 0.01  # the robot is drawn
    assert changed(shots["last"], shots["first"]) > 0.005  # squatting with its arms up is another picture


def test_bad_input_is_one_line_and_starts_no_server(tmp_path, clip):
    port = free_port()
    (tmp_path / "bad.npz").write_text("not an npz")
    for args in ([tmp_path / "missing.npz"], [tmp_path / "bad.npz"]):
        done = run_holo("view", *args, "--port", port, timeout=120)
        assert done.returncode != 0 and done.stderr.strip().count("\n") == 0 and str(args[0]) in done.stderr
        assert not listening(port)
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", port))
        busy.listen()
        done = run_holo("view", clip, "--port", port, timeout=120)
    assert done.returncode != 0 and done.stderr.strip().count("\n") == 0 and f"127.0.0.1:{port}" in done.stderr
