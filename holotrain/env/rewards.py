"""Reward terms (report, "Reward" table): r_t = Σ_i w_i r_i(t), weights in `RewardConfig`.

Superscript p is the simulated robot (policy), g the reference (goal). Every term is a pure function of
batched arrays, N environments first; it returns the unweighted r_i (N,). "Root-relative" means expressed in
the pelvis frame of the same character: p_rel = R_rootᵀ(p_b − p_root), q_rel = q_root⁻¹ ⊗ q_b.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from holodata.core import rotations as rot
from holotrain.env.config import RewardConfig
from holotrain.env.frames import rotate, to_local
from holotrain.env.reference import ReferenceFrame
from holotrain.env.sim import RobotState


def root_relative_pos(body_pos_w: np.ndarray, root_pos_w: np.ndarray, root_quat_w: np.ndarray) -> np.ndarray:
    """Body positions (..., K, 3) in the root frame: R_rootᵀ(p_b − p_root); root (..., 3), (..., 4)."""
    return to_local(root_quat_w[..., None, :], body_pos_w - root_pos_w[..., None, :])


def root_relative_quat(body_quat_w: np.ndarray, root_quat_w: np.ndarray) -> np.ndarray:
    """Body orientations (..., K, 4) relative to the root (..., 4): q_root⁻¹ ⊗ q_b."""
    q = np.broadcast_to(rot.quat_conj(root_quat_w)[..., None, :], body_quat_w.shape)
    return rot.quat_mul(q, body_quat_w)


def alive(n: int) -> np.ndarray:
    """r_alive = 1."""
    return np.ones(n)


def key_body_pos(pos_rel: np.ndarray, ref_pos_rel: np.ndarray, sigma: float) -> np.ndarray:
    """exp(−(1/|B|) Σ_b ‖p^{p,rel}_b − p^{g,rel}_b‖² / σ²). pos_rel, ref_pos_rel (N, |B|, 3) m."""
    return np.exp(-np.mean(np.sum((pos_rel - ref_pos_rel) ** 2, axis=-1), axis=-1) / sigma**2)


def key_body_rot(quat_rel: np.ndarray, ref_quat_rel: np.ndarray, sigma: float) -> np.ndarray:
    """exp(−(1/|B|) Σ_b d_quat(q^{p,rel}_b, q^{g,rel}_b)² / σ²), d_quat the geodesic angle (rad)."""
    d = rot.quat_angle_between(quat_rel, ref_quat_rel)
    return np.exp(-np.mean(d**2, axis=-1) / sigma**2)


def key_body_vel(vel: np.ndarray, ref_vel: np.ndarray, sigma: float) -> np.ndarray:
    """exp(−(1/|B|) Σ_b ‖v^p_b − v^g_b‖² / σ²) for linear (m/s) or angular (rad/s) world velocities (N,|B|,3)."""
    return np.exp(-np.mean(np.sum((vel - ref_vel) ** 2, axis=-1), axis=-1) / sigma**2)


def velocity_ratio(vel: np.ndarray, ref_vel: np.ndarray, eps: float) -> np.ndarray:
    """ρ(v^p, v^g) = ‖v^p − v^g‖ / (‖v^g‖ + ε): the error relative to the reference speed. (N, 3) → (N,)."""
    return np.linalg.norm(vel - ref_vel, axis=-1) / (np.linalg.norm(ref_vel, axis=-1) + eps)


def root_vel_ratio(vel: np.ndarray, ref_vel: np.ndarray, eps: float, sigma: float) -> np.ndarray:
    """exp(−ρ(v^p, v^g)² / σ²) of the root velocity, each in its own pelvis frame (N, 3)."""
    return np.exp(-velocity_ratio(vel, ref_vel, eps) ** 2 / sigma**2)


def anchor_pos(pos_w: np.ndarray, ref_pos_w: np.ndarray, sigma: float) -> np.ndarray:
    """exp(−‖p^p_anchor − p^g_anchor‖² / σ²) of the anchor body in the world frame (N, 3) m: the one term
    that sees the robot leave the reference's path (every other position term is root-relative)."""
    return np.exp(-np.sum((pos_w - ref_pos_w) ** 2, axis=-1) / sigma**2)


def five_point_local(body_pos_w: np.ndarray, body_quat_w: np.ndarray, root: int, points: np.ndarray,
                     torso: int, torso_offset: float) -> np.ndarray:
    """The five points of B5 in the pelvis frame, (..., 5, 3) from bodies (..., B, ·); the torso's point is
    lifted `torso_offset` m along the torso's z axis. `points` are body indices of B5 and must contain
    `torso`."""
    pos = body_pos_w[..., points, :]  # fancy indexing: a copy
    k = int(np.flatnonzero(points == torso)[0])
    z = np.broadcast_to(np.array([0.0, 0.0, torso_offset]), pos[..., k, :].shape)
    pos[..., k, :] += rotate(body_quat_w[..., torso, :], z)
    return root_relative_pos(pos, body_pos_w[..., root, :], body_quat_w[..., root, :])


def five_point(local: np.ndarray, ref_local: np.ndarray, sigma: float) -> np.ndarray:
    """exp(−(1/5) Σ_{b∈B5} ‖p^{p,local}_b − p^{g,local}_b‖² / σ²). local, ref_local (N, 5, 3) m."""
    return np.exp(-np.mean(np.sum((local - ref_local) ** 2, axis=-1), axis=-1) / sigma**2)


def action_rate(action: np.ndarray, prev_action: np.ndarray) -> np.ndarray:
    """‖a_t − a_{t−1}‖² over the 29 normalised actions."""
    return np.sum((action - prev_action) ** 2, axis=-1)


def joint_acc(dof_acc: np.ndarray) -> np.ndarray:
    """‖q̈_t‖² in rad²/s⁴."""
    return np.sum(dof_acc**2, axis=-1)


def joint_limit(dof_pos: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Σ_j 𝟙[q_j ∉ [q_j^min, q_j^max]]: the number of joints outside their limits."""
    return np.sum((dof_pos < lower) | (dof_pos > upper), axis=-1).astype(np.float64)


def undesired_contacts(contact_force: np.ndarray, allowed: np.ndarray, threshold: float) -> np.ndarray:
    """Σ_{c∉C_allow} 𝟙[‖F_c‖ > F_th]: bodies other than the allowed ones in contact. contact_force (N, B) N,
    allowed (B,) bool."""
    return np.sum((contact_force > threshold) & ~allowed, axis=-1).astype(np.float64)


@dataclass(frozen=True)
class RewardBodies:
    """Body indices (into the 30 MJCF bodies) and joint limits the reward terms use."""

    key: np.ndarray  # B, the key bodies
    five_point: np.ndarray  # B5
    torso: int
    anchor: int  # the anchor body of `anchor_pos`
    allowed_contacts: np.ndarray  # (B_all,) bool
    dof_lower: np.ndarray  # (29,) after RewardConfig.joint_limit_factor
    dof_upper: np.ndarray


def compute_rewards(cfg: RewardConfig, bodies: RewardBodies, state: RobotState, ref: ReferenceFrame,
                    action: np.ndarray, prev_action: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Total reward (N,) and every unweighted term (N,) by name."""
    k = bodies.key
    # Robot and reference stacked on a leading axis (2, N, ...), so that each transform runs once for both.
    pos, quat = np.stack([state.body_pos_w, ref.body_pos_w]), np.stack([state.body_quat_w, ref.body_quat_w])
    root_q = quat[:, :, 0]
    rel = root_relative_pos(pos[:, :, k], pos[:, :, 0], root_q)
    qrel = root_relative_quat(quat[:, :, k], root_q)
    local = five_point_local(pos, quat, 0, bodies.five_point, bodies.torso, cfg.five_point_torso_offset)
    # Root linear and angular velocity, each side in its own pelvis frame: (2, N, 2, 3).
    root_vel = to_local(root_q[:, :, None], np.stack([
        np.stack([state.body_lin_vel_w[:, 0], state.body_ang_vel_w[:, 0]], axis=1),
        np.stack([ref.body_lin_vel_w[:, 0], ref.body_ang_vel_w[:, 0]], axis=1)]))
    terms = {
        "alive": alive(action.shape[0]),
        "key_body_pos": key_body_pos(rel[0], rel[1], cfg.key_body_pos_sigma),
        "key_body_rot": key_body_rot(qrel[0], qrel[1], cfg.key_body_rot_sigma),
        "key_body_lin_vel": key_body_vel(state.body_lin_vel_w[:, k], ref.body_lin_vel_w[:, k],
                                         cfg.key_body_lin_vel_sigma),
        "key_body_ang_vel": key_body_vel(state.body_ang_vel_w[:, k], ref.body_ang_vel_w[:, k],
                                         cfg.key_body_ang_vel_sigma),
        "root_lin_vel_ratio": root_vel_ratio(root_vel[0, :, 0], root_vel[1, :, 0], cfg.ratio_eps,
                                             cfg.root_ratio_sigma),
        "root_ang_vel_ratio": root_vel_ratio(root_vel[0, :, 1], root_vel[1, :, 1], cfg.ratio_eps,
                                             cfg.root_ratio_sigma),
        "five_point": five_point(local[0], local[1], cfg.five_point_sigma),
        "anchor_pos": anchor_pos(state.body_pos_w[:, bodies.anchor], ref.body_pos_w[:, bodies.anchor],
                                 cfg.anchor_pos_sigma),
        "action_rate": action_rate(action, prev_action),
        "joint_acc": joint_acc(state.dof_acc),
        "joint_limit": joint_limit(state.dof_pos, bodies.dof_lower, bodies.dof_upper),
        "undesired_contacts": undesired_contacts(state.contact_force, bodies.allowed_contacts,
                                                 cfg.contact_force_threshold),
    }
    weights = cfg.weights()
    total = sum(weights[name] * value for name, value in terms.items())
    return total, terms
