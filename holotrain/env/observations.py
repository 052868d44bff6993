"""Observation terms (report, "Observation" table), their layout in the flat vector, and the actor noise.

Actor observation `obs = [proprio | reference]`, each term flattened in this order:

proprio (93): projected gravity (3) · root angular velocity, pelvis frame (3) rad/s · joint positions
  relative to the default pose q − q0 (29) rad · joint velocities (29) rad/s · previous action (29).
anchor (9, only with `ObservationConfig.anchor_in_actor`): the critic's anchor pose difference (below).
reference (11 × 39 = 429, term-major, frames t, t+1, …, t+H inside each term): reference projected gravity
  (11×3) · reference base linear velocity in the reference pelvis frame (11×3) m/s · reference base angular
  velocity, same frame (11×3) rad/s · reference joint positions (11×29) rad · reference root height (11×1) m.

`ObsLayout.ref_slice` is the reference part: the MoE router reads only `obs[..., ref_slice]`.

Critic observation = clean `obs` followed by the privileged terms (474):
anchor pose difference (9): reference anchor position in the robot anchor frame (3) m and the relative
  rotation robot-anchor⁻¹ ⊗ reference-anchor as the first two columns of its matrix (6);
heading-aligned reference root (15): in the robot's heading frame (yaw only, origin at the robot pelvis)
  the reference pelvis position (3) m, rotation (6D, 6), linear (3) m/s and angular (3) rad/s velocity;
exact link states (30 × 15): every body's position relative to the pelvis (3), rotation (6D, 6), linear (3)
  and angular (3) velocity, all in the robot's heading frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from holodata.core import rotations as rot
from holotrain.env.config import ObservationConfig
from holotrain.env.frames import GRAVITY_W, heading_to_local, projected_gravity, rot6d, rotation_columns, to_local
from holotrain.env.reference import ReferenceFrame, ReferenceWindows
from holotrain.env.sim import RobotState

ANCHOR_DIM = 9


@dataclass(frozen=True)
class ObsLayout:
    """Widths and slices of the flat observation vectors; `terms` maps a term name to its (start, stop)."""

    num_dofs: int
    num_bodies: int
    horizon: int
    anchor: bool = False  # the anchor pose difference follows proprioception

    @property
    def num_frames(self) -> int:
        return self.horizon + 1

    @property
    def terms(self) -> dict[str, tuple[int, int]]:
        j, f = self.num_dofs, self.num_frames
        widths = [("gravity", 3), ("ang_vel", 3), ("joint_pos", j), ("joint_vel", j), ("prev_action", j),
                  *([("anchor", ANCHOR_DIM)] if self.anchor else []),
                  ("ref_gravity", 3 * f), ("ref_lin_vel", 3 * f), ("ref_ang_vel", 3 * f),
                  ("ref_joint_pos", j * f), ("ref_height", f)]
        out, start = {}, 0
        for name, w in widths:
            out[name] = (start, start + w)
            start += w
        return out

    @property
    def proprio_dim(self) -> int:
        """Everything before the reference terms (with the anchor term when the actor has it)."""
        return 6 + 3 * self.num_dofs + (ANCHOR_DIM if self.anchor else 0)

    @property
    def ref_dim(self) -> int:
        return (9 + self.num_dofs + 1) * self.num_frames

    @property
    def obs_dim(self) -> int:
        return self.proprio_dim + self.ref_dim

    @property
    def ref_slice(self) -> tuple[int, int]:
        return (self.proprio_dim, self.obs_dim)

    @property
    def priv_dim(self) -> int:
        return ANCHOR_DIM + 15 + 15 * self.num_bodies

    @property
    def critic_dim(self) -> int:
        return self.obs_dim + self.priv_dim

    def noise_scale(self, cfg: ObservationConfig) -> np.ndarray:
        """Half-width of the actor's uniform noise per observation entry, (obs_dim,)."""
        per_term = {"gravity": cfg.gravity_noise, "ang_vel": cfg.ang_vel_noise,
                    "joint_pos": cfg.joint_pos_noise, "joint_vel": cfg.joint_vel_noise, "prev_action": 0.0,
                    "ref_gravity": cfg.ref_gravity_noise, "ref_lin_vel": cfg.ref_lin_vel_noise,
                    "ref_ang_vel": cfg.ref_ang_vel_noise, "ref_joint_pos": cfg.ref_joint_pos_noise,
                    "ref_height": cfg.ref_height_noise, "anchor": cfg.anchor_noise}
        scale = np.zeros(self.obs_dim)
        for name, (a, b) in self.terms.items():
            scale[a:b] = per_term[name]
        return scale


def proprio_obs(state: RobotState, default_dof_pos: np.ndarray, prev_action: np.ndarray) -> np.ndarray:
    """[g_proj, ω_root (pelvis frame), q − q0, q̇, a_{t−1}] → (N, 93). default_dof_pos (N, 29) per env."""
    return np.concatenate([
        projected_gravity(state.root_quat_w), state.root_ang_vel_b, state.dof_pos - default_dof_pos,
        state.dof_vel, prev_action,
    ], axis=-1)


def reference_obs(windows: ReferenceWindows, rows: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """Reference terms of windows `rows (N,)` at frames (N, K) (K = H + 1), term-major → (N, K·39)."""
    r = rows[:, None]
    n, k = frames.shape
    quat = windows.body_quat_w[r, frames, 0]  # (N, K, 4): the pelvis
    # Gravity, linear and angular velocity of every frame in its pelvis frame, as one rotation (N, K, 3, 3).
    v = np.stack([np.broadcast_to(GRAVITY_W, (n, k, 3)), windows.body_lin_vel_w[r, frames, 0],
                  windows.body_ang_vel_w[r, frames, 0]], axis=2)
    local = to_local(quat[:, :, None], v)
    return np.concatenate([
        local.transpose(0, 2, 1, 3).reshape(n, -1),
        windows.dof_pos[r, frames].reshape(n, -1),
        windows.body_pos_w[r, frames, 0, 2],
    ], axis=-1)


def anchor_obs(state: RobotState, ref: ReferenceFrame, anchor: int) -> np.ndarray:
    """The reference anchor body's position in the robot anchor's frame (3) m and the rotation
    robot-anchor⁻¹ ⊗ reference-anchor as 6D (6) → (N, 9)."""
    qa, qa_ref = state.body_quat_w[:, anchor], ref.body_quat_w[:, anchor]
    anchor_pos = to_local(qa, ref.body_pos_w[:, anchor] - state.body_pos_w[:, anchor])
    return np.concatenate([anchor_pos, rot6d(rot.quat_mul(rot.quat_conj(qa), qa_ref))], axis=-1)


def privileged_obs(state: RobotState, ref: ReferenceFrame, anchor: int,
                   anchor_terms: np.ndarray | None = None) -> np.ndarray:
    """Anchor pose difference, heading-aligned reference root, exact link states → (N, 9 + 15 + 15·B).
    `anchor_terms`: `anchor_obs` already computed for the actor."""
    n = state.root_pos_w.shape[0]
    if anchor_terms is None:
        anchor_terms = anchor_obs(state, ref, anchor)
    # The reference root and then every link as rows of one batch (N, 1 + B, ·), each row (position relative
    # to the robot pelvis, the two rotation-matrix columns of the 6D form, linear and angular velocity): one
    # rotation into the heading frame gives both terms in their layout.
    pos = np.concatenate([ref.body_pos_w[:, :1], state.body_pos_w], axis=1) - state.root_pos_w[:, None]
    quat = np.concatenate([ref.body_quat_w[:, :1], state.body_quat_w], axis=1)
    lin = np.concatenate([ref.body_lin_vel_w[:, :1], state.body_lin_vel_w], axis=1)
    ang = np.concatenate([ref.body_ang_vel_w[:, :1], state.body_ang_vel_w], axis=1)
    v = np.concatenate([pos[:, :, None], rotation_columns(quat), lin[:, :, None], ang[:, :, None]], axis=2)
    heading_rows = heading_to_local(rot.quat_yaw(state.root_quat_w), v)
    return np.concatenate([anchor_terms, heading_rows.reshape(n, -1)], axis=-1)
