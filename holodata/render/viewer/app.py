"""`serve`: the viewer's page on viser (the optional extra `holo[view]`, imported only here), served on
127.0.0.1 only.

The scene: the floor, the G1 (`robot`), an eval's reference as a translucent ghost, the human skeleton and
its retarget targets (`human`), the score's markers (`overlays`). The panel: the clip's name and verdict,
the timeline (`timeline`), what to show, the score's findings per frame with timeline plots, and for
several clips the clip list (`cliplist`). Loading a clip swaps every layer's arrays; the meshes stay.
"""

from __future__ import annotations

import contextlib
import io
import socket
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from holodata.core.errors import HoloError, error_line
from holodata.core.robot import RobotSpec, g1
from holodata.render.viewer.clip import ClipEntry, ClipView
from holodata.render.viewer.cliplist import ClipList
from holodata.render.viewer.human import HumanLayer
from holodata.render.viewer.overlays import LEGEND, OverlayMarkers, TimelinePlots, frame_text
from holodata.render.viewer.robot import GHOST_COLOR, GHOST_OPACITY, RobotMeshes, RobotModel
from holodata.render.viewer.timeline import FollowCamera, Timeline

HOST = "127.0.0.1"
PLOT_MARK_S = 0.25  # while playing, the plots' current-frame dot moves at most this often


@dataclass(frozen=True)
class Viewer:
    """A running viewer: its URL, the viser server, and `stop()` to close it."""

    url: str
    server: object
    stop_event: threading.Event

    def stop(self) -> None:
        self.stop_event.set()
        with contextlib.redirect_stdout(io.StringIO()):  # viser prints a line on stopping
            self.server.stop()


def check_port(port: int) -> None:
    """A one-line `HoloError` unless `port` is free on 127.0.0.1 (viser would silently take the next one)."""
    with socket.socket() as s:
        # As servers bind (viser's included): a port whose last connections are closing (TIME_WAIT, after a
        # viewer was stopped) is free; one that something listens on is not.
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((HOST, port))
        except OSError as e:
            raise HoloError(None, f"cannot serve on {HOST}:{port} ({e.strerror or e})") from None


def add_floor(server) -> None:
    """Z up, and an endless grid of 0.5 m squares (1 m sections) on the floor z = 0."""
    server.scene.set_up_direction("+z")
    server.scene.add_grid("/floor", width=20.0, height=20.0, cell_size=0.5, infinite_grid=True,
                          fade_distance=30.0, position=(0.0, 0.0, 0.0))


class _App:
    """The page's state: the clip shown and every layer drawing it. Frame and clip changes come from viser's
    threads and the player's, so both take `lock`."""

    def __init__(self, server, entries: Sequence[ClipEntry], model: RobotModel):
        self.server = server
        self.entries = list(entries)
        self.lock = threading.RLock()
        self.clip: ClipView | None = None
        self.last_mark = 0.0
        add_floor(server)
        self.robot = RobotMeshes(server, model, "/robot")
        self.ghost = RobotMeshes(server, model, "/reference", GHOST_COLOR, GHOST_OPACITY)
        self.model = model
        self.human = HumanLayer(server)
        self.markers = OverlayMarkers(server)
        self.camera = FollowCamera(server)
        gui = server.gui
        gui.configure_theme(control_width="large")
        self.title = gui.add_markdown("")
        with gui.add_folder("timeline"):
            self.timeline = Timeline(server, self.show)
        self.score_folder = gui.add_folder("score per frame")
        with self.score_folder:
            self.frame_line = gui.add_markdown("")
            gui.add_markdown(f"<small>{LEGEND}</small>")
            self.plots = TimelinePlots(server)
        self.clip_list = None
        if len(self.entries) > 1:
            with gui.add_folder(f"clips ({len(self.entries)})"):
                self.clip_list = ClipList(server, self.entries, self.pick)
        with gui.add_folder("show"):
            self.show_robot = gui.add_checkbox("robot", initial_value=True)
            self.show_ghost = gui.add_checkbox("reference (ghost)", initial_value=True)
            self.show_human = gui.add_checkbox("human skeleton", initial_value=True)
            self.beside = gui.add_checkbox("human beside (else over)", initial_value=True)
            self.show_targets = gui.add_checkbox("retarget targets → robot bodies", initial_value=True)
            self.show_markers = gui.add_checkbox("score markers", initial_value=True)
        for box in (self.show_robot, self.show_ghost, self.show_human, self.beside, self.show_targets,
                    self.show_markers):
            box.on_update(lambda _: self.show(self.timeline.frame))
        self.timeline.follow.on_update(lambda _: self.show(self.timeline.frame))
        server.on_client_connect(self._connected)

    def _connected(self, client) -> None:
        with self.lock:
            if self.clip is not None:
                self.camera.look_at(client, self.clip.pelvis(self.timeline.frame))

    def load(self, clip: ClipView, frame: int = 0) -> None:
        with self.lock:
            self.clip = clip
            self.title.content = "\n\n".join((f"**{clip.name}**", *clip.summary))
            self.human.load(clip.skeleton, clip.targets)
            self.markers.load(clip.overlays)
            with self.score_folder:
                self.plots.load(clip.overlays, clip.fps)
            self.score_folder.visible = clip.overlays is not None
            self.show_ghost.visible = clip.ghost_qpos is not None
            self.show_human.visible = clip.skeleton is not None
            self.beside.visible = clip.skeleton is not None and clip.robot_qpos is not None
            self.show_targets.visible = clip.targets is not None
            self.show_markers.visible = clip.overlays is not None
            self.show_robot.visible = clip.robot_qpos is not None
            frame = int(np.clip(frame, 0, clip.num_frames - 1))
            self.camera.reset(clip.pelvis(frame))
            self.timeline.load(clip.num_frames, clip.fps, frame)
            self.show(frame)

    def pick(self, i: int) -> None:
        """Load entry i of the list; a clip that cannot be loaded leaves the current one, with the reason."""
        entry = self.entries[i]
        with self.lock:
            self.title.content = f"loading **{entry.name}** …"
            try:
                clip = entry.load()
            except HoloError as e:
                self.title.content = "\n\n".join((f"**{self.clip.name}**", *self.clip.summary,
                                                  f"could not load {entry.name}: {error_line(e)}"))
                return
            self.load(clip)

    def show(self, t: int) -> None:
        with self.lock:
            c = self.clip
            if c is None:
                return
            t = int(np.clip(t, 0, c.num_frames - 1))
            with self.server.atomic():
                pose = None
                if c.robot_qpos is not None:
                    pose = self.model.pose(c.robot_qpos[t])
                    self.robot.place(pose)
                self.robot.show(pose is not None and self.show_robot.value)
                if c.ghost_qpos is not None:
                    self.ghost.place(self.model.pose(c.ghost_qpos[t]))
                self.ghost.show(c.ghost_qpos is not None and self.show_ghost.value)
                self.human.draw(t, None if pose is None else pose.body_pos, self.show_human.value,
                                self.beside.value, self.show_targets.value)
                if pose is not None:
                    self.markers.draw(t, pose.body_pos, pose.joint_pos, self.show_markers.value)
                else:
                    self.markers.hide()
                self.timeline.describe(t)
                self.frame_line.content = frame_text(c.overlays, t)
            now = time.monotonic()
            if not self.timeline.playing or now - self.last_mark >= PLOT_MARK_S:
                self.plots.mark(t)
                self.last_mark = now
            if self.timeline.follow.value:
                self.camera.move(c.pelvis(t))
            else:
                self.camera.hold(c.pelvis(t))


def require_viser():
    """The viser module, or a one-line `HoloError` saying how to install it."""
    try:
        import viser
    except ImportError:
        raise HoloError(None, "holo view needs viser: pip install 'holo[view]'") from None
    return viser


def serve(entries: Sequence[ClipEntry], first: ClipView, port: int = 8080, frame: int = 0,
          spec: RobotSpec | None = None) -> Viewer:
    """Start the viewer on 127.0.0.1:`port` showing `first` (already loaded, so that a bad clip stops
    nothing but the command) at frame `frame`, with the list of `entries` when there are several; it serves
    until `stop()`."""
    viser = require_viser()
    if not 0 <= frame < first.num_frames:
        raise HoloError(None, f"--frame {frame} is outside the clip's {first.num_frames} frames")
    model = RobotModel(spec or g1())
    check_port(port)
    with contextlib.redirect_stdout(io.StringIO()):  # viser prints a banner; the command prints the URL
        server = viser.ViserServer(host=HOST, port=port, verbose=False)
    app = _App(server, entries, model)
    app.load(first, frame)
    stop = threading.Event()
    app.timeline.run()
    threading.Thread(target=lambda: (stop.wait(), app.timeline.stop()), daemon=True).start()
    return Viewer(f"http://{HOST}:{port}", server, stop)
