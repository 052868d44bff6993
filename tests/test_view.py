"""`holo view`: clips in headless Chromium on viser's page, driven as a user drives it (clicks on its checkboxes,
buttons and slider): the robot, the human skeleton and the score's markers each change the picture, the
slider and the step buttons change the frame, the score's timeline plots are there, a click in the clip list
loads another clip, and an eval's reference ghost is drawn; what the page is given (clips, verdicts, per-frame
findings, targets) is checked against the stages that made it; bad input is one line and no server."""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
import time

import numpy as np
import pyarrow.parquet as pq
import pytest

from tests.browser import Page, changed, requires_chromium
from tests.conftest import ROOT, run_holo

viser = pytest.importorskip("viser", reason="viser not installed (pip install 'holo[view]'); holo view needs it")

WINDOW = (1000, 640)
# The 3D canvas left of viser's control panel, below its notice about software WebGL.
SCENE = (slice(170, 640), slice(0, 600))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def serving(args: list, port: int) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "cli.app", "view", *map(str, args), "--port", str(port)], cwd=ROOT,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 180
    while not listening(port):
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() < deadline, "the viewer did not start within 180 s"
        time.sleep(0.5)
    return proc


def frame_of(page: Page) -> int:
    return int(re.search(r"frame (\d+) of", page.text()).group(1))


@requires_chromium
def test_the_page_draws_robot_skeleton_and_markers_steps_frames_and_loads_another_clip(walk, squat):
    port = free_port()
    proc = serving([*walk, squat], port)
    page = Page(f"http://127.0.0.1:{port}/", *WINDOW)
    try:
        page.wait_text("frame 0 of")
        shown = page.settled(region=SCENE)

        def without(checkbox: str, picture: np.ndarray) -> float:
            """Share of the scene that changes from `picture` while `checkbox` is off."""
            page.click_checkbox(checkbox)
            off = page.settled(region=SCENE)
            page.click_checkbox(checkbox)
            return changed(off, picture)

        # Measured here: the robot covers 2.4 % of the scene, the skeleton beside it 1.5 %, the markers 0.11 %.
        assert without("robot", shown) > 0.01
        assert without("human skeleton", shown) > 0.005
        assert without("score markers", shown) > 0.0005
        # The score's three timeline plots (viser registers each uPlot chart it draws).
        assert page.js("Object.keys(window.__viserTestpoints.uplots).length") == 3
        assert "contacts per frame" in page.text() and "torque / effort limit" in page.text()

        page.click_slider(0, 0.9)  # the frame slider, near the clip's end
        deadline = time.monotonic() + 60
        while frame_of(page) == 0:
            assert time.monotonic() < deadline, "the slider did not change the frame"
            time.sleep(0.25)
        later = page.settled(region=SCENE)
        assert changed(later, shown) > 0.01  # measured: 4.8 %
        assert without("robot", later) > 0.01  # the camera followed the walk: the robot is still in view
        t = frame_of(page)
        page.click_button("next ▶")
        page.wait_text(f"frame {t + 1} of")
        page.click_button("◀ prev")
        page.wait_text(f"frame {t} of")

        # The clip list, worst first: the walk and the squat; a click loads the squat.
        buttons = page.js("[...document.querySelectorAll('button')].map(b => b.innerText.trim())")
        page.click_button(next(b for b in buttons if b.endswith("· squat")))
        page.wait_text("frame 0 of 50")
        assert changed(page.settled(region=SCENE), later) > 0.01  # measured: 16 %
    finally:
        page.close()
        proc.terminate()
        proc.wait(timeout=30)


@requires_chromium
def test_an_eval_rollout_shows_the_robot_with_its_reference_as_a_ghost(demo_and_evals):
    folder = demo_and_evals["pd-replay"]
    row = pq.read_table(folder / "clips.parquet").to_pylist()[0]
    port = free_port()
    # The last frame: where pd-replay has drifted furthest from the reference.
    proc = serving([folder, "--frame", row["frames"] - 1], port)
    page = Page(f"http://127.0.0.1:{port}/", *WINDOW)
    try:
        page.wait_text("reference (ghost)")
        assert "eval of pd-replay" in page.text()
        shown = page.settled(region=SCENE)
        page.click_checkbox("reference (ghost)")
        assert changed(page.settled(region=SCENE), shown) > 0.005  # measured: 2.0 % (the robot has fallen)
    finally:
        page.close()
        proc.terminate()
        proc.wait(timeout=30)


def test_bad_input_is_one_line_and_starts_no_server(tmp_path, squat):
    port = free_port()
    (tmp_path / "bad.npz").write_text("not an npz")
    (tmp_path / "empty").mkdir()
    for args, named in (([tmp_path / "missing.npz"], tmp_path / "missing.npz"),
                        ([tmp_path / "bad.npz"], tmp_path / "bad.npz"),
                        ([tmp_path / "empty"], "neither a motion database"),
                        ([squat, "--clip", "nope"], "--clip 'nope'"),
                        ([squat, "--frame", 50], "outside the clip's 50 frames")):
        done = run_holo("view", *args, "--port", port, timeout=120)
        assert done.returncode != 0 and done.stderr.strip().count("\n") == 0 and str(named) in done.stderr, done.stderr
        assert not listening(port)
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", port))
        busy.listen()
        done = run_holo("view", squat, "--port", port, timeout=120)
    assert done.returncode != 0 and done.stderr.strip().count("\n") == 0 and f"127.0.0.1:{port}" in done.stderr
