"""What the viewer draws, as plain arrays: a clip to show (`ClipView`) and an entry of the clip list (`ClipEntry`).

The drawing modules take only these, so they need nothing of the stages that produce them (scores, retarget
targets, databases): `holodata.view` builds them from files.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Skeleton:
    """A human clip: joint_pos_w (T, J, 3) world m at `fps`, parents (J,) (−1 for the root)."""

    joint_pos_w: np.ndarray
    parents: np.ndarray
    joint_names: tuple[str, ...]
    fps: float


@dataclass(frozen=True)
class TargetLinks:
    """Retarget targets and the robot bodies they pull: pos_w (T, K, 3) world m, bodies (K,) spec body indices,
    names (K,) the bodies' names."""

    pos_w: np.ndarray
    bodies: np.ndarray
    names: tuple[str, ...]


@dataclass(frozen=True)
class Overlays:
    """What `holo score` finds in each frame of the robot clip (T frames), for markers and timeline plots.

    sole_points_w: (T, F, K, 3) world centres of the K sole spheres of each of the F feet, m ·
    sole_contact: (T, F, K) the sphere is on the floor · penetration_m: (T,) deepest collision geom below
    the floor, ≥ 0 · self_collision: (T,) two bodies interpenetrate · contacts: each floor penetration and
    self-collision behind them: contact_frame (N,), contact_pos_w (N, 3) m, contact_depth_m (N,),
    contact_bodies (N, 2) spec body indices (−1: the floor), contact_floor (N,) a floor penetration (else a
    self-collision) · torque_ratio: (T, 29) |joint torque| / effort limit from inverse dynamics, NaN where
    the score does not judge it (legs while the floor cannot supply the wrench) · groups: joint group name →
    joint indices · body_names: (B,) spec body names, for the pairs' labels · deep_m: the depth below the
    floor from which the score counts a frame (its `penetration_frames`).
    """

    sole_points_w: np.ndarray
    sole_contact: np.ndarray
    penetration_m: np.ndarray
    self_collision: np.ndarray
    contact_frame: np.ndarray
    contact_pos_w: np.ndarray
    contact_depth_m: np.ndarray
    contact_bodies: np.ndarray
    contact_floor: np.ndarray
    torque_ratio: np.ndarray | None
    groups: dict[str, np.ndarray]
    body_names: tuple[str, ...]
    deep_m: float

    @property
    def foot_contact(self) -> np.ndarray:
        """(T, F) the foot has a sole sphere on the floor."""
        return self.sole_contact.any(axis=2)

    def group_ratio(self) -> dict[str, np.ndarray]:
        """Group name → (T,) the largest torque / limit of its joints in each frame (NaN where none is judged)."""
        if self.torque_ratio is None:
            return {}
        out = {}
        for name, joints in self.groups.items():
            r = self.torque_ratio[:, joints]
            top = np.where(np.isfinite(r), r, -np.inf).max(axis=1)
            out[name] = np.where(np.isfinite(top), top, np.nan)
        return out

    def frame_contacts(self, t: int) -> np.ndarray:
        """Indices of the contacts of frame t."""
        return np.flatnonzero(self.contact_frame == t)


@dataclass(frozen=True)
class ClipView:
    """One clip as the viewer shows it, every array over the same T frames at `fps`.

    robot_qpos: (T, 36) MuJoCo generalised positions of the G1 (root xyz m, root wxyz, 29 joints rad), None for
    a human clip without a robot · ghost_qpos: (T, 36) a reference drawn translucent (an eval rollout's) ·
    skeleton, targets: the human clip and its retarget targets · overlays: the score's per-frame findings ·
    summary: Markdown lines about the clip (decision, reasons, notes).
    """

    name: str
    fps: float
    num_frames: int
    robot_qpos: np.ndarray | None = None
    ghost_qpos: np.ndarray | None = None
    skeleton: Skeleton | None = None
    targets: TargetLinks | None = None
    overlays: Overlays | None = None
    summary: tuple[str, ...] = field(default_factory=tuple)

    def pelvis(self, t: int) -> np.ndarray:
        """World position (3,) m the camera follows at frame t: the robot's pelvis, else the human's root."""
        if self.robot_qpos is not None:
            return self.robot_qpos[t, :3]
        return self.skeleton.joint_pos_w[min(t, len(self.skeleton.joint_pos_w) - 1), 0]


@dataclass(frozen=True)
class ClipEntry:
    """A clip of the list: `decision` (accept / warn / reject / error, success / failure for an eval rollout, or
    "–"), `reasons` (one line), `value` (what the list shows beside it, e.g. "0.94", or an eval's MPKPE "38 mm"), `rank`
    (its sort key, worst first) and `load` (builds its `ClipView`; a `HoloError` says why it cannot)."""

    name: str
    decision: str
    reasons: str
    value: str
    rank: tuple
    load: Callable[[], ClipView]
