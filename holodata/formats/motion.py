"""Robot motions: joint trajectories of the G1 and the per-body world states derived from them by FK.

A `RobotMotion` holds what defines a clip (root pose and joint angles at a frame rate); `BodyStates` holds
what follows from it (MuJoCo forward kinematics and time derivatives). Quaternions are w x y z.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import mujoco
import numpy as np

from holodata.core import rotations as rot
from holodata.core.errors import HoloError
from holodata.core.robot import RobotSpec, build_kinematic_model, g1

DEFAULT_FPS = 50.0
# How body angular velocities are derived (`rotations.ANG_VEL_CONVENTIONS`). The default is HoloMotion's
# training loader's forward difference, so stored arrays mean what its loader computes from the same clip.
DEFAULT_ANG_VEL = "forward"
# The clip metadata key that names the convention of the stored `ref_global_angular_velocity`.
ANG_VEL_KEY = "ang_vel_convention"


def checked_ang_vel(convention: str) -> str:
    """`convention` when it is an angular velocity convention, else a one-line `HoloError`."""
    if convention not in rot.ANG_VEL_CONVENTIONS:
        raise HoloError(None, f"angular velocity convention must be one of {', '.join(rot.ANG_VEL_CONVENTIONS)}, "
                        f"got {convention!r}")
    return convention


@dataclass(frozen=True)
class BodyStates:
    """Per-body world states along a clip; B bodies in MJCF order (pelvis first).

    body_pos_w: (T, B, 3) world, m · body_quat_w: (T, B, 4) world, wxyz · body_lin_vel_w: (T, B, 3) m/s ·
    body_ang_vel_w: (T, B, 3) world, rad/s · dof_vel: (T, 29) rad/s. Linear and joint velocities are central
    differences; `ang_vel_convention` says how body_ang_vel_w was derived (None: a file that does not say).
    """

    body_pos_w: np.ndarray
    body_quat_w: np.ndarray
    body_lin_vel_w: np.ndarray
    body_ang_vel_w: np.ndarray
    dof_vel: np.ndarray
    ang_vel_convention: str | None = DEFAULT_ANG_VEL

    def with_ang_vel(self, convention: str, fps: float) -> BodyStates:
        """These states with body_ang_vel_w by `convention` (derived from body_quat_w unless it already is)."""
        if convention == self.ang_vel_convention:
            return self
        omega = rot.angular_velocity_world(self.body_quat_w, 1.0 / fps, convention)
        return dataclasses.replace(self, body_ang_vel_w=omega, ang_vel_convention=convention)


@dataclass(frozen=True)
class RobotMotion:
    """A G1 clip. root_pos_w: (T, 3) world m · root_quat_w: (T, 4) wxyz · dof_pos: (T, 29) rad.

    `bodies` caches the FK-derived states (computed on first use by `with_bodies`).
    """

    fps: float
    root_pos_w: np.ndarray
    root_quat_w: np.ndarray
    dof_pos: np.ndarray
    metadata: dict = field(default_factory=dict)
    bodies: BodyStates | None = None

    @property
    def num_frames(self) -> int:
        return int(self.dof_pos.shape[0])

    @property
    def duration_s(self) -> float:
        return self.num_frames / self.fps

    def qpos(self) -> np.ndarray:
        """MuJoCo generalised positions (T, 36): root xyz, root wxyz, joints."""
        return np.concatenate([self.root_pos_w, self.root_quat_w, self.dof_pos], axis=1)

    def with_bodies(self, spec: RobotSpec | None = None, ang_vel: str = DEFAULT_ANG_VEL) -> RobotMotion:
        """This motion with `bodies` filled in by FK, angular velocities by convention `ang_vel` (itself when
        they already are)."""
        if self.bodies is None:
            return dataclasses.replace(self, bodies=compute_body_states(self, spec, ang_vel=ang_vel))
        bodies = self.bodies.with_ang_vel(ang_vel, self.fps)
        return self if bodies is self.bodies else dataclasses.replace(self, bodies=bodies)

    def replace(self, **changes) -> RobotMotion:
        return dataclasses.replace(self, **changes)

    def sliced(self, start: int, stop: int) -> RobotMotion:
        """Frames start..stop−1 as a motion of their own; filled body states and velocities are cut with
        them, not recomputed (frame `start` keeps the velocities it has in the whole clip)."""
        s = slice(start, stop)
        bodies = None if self.bodies is None else BodyStates(
            **{k: getattr(self.bodies, k)[s] for k in self.bodies.__dataclass_fields__})
        return dataclasses.replace(self, root_pos_w=self.root_pos_w[s], root_quat_w=self.root_quat_w[s],
                                   dof_pos=self.dof_pos[s], bodies=bodies)


class Kinematics:
    """MuJoCo forward kinematics of the robot, reused across clips (one model and data per instance)."""

    def __init__(self, spec: RobotSpec | None = None, model: mujoco.MjModel | None = None):
        self.spec = spec or g1()
        self.model = model if model is not None else build_kinematic_model(self.spec, floor=False)
        self.data = mujoco.MjData(self.model)
        self._bodies = np.array([self.model.body(n).id for n in self.spec.body_names])

    def body_poses(self, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """qpos: (T, 36) → body_pos_w (T, B, 3) m, body_quat_w (T, B, 4) wxyz."""
        T = qpos.shape[0]
        pos = np.empty((T, self.model.nbody, 3))
        quat = np.empty((T, self.model.nbody, 4))
        m, d = self.model, self.data
        kin = mujoco.mj_kinematics
        for t in range(T):
            d.qpos[:] = qpos[t]
            kin(m, d)
            pos[t] = d.xpos
            quat[t] = d.xquat
        return pos[:, self._bodies], quat[:, self._bodies]


def compute_body_states(motion: RobotMotion, spec: RobotSpec | None = None,
                        kinematics: Kinematics | None = None, ang_vel: str = DEFAULT_ANG_VEL) -> BodyStates:
    """FK of every frame, then velocities: central differences for positions and joints, convention `ang_vel`
    for the angular ones (from quaternion differences)."""
    kin = kinematics or _default_kinematics(spec)
    qpos = motion.qpos()
    qpos[:, 3:7] = rot.quat_normalize(qpos[:, 3:7])
    pos, quat = kin.body_poses(qpos)
    dt = 1.0 / motion.fps
    return BodyStates(
        body_pos_w=pos,
        body_quat_w=quat,
        body_lin_vel_w=rot.central_diff(pos, dt),
        body_ang_vel_w=rot.angular_velocity_world(quat, dt, ang_vel),
        dof_vel=rot.central_diff(motion.dof_pos, dt),
        ang_vel_convention=ang_vel,
    )


_KIN_CACHE: dict[str, Kinematics] = {}


def _default_kinematics(spec: RobotSpec | None) -> Kinematics:
    spec = spec or g1()
    key = str(spec.xml_path)
    if key not in _KIN_CACHE:
        _KIN_CACHE[key] = Kinematics(spec)
    return _KIN_CACHE[key]


def resample_times(num_frames: int, fps_src: float, fps_dst: float) -> np.ndarray:
    """Sample times (s) at `fps_dst` covering the source clip [0, (T−1)/fps_src]."""
    duration = (num_frames - 1) / fps_src
    n = int(np.floor(duration * fps_dst + 1e-6)) + 1
    return np.arange(n) / fps_dst


def interp_frames(t: np.ndarray, fps_src: float, num_frames: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For sample times t (s): lower frame index i0, upper i1 and blend weight w in [0, 1]."""
    x = np.clip(t * fps_src, 0.0, num_frames - 1)
    i0 = np.floor(x).astype(np.int64)
    i1 = np.minimum(i0 + 1, num_frames - 1)
    return i0, i1, x - i0


def resample(motion: RobotMotion, fps: float = DEFAULT_FPS) -> RobotMotion:
    """The same clip at `fps`: linear for positions and joint angles, slerp for the root rotation.

    Body states are dropped (they are recomputed on demand for the new frames).
    """
    if abs(fps - motion.fps) < 1e-9:
        return motion
    t = resample_times(motion.num_frames, motion.fps, fps)
    i0, i1, w = interp_frames(t, motion.fps, motion.num_frames)
    lerp = lambda x: x[i0] + (x[i1] - x[i0]) * w[:, None]  # noqa: E731
    meta = {**motion.metadata, "resampled_from_fps": motion.fps}
    return RobotMotion(
        fps=float(fps),
        root_pos_w=lerp(motion.root_pos_w),
        root_quat_w=rot.quat_slerp(motion.root_quat_w[i0], motion.root_quat_w[i1], w),
        dof_pos=lerp(motion.dof_pos),
        metadata=meta,
    )
