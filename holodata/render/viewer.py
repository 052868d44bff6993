"""`holo view`: a robot clip in the browser, on viser (the optional extra `holo[view]`, imported only here).

The G1's visual meshes (the MJCF's group-2 mesh geoms) are sent once; each frame only their world poses
(MuJoCo forward kinematics of the clip's qpos) are updated. A timeline slider picks the frame, a checkbox plays
the clip at its own rate times the speed slider. Served on 127.0.0.1 only.
"""

from __future__ import annotations

import socket
import threading
import time
from dataclasses import dataclass

import mujoco
import numpy as np

from holodata.core.errors import HoloError
from holodata.core.robot import RobotSpec, g1
from holodata.formats.motion import RobotMotion
from holodata.render.plots import short_label

VISUAL_GROUP = 2  # menagerie's G1 puts its visual meshes in geom group 2 and its collision meshes in 3
HOST = "127.0.0.1"
CAMERA_OFFSET_M = np.array([1.8, -1.8, 0.6])  # from the pelvis: in front, to the right, a little above


@dataclass(frozen=True)
class Viewer:
    """A running viewer: its URL, and `stop()` to close it."""

    url: str
    server: object
    stop_event: threading.Event

    def stop(self) -> None:
        self.stop_event.set()
        self.server.stop()


def visual_geoms(model: mujoco.MjModel) -> list[int]:
    return [g for g in range(model.ngeom)
            if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and model.geom_group[g] == VISUAL_GROUP]


def _mesh(model: mujoco.MjModel, geom: int) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) in the geom frame, faces (F, 3)) of a mesh geom."""
    mesh = model.geom_dataid[geom]
    v0, nv = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
    f0, nf = model.mesh_faceadr[mesh], model.mesh_facenum[mesh]
    return model.mesh_vert[v0:v0 + nv].copy(), model.mesh_face[f0:f0 + nf].copy()


def geom_poses(model: mujoco.MjModel, data: mujoco.MjData, qpos: np.ndarray, geoms: list[int]) \
        -> tuple[np.ndarray, np.ndarray]:
    """World positions (G, 3) m and wxyz orientations (G, 4) of `geoms` at generalised positions qpos (36,)."""
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    quats = np.empty((len(geoms), 4))
    for i, g in enumerate(geoms):
        mujoco.mju_mat2Quat(quats[i], data.geom_xmat[g])
    return data.geom_xpos[geoms].copy(), quats


def _check_port(port: int) -> None:
    with socket.socket() as s:
        try:
            s.bind((HOST, port))
        except OSError as e:
            raise HoloError(None, f"cannot serve on {HOST}:{port} ({e.strerror or e})") from None


def add_floor(server) -> None:
    """Z up, and a 20 m grid of 0.5 m squares on the floor z = 0."""
    server.scene.set_up_direction("+z")
    server.scene.add_grid("/floor", width=20.0, height=20.0, cell_size=0.5, position=(0.0, 0.0, 0.0))


def look_at(client, pelvis: np.ndarray) -> None:
    """Point a browser's camera at the pelvis (world m) from `CAMERA_OFFSET_M`."""
    client.camera.position = pelvis + CAMERA_OFFSET_M
    client.camera.look_at = pelvis


def serve(motion: RobotMotion, name: str, port: int = 8080, frame: int = 0, spec: RobotSpec | None = None) \
        -> Viewer:
    """Start the viewer of `motion` on 127.0.0.1:`port`, showing frame `frame`; it serves until `stop()`."""
    try:
        import viser
    except ImportError:
        raise HoloError(None, "holo view needs viser: pip install 'holo[view]'") from None
    qpos = motion.qpos()
    if not 0 <= frame < len(qpos):
        raise HoloError(None, f"--frame {frame} is outside the clip's {len(qpos)} frames")
    spec = spec or g1()
    model = mujoco.MjModel.from_xml_path(str(spec.xml_path))
    data = mujoco.MjData(model)
    geoms = visual_geoms(model)
    _check_port(port)  # viser would move to the next free port instead
    server = viser.ViserServer(host=HOST, port=port, verbose=False)
    add_floor(server)
    handles = []
    for g in geoms:
        vertices, faces = _mesh(model, g)
        handles.append(server.scene.add_mesh_simple(f"/robot/geom_{g}", vertices, faces,
                                                    color=tuple(float(c) for c in model.geom_rgba[g, :3])))
    slider = server.gui.add_slider("frame", min=0, max=len(qpos) - 1, step=1, initial_value=frame)
    playing = server.gui.add_checkbox("play", initial_value=False)
    speed = server.gui.add_slider("speed", min=0.1, max=4.0, step=0.1, initial_value=1.0)
    server.gui.add_markdown(f"**{short_label(name)}**  \n{len(qpos)} frames at {motion.fps:g} fps")

    def show(t: int) -> None:
        pos, quat = geom_poses(model, data, qpos[t], geoms)
        with server.atomic():
            for h, p, q in zip(handles, pos, quat, strict=True):
                h.position, h.wxyz = p, q

    slider.on_update(lambda _: show(int(slider.value)))
    server.on_client_connect(lambda client: look_at(client, qpos[int(slider.value), :3]))
    show(frame)
    stop = threading.Event()

    def play() -> None:
        while not stop.is_set():
            if playing.value:
                slider.value = (int(slider.value) + 1) % len(qpos)
            time.sleep(1.0 / (motion.fps * float(speed.value)))

    threading.Thread(target=play, daemon=True).start()
    return Viewer(f"http://{HOST}:{port}", server, stop)
