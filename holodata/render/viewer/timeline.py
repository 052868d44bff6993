"""The viewer's timeline: a frame slider, play and pause, one-frame steps, the playback speed, and a camera
that follows the pelvis.

Playing advances one frame per 1 / (fps · speed) seconds in a thread of its own, looping at the end; every
change of frame goes through the slider, whose callback draws it.
"""

from __future__ import annotations

import threading
import time

import numpy as np

PLAY, PAUSE, PREV, NEXT = "play", "pause", "◀ prev", "next ▶"


class Timeline:
    """GUI controls of the current frame; `on_frame(t)` is called with each frame to draw."""

    def __init__(self, server, on_frame):
        gui = server.gui
        self.server = server
        self.fps = 50.0
        self.frames = 1
        self.slider = gui.add_slider("frame", min=0, max=1, step=1, initial_value=0)
        self.buttons = gui.add_button_group("", (PREV, PLAY, NEXT))
        self.speed = gui.add_slider("speed", min=0.1, max=4.0, step=0.1, initial_value=1.0)
        self.follow = gui.add_checkbox("camera follows the pelvis", initial_value=True)
        self.time = gui.add_markdown("")
        self.playing = False
        self._stop = threading.Event()
        self.slider.on_update(lambda _: on_frame(int(self.slider.value)))
        self.buttons.on_click(lambda event: self._press(event.target.value))

    def load(self, frames: int, fps: float, frame: int = 0) -> None:
        """A clip of `frames` frames at `fps`, shown from `frame`."""
        self.set_playing(False)
        self.frames, self.fps = frames, fps
        # A slider needs max > min: a one-frame clip gets a slider over one step it cannot leave.
        self.slider.max = max(frames - 1, 1)
        self.slider.disabled = frames < 2
        self.slider.value = int(np.clip(frame, 0, frames - 1))

    @property
    def frame(self) -> int:
        return int(self.slider.value)

    def describe(self, t: int) -> None:
        self.time.content = f"frame {t} of {self.frames} · {t / self.fps:.2f} s of {self.frames / self.fps:.2f} s"

    def step(self, by: int) -> None:
        self.slider.value = int(np.clip(self.frame + by, 0, self.frames - 1))

    def set_playing(self, on: bool) -> None:
        self.playing = on and self.frames > 1
        self.buttons.options = (PREV, PAUSE if self.playing else PLAY, NEXT)

    def _press(self, label: str) -> None:
        if label == PREV:
            self.set_playing(False)
            self.step(-1)
        elif label == NEXT:
            self.set_playing(False)
            self.step(1)
        else:
            self.set_playing(not self.playing)

    def run(self) -> None:
        """Play in a daemon thread until `stop()`."""
        def loop() -> None:
            while not self._stop.is_set():
                if self.playing:
                    self.slider.value = (self.frame + 1) % self.frames
                time.sleep(1.0 / (self.fps * float(self.speed.value)))
        threading.Thread(target=loop, daemon=True).start()

    def stop(self) -> None:
        self._stop.set()


# The camera's default place: from the pelvis, in front of the robot, to its right and a little above; it looks
# at a point 0.8 m to the screen's right of the pelvis, so that the robot stands left of the middle, clear of
# the control panel on the right (the human skeleton beside it goes on the screen's left: `human.BESIDE_M`).
CAMERA_OFFSET_M = np.array([2.0, -2.0, 0.7])
LOOK_SHIFT_M = np.array([0.55, 0.55, 0.0])


class FollowCamera:
    """Moves every browser's camera with the pelvis, keeping the view each user chose around it."""

    def __init__(self, server):
        self.server = server
        self.last: np.ndarray | None = None

    @staticmethod
    def look_at(client, pelvis: np.ndarray) -> None:
        """Point a browser's camera at the pelvis (world m) from the default place."""
        with client.atomic():
            client.camera.position = pelvis + LOOK_SHIFT_M + CAMERA_OFFSET_M
            client.camera.look_at = pelvis + LOOK_SHIFT_M

    def reset(self, pelvis: np.ndarray) -> None:
        """A new clip: every camera looks at its pelvis from the default offset."""
        self.last = np.array(pelvis, dtype=float)
        for client in self.server.get_clients().values():
            self.look_at(client, self.last)

    def move(self, pelvis: np.ndarray) -> None:
        pelvis = np.array(pelvis, dtype=float)
        if self.last is None:
            self.reset(pelvis)
            return
        delta = pelvis - self.last
        self.last = pelvis
        for client in self.server.get_clients().values():
            # viser moves the point looked at with the camera's position: one translation moves both.
            client.camera.position = np.asarray(client.camera.position) + delta

    def hold(self, pelvis: np.ndarray) -> None:
        """Not following: remember where the pelvis is, so that following again starts from here."""
        self.last = np.array(pelvis, dtype=float)
