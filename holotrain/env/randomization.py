"""Domain randomisation (report, "Domain Randomization" table) on per-environment MuJoCo models.

Physical parameters are drawn once per environment (`sample_physics`, `apply_physics`); initial-state
perturbations, the action delay and pushes per episode. With randomisation disabled every draw is the
nominal value, so one code path serves training and deployment.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from holodata.core import rotations as rot
from holotrain.env.config import RandomizationConfig


def _u(rng: np.random.Generator, lo_hi: tuple[float, float], size) -> np.ndarray:
    return rng.uniform(lo_hi[0], lo_hi[1], size)


def _sym(rng: np.random.Generator, half: np.ndarray | float, size) -> np.ndarray:
    """U(−half, half) per entry."""
    return rng.uniform(-1.0, 1.0, size) * np.asarray(half)


@dataclass(frozen=True)
class PhysicsParams:
    """Per-environment physical parameters, N first.

    friction (N,) MuJoCo sliding coefficient · damping_ratio (N,) contact solref damping ratio ·
    default_dof_offset (N, 29) rad · pelvis_mass, torso_mass (N,) kg offsets · torso_com (N, 3) m ·
    kp_scale, kd_scale (N, 29) · terrain_amplitude (N,) m.
    """

    friction: np.ndarray
    damping_ratio: np.ndarray
    default_dof_offset: np.ndarray
    pelvis_mass: np.ndarray
    torso_mass: np.ndarray
    torso_com: np.ndarray
    kp_scale: np.ndarray
    kd_scale: np.ndarray
    terrain_amplitude: np.ndarray


def restitution_to_damping_ratio(e: np.ndarray) -> np.ndarray:
    """Damping ratio ζ of MuJoCo's contact spring-damper whose bounce has restitution e ∈ [0, 1).

    A damped oscillator released at contact separates with e = exp(−ζπ/√(1−ζ²)), so ζ = −ln e/√(π² + ln²e);
    e = 0 is the critically damped (ζ = 1) MuJoCo default.
    """
    e = np.asarray(e, dtype=np.float64)
    log_e = np.log(np.where(e > 0, e, 1.0))
    return np.where(e > 0, -log_e / np.sqrt(np.pi**2 + log_e**2), 1.0)


def sample_physics(cfg: RandomizationConfig, n: int, num_dofs: int, rng: np.random.Generator) -> PhysicsParams:
    """Draw N environments' physical parameters (nominal ones when randomisation is disabled)."""
    if not cfg.enabled:
        z, o = np.zeros(n), np.ones((n, num_dofs))
        return PhysicsParams(friction=np.ones(n), damping_ratio=np.ones(n),
                             default_dof_offset=np.zeros((n, num_dofs)), pelvis_mass=z, torso_mass=z.copy(),
                             torso_com=np.zeros((n, 3)), kp_scale=o, kd_scale=o.copy(), terrain_amplitude=z.copy())
    static = _u(rng, cfg.static_friction, n)
    # PhysX keeps dynamic ≤ static; MuJoCo has a single Coulomb coefficient per contact, for which the mean
    # of the two is used.
    dynamic = np.minimum(_u(rng, cfg.dynamic_friction, n), static)
    return PhysicsParams(
        friction=0.5 * (static + dynamic),
        damping_ratio=restitution_to_damping_ratio(_u(rng, cfg.restitution, n)),
        default_dof_offset=_u(rng, cfg.default_joint_pos, (n, num_dofs)),
        pelvis_mass=_u(rng, cfg.body_mass, n),
        torso_mass=_u(rng, cfg.body_mass, n),
        torso_com=np.stack([_u(rng, cfg.torso_com_x, n), _u(rng, cfg.torso_com_y, n),
                            _u(rng, cfg.torso_com_z, n)], axis=-1),
        kp_scale=_u(rng, cfg.pd_gain_scale, (n, num_dofs)),
        kd_scale=_u(rng, cfg.pd_gain_scale, (n, num_dofs)),
        terrain_amplitude=_u(rng, cfg.terrain_height, n),
    )


def apply_physics(model: mujoco.MjModel, nominal: mujoco.MjModel, p: PhysicsParams, i: int, pelvis: int,
                  torso: int) -> None:
    """Write environment i's parameters into its `model`, starting from the `nominal` values.

    Masses change with their inertias scaled alike (same shape, heavier link); the position actuator's
    force kp(u − q) − kd q̇ lives in gainprm[0] = kp, biasprm[1] = −kp, biasprm[2] = −kd.
    """
    model.geom_friction[:, 0] = p.friction[i]  # both geoms of every contact: MuJoCo mixes by max
    model.geom_solref[:, 1] = p.damping_ratio[i]
    for body, dm in ((pelvis, p.pelvis_mass[i]), (torso, p.torso_mass[i])):
        m0 = nominal.body_mass[body]
        m1 = max(m0 + dm, 0.1 * m0)
        model.body_mass[body] = m1
        model.body_inertia[body] = nominal.body_inertia[body] * (m1 / m0)
    model.body_ipos[torso] = nominal.body_ipos[torso] + p.torso_com[i]
    kp = nominal.actuator_gainprm[:, 0] * p.kp_scale[i]
    model.actuator_gainprm[:, 0] = kp
    model.actuator_biasprm[:, 1] = -kp
    model.actuator_biasprm[:, 2] = nominal.actuator_biasprm[:, 2] * p.kd_scale[i]
    # Derived constants (subtree masses, inverse weights for constraint regularisation) follow the masses.
    mujoco.mj_setConst(model, mujoco.MjData(model))


def sample_delays(cfg: RandomizationConfig, n: int, rng: np.random.Generator) -> np.ndarray:
    """Action delay in control steps per episode, U{lo..hi} (0 when disabled)."""
    if not cfg.enabled:
        return np.zeros(n, dtype=np.int64)
    return rng.integers(cfg.action_delay[0], cfg.action_delay[1] + 1, n)


def sample_push_steps(cfg: RandomizationConfig, n: int, control_dt: float, rng: np.random.Generator) -> np.ndarray:
    """Control steps until the next push, U[1, 3] s (never when disabled)."""
    if not cfg.enabled:
        return np.full(n, np.iinfo(np.int64).max)
    return np.maximum(np.round(_u(rng, cfg.push_interval_s, n) / control_dt), 1).astype(np.int64)


def sample_push(cfg: RandomizationConfig, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """World-frame root velocity kicks: linear (n, 3) m/s and angular (n, 3) rad/s."""
    return _sym(rng, cfg.push_lin_vel, (n, 3)), _sym(rng, cfg.push_ang_vel, (n, 3))


def perturb_initial_state(cfg: RandomizationConfig, qpos: np.ndarray, qvel: np.ndarray, lower: np.ndarray,
                          upper: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The reference start state (qpos (n, 36), qvel (n, 35)) with the table's perturbations.

    Root position ±(5, 5, 1) cm; orientation by world-frame roll, pitch ±0.1 and yaw ±0.2 rad; root linear
    velocity ±(0.5, 0.5, 0.2) m/s (world); joint positions ±0.1 rad, kept inside the joint limits.
    """
    if not cfg.enabled:
        return qpos, qvel
    n = qpos.shape[0]
    qpos, qvel = qpos.copy(), qvel.copy()
    qpos[:, 0:3] += _sym(rng, [cfg.init_root_xy, cfg.init_root_xy, cfg.init_root_z], (n, 3))
    euler = _sym(rng, [cfg.init_roll_pitch, cfg.init_roll_pitch, cfg.init_yaw], (n, 3))
    delta = rot.quat_from_euler(euler[:, ::-1], "ZYX")  # R = Rz(yaw)·Ry(pitch)·Rx(roll)
    qpos[:, 3:7] = rot.quat_normalize(rot.quat_mul(delta, qpos[:, 3:7]))
    qvel[:, 0:3] += _sym(rng, [cfg.init_lin_vel_xy, cfg.init_lin_vel_xy, cfg.init_lin_vel_z], (n, 3))
    qpos[:, 7:] = np.clip(qpos[:, 7:] + _sym(rng, cfg.init_joint_pos, (n, qpos.shape[1] - 7)), lower, upper)
    return qpos, qvel
