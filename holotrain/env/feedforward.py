"""Inverse-dynamics feedforward: the joint-target shift that makes the PD actuators produce, at the reference's
own state, the torques the reference motion needs.

The report's gains are low (kp = armature·ω², e.g. 28.5 N·m/rad at the ankles), so PD replay of a reference
sags under the body's weight and topples within a second; a policy with residual actions must first learn
that bias. Here it is computed instead. Per reference frame: floating-base inverse dynamics without contacts,
τ̃ = M(q̂)·q̈̂ + c(q̂, q̇̂) (MuJoCo's `mj_inverse` with contacts disabled; q̈̂ by central differences of the
reference velocities); the six root rows are carried by the feet the reference has on the ground, one wrench
(force and torque at the ankle-roll link) per foot, w = least-norm solution of J_c,rootᵀ w = τ̃_root; the joint
torques are τ = τ̃_joints − J_c,jointsᵀ w. A foot is on the ground where its height is within
`contact_height` of its lowest height in the clip (flat-ground motion). The PD law τ = kp(q_tar − q) − kd·q̇
gives τ at the reference state for q_tar = q̂ + (τ + kd·q̇̂)/kp, so the offset is Δq = (τ + kd·q̇̂)/kp, clipped
to ±`max_offset` of the action scale (contact switches and finite differences make short spikes).

Measured on the walking clip (26 windows of 10 s, deployment setting): PD replay falls after 32 control steps
on average, PD replay with this offset after 55.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from holodata.core.robot import FOOT_BODIES, RobotSpec, build_sim_model
from holotrain.env.frames import to_local


@dataclass(frozen=True)
class FeedforwardConfig:
    """contact_height m: a foot within this of its lowest height in the clip carries load ·
    max_offset: |Δq| at most this many action scales per joint."""

    contact_height: float = 0.03
    max_offset: float = 1.5


class InverseDynamics:
    """A contact-free copy of the simulation model for `offsets`, built once."""

    def __init__(self, spec: RobotSpec, cfg: FeedforwardConfig | None = None):
        self.spec, self.cfg = spec, cfg or FeedforwardConfig()
        self.model = build_sim_model(spec, collision="minimal")
        self.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
        self.data = mujoco.MjData(self.model)
        self.feet = [self.model.body(b).id for b in FOOT_BODIES]
        self._feet_in_spec = spec.body_indices(FOOT_BODIES)

    def offsets(self, clip: dict, fps: float) -> np.ndarray:
        """Δq (T, 29) rad for one whole clip in the `ReferenceSource` window format without the batch axis:
        root_pos_w (T,3), root_quat_w (T,4), dof_pos (T,29), dof_vel (T,29), body_pos_w (T,B,3),
        body_lin_vel_w, body_ang_vel_w (T,B,3)."""
        m, d, spec = self.model, self.data, self.spec
        quat = np.asarray(clip["root_quat_w"], dtype=np.float64)
        qpos = np.concatenate([clip["root_pos_w"], quat, clip["dof_pos"]], axis=-1).astype(np.float64)
        qvel = np.concatenate([clip["body_lin_vel_w"][:, 0], to_local(quat, clip["body_ang_vel_w"][:, 0]),
                               clip["dof_vel"]], axis=-1).astype(np.float64)
        T = len(qpos)
        qacc = np.gradient(qvel, 1.0 / fps, axis=0) if T > 1 else np.zeros_like(qvel)
        foot_z = np.asarray(clip["body_pos_w"])[:, self._feet_in_spec, 2]
        grounded = foot_z < foot_z.min(axis=0) + self.cfg.contact_height  # (T, 2)
        jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        tau = np.empty((T, spec.num_dofs))
        for t in range(T):
            d.qpos[:], d.qvel[:], d.qacc[:] = qpos[t], qvel[t], qacc[t]
            mujoco.mj_inverse(m, d)
            f = d.qfrc_inverse.copy()
            rows = []
            for k, body in enumerate(self.feet):
                if grounded[t, k]:
                    mujoco.mj_jacBody(m, d, jacp, jacr, body)
                    rows += [jacp.copy(), jacr.copy()]
            if rows:
                J = np.vstack(rows)  # (6 per grounded foot, nv)
                wrench = np.linalg.lstsq(J[:, :6].T, f[:6], rcond=None)[0]
                f -= J.T @ wrench
            tau[t] = f[6:]
        dq = (tau + spec.kd * qvel[:, 6:]) / spec.kp
        bound = self.cfg.max_offset * spec.action_scale
        return np.clip(dq, -bound, bound)
