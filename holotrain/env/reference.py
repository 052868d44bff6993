"""Reference motions for the environment: the source protocol, an in-memory source, and window lookup.

A source hands out batches of windows as a dict of arrays (the `MotionDB.sample_windows` format):
`dof_pos (N,T,29)` rad, `dof_vel (N,T,29)` rad/s, `root_pos_w (N,T,3)` m, `root_quat_w (N,T,4)` wxyz,
`body_pos_w (N,T,B,3)` m, `body_quat_w (N,T,B,4)` wxyz, `body_lin_vel_w (N,T,B,3)` m/s,
`body_ang_vel_w (N,T,B,3)` rad/s (all world frame, bodies in MJCF order, pelvis first), `clip_index (N,)`,
`start (N,)` and `fps`. An optional `valid_length (N,)` says how many leading frames of a window are real
(the rest repeat the last real frame); without it all T frames are.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from holodata.core.errors import HoloError
from holodata.core.robot import RobotSpec
from holodata.formats.motion import RobotMotion

WINDOW_KEYS = ("dof_pos", "dof_vel", "root_pos_w", "root_quat_w", "body_pos_w", "body_quat_w",
               "body_lin_vel_w", "body_ang_vel_w")


class ReferenceSource(Protocol):
    """Anything that samples reference windows and cuts them again by (clip, start frame); `holodata`'s
    MotionDB is one. `windows` lets a resumed run rebuild the windows its environments were tracking."""

    def sample_windows(self, num: int, length: int, rng: np.random.Generator) -> dict: ...

    def windows(self, clip_index: np.ndarray, start: np.ndarray, length: int) -> dict: ...

    @property
    def clip_lengths(self) -> np.ndarray:
        """(num_clips,) frames per clip (what failure-adaptive sampling bins)."""
        ...


class WeightedSource:
    """A MotionDB-like database sampled with fixed weights, as a `ReferenceSource`.

    `source_weights` (source dataset → share, the report's hybrid mix) and `clip_weights` (one per clip,
    e.g. quality scores) are passed to every `db.sample_windows` call; None samples uniformly over frames.
    """

    def __init__(self, db, source_weights: dict[str, float] | None = None,
                 clip_weights: Sequence[float] | None = None):
        self.db = db
        self.source_weights = source_weights
        self.clip_weights = clip_weights

    def sample_windows(self, num: int, length: int, rng: np.random.Generator) -> dict:
        return self.db.sample_windows(num, length, rng, source_weights=self.source_weights,
                                      clip_weights=self.clip_weights)

    def windows(self, clip_index: np.ndarray, start: np.ndarray, length: int) -> dict:
        return self.db.windows(clip_index, start, length)

    @property
    def clip_lengths(self) -> np.ndarray:
        return self.db.clip_lengths


class MotionListSource:
    """Reference windows cut from in-memory `RobotMotion`s (body states computed once here).

    `sample_windows` picks clips with probability proportional to `weights` (default: their frame counts,
    i.e. uniform over frames), then a uniform start frame; a clip shorter than `length` gives its whole length
    padded with its last frame, and `valid_length` marks the real part. `whole_clips` returns clips from frame
    0 to their end, padded to the longest, for evaluation.
    """

    def __init__(self, motions: Sequence[RobotMotion], spec: RobotSpec | None = None,
                 weights: Sequence[float] | None = None):
        if not motions:
            raise HoloError(None, "the reference source needs at least one motion")
        fps = {float(m.fps) for m in motions}
        if len(fps) != 1:
            raise HoloError(None, f"all reference motions must share one frame rate, got {sorted(fps)}")
        self.fps = fps.pop()
        clips = [self._arrays(m.with_bodies(spec)) for m in motions]
        self.clip_lengths = np.array([m.num_frames for m in motions], dtype=np.int64)
        # All clips end to end, one C-ordered array per key, so that cutting windows is one gather per key
        # (concatenate keeps its inputs' layout, and FK's body arrays are not C-ordered).
        self._frames = {k: np.ascontiguousarray(np.concatenate([c[k] for c in clips])) for k in WINDOW_KEYS}
        self._first = np.concatenate([[0], np.cumsum(self.clip_lengths)[:-1]])
        w = self.clip_lengths.astype(np.float64) if weights is None else np.asarray(weights, dtype=np.float64)
        if w.shape != (len(motions),) or np.any(w < 0) or w.sum() <= 0:
            raise HoloError(None, "weights must be one non-negative number per motion, not all zero")
        self.probs = w / w.sum()

    @staticmethod
    def _arrays(m: RobotMotion) -> dict[str, np.ndarray]:
        b = m.bodies
        return {
            "dof_pos": m.dof_pos, "dof_vel": b.dof_vel, "root_pos_w": m.root_pos_w,
            "root_quat_w": m.root_quat_w, "body_pos_w": b.body_pos_w, "body_quat_w": b.body_quat_w,
            "body_lin_vel_w": b.body_lin_vel_w, "body_ang_vel_w": b.body_ang_vel_w,
        }

    @property
    def num_clips(self) -> int:
        return len(self.clip_lengths)

    def windows(self, clip_index: np.ndarray, start: np.ndarray, length: int) -> dict:
        """Windows of `length` frames from clip `clip_index[i]`, frame `start[i]` on (padded as above)."""
        clips, starts = np.asarray(clip_index, dtype=np.int64), np.asarray(start, dtype=np.int64)
        frames = starts[:, None] + np.arange(length)[None, :]
        valid = np.minimum(self.clip_lengths[clips] - starts, length)
        frames = np.minimum(frames, (starts + valid - 1)[:, None])
        rows = self._first[clips][:, None] + frames
        out = {k: self._frames[k][rows] for k in WINDOW_KEYS}
        out.update(clip_index=clips, start=starts, fps=self.fps, valid_length=valid)
        return out

    def sample_windows(self, num: int, length: int, rng: np.random.Generator) -> dict:
        clips = rng.choice(self.num_clips, size=num, p=self.probs)
        last_start = np.maximum(self.clip_lengths[clips] - length, 0)
        starts = (rng.random(num) * (last_start + 1)).astype(np.int64)
        return self.windows(clips, starts, length)

    def whole_clips(self, indices: Sequence[int]) -> dict:
        """Clips `indices` from frame 0 to their end, padded to the longest of them (see `valid_length`)."""
        clips = np.asarray(indices, dtype=np.int64)
        return self.windows(clips, np.zeros(len(clips), dtype=np.int64), int(self.clip_lengths[clips].max()))


@dataclass
class ReferenceWindows:
    """The windows the environments are currently tracking, one per environment (arrays as the module doc).

    `valid_length (N,)`: real frames per window; frame lookups beyond it clamp to its last real frame.
    """

    dof_pos: np.ndarray
    dof_vel: np.ndarray
    root_pos_w: np.ndarray
    root_quat_w: np.ndarray
    body_pos_w: np.ndarray
    body_quat_w: np.ndarray
    body_lin_vel_w: np.ndarray
    body_ang_vel_w: np.ndarray
    valid_length: np.ndarray
    clip_index: np.ndarray
    start: np.ndarray
    # (N, T, 29) rad: the inverse-dynamics joint-target offsets of `action_offset="feedforward"`, else None.
    dof_ff: np.ndarray | None = None

    @classmethod
    def from_dict(cls, w: dict, num_bodies: int, num_dofs: int) -> ReferenceWindows:
        missing = [k for k in (*WINDOW_KEYS, "clip_index", "start") if k not in w]
        if missing:
            raise HoloError(None, f"reference windows lack {', '.join(missing)}")
        arrays = {k: np.asarray(w[k], dtype=np.float64) for k in WINDOW_KEYS}
        n, t = arrays["dof_pos"].shape[:2]
        if arrays["dof_pos"].shape[2] != num_dofs or arrays["body_pos_w"].shape[2] != num_bodies:
            raise HoloError(None, f"reference windows must have {num_dofs} joints and {num_bodies} bodies, got "
                                  f"{arrays['dof_pos'].shape[2]} and {arrays['body_pos_w'].shape[2]}")
        valid = np.asarray(w.get("valid_length", np.full(n, t)), dtype=np.int64)
        return cls(**arrays, valid_length=np.clip(valid, 1, t),
                   clip_index=np.asarray(w["clip_index"], dtype=np.int64),
                   start=np.asarray(w["start"], dtype=np.int64))

    def write(self, rows: np.ndarray, other: ReferenceWindows) -> None:
        """Replace the windows of environments `rows` by `other`'s (same window length)."""
        for k in (*WINDOW_KEYS, "valid_length", "clip_index", "start", "dof_ff"):
            if getattr(self, k) is not None:
                getattr(self, k)[rows] = getattr(other, k)

    def frames(self, rows: np.ndarray, step: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        """Frame indices (K, M) of windows `rows (K,)` for control steps `step (K,)` plus `offsets (M,)`,
        clamped to each window's valid part."""
        idx = step[:, None] + offsets[None, :]
        return np.clip(idx, 0, (self.valid_length[rows] - 1)[:, None])

    def at(self, rows: np.ndarray, frame: np.ndarray) -> ReferenceFrame:
        """The reference of windows `rows (K,)` at one frame each, `frame (K,)`."""
        return ReferenceFrame(
            dof_pos=self.dof_pos[rows, frame], dof_vel=self.dof_vel[rows, frame],
            body_pos_w=self.body_pos_w[rows, frame], body_quat_w=self.body_quat_w[rows, frame],
            body_lin_vel_w=self.body_lin_vel_w[rows, frame], body_ang_vel_w=self.body_ang_vel_w[rows, frame],
        )


@dataclass(frozen=True)
class ReferenceFrame:
    """Reference kinematic state at one frame per environment: joints (N, 29), bodies (N, B, ·), world frame.

    The root is body 0 (pelvis), so root pose and velocity are `body_*[:, 0]`.
    """

    dof_pos: np.ndarray
    dof_vel: np.ndarray
    body_pos_w: np.ndarray
    body_quat_w: np.ndarray
    body_lin_vel_w: np.ndarray
    body_ang_vel_w: np.ndarray
