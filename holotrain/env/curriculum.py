"""Randomisation curriculum: the per-episode perturbations ramped from nominal towards their configured ranges
as the policy learns to survive them.

The level ℓ ∈ [0, 1] scales every per-episode range of `RandomizationConfig` (initial-state perturbations,
push velocities, the upper action delay): ℓ = 0 starts each episode exactly at the reference state with no
pushes or delay, ℓ = 1 is the configured table. Physical parameters (masses, friction, gains, terrain) are
drawn once per environment and are not scaled. After each iteration the level moves by `step` up when at
least `raise_at` of the episodes that ended did so without a failure (time-outs and window ends), down when
fewer than `lower_at` did, as legged-gym's terrain curriculum moves a robot by how far it got.
"""

from __future__ import annotations

import dataclasses

from holotrain.env.config import CurriculumConfig, RandomizationConfig

# The RandomizationConfig fields drawn per episode that the level scales (symmetric half-widths).
EPISODE_RANGES = ("init_root_xy", "init_root_z", "init_roll_pitch", "init_yaw", "init_lin_vel_xy",
                  "init_lin_vel_z", "init_joint_pos", "push_lin_vel", "push_ang_vel")


def at_level(cfg: RandomizationConfig, level: float) -> RandomizationConfig:
    """`cfg` with its per-episode ranges scaled by `level` (the action delay's upper bound rounded)."""
    def scale(v):
        return tuple(level * x for x in v) if isinstance(v, tuple) else level * v

    lo, hi = cfg.action_delay
    return dataclasses.replace(cfg, **{k: scale(getattr(cfg, k)) for k in EPISODE_RANGES},
                               action_delay=(lo, lo + round(level * (hi - lo))))


def next_level(cfg: CurriculumConfig, level: float, ended: int, failed: int) -> float:
    """The level after an iteration in which `ended` episodes ended, `failed` of them by a failure."""
    if not cfg.enabled or ended == 0:
        return level
    survived = 1.0 - failed / ended
    if survived >= cfg.raise_at:
        level += cfg.step
    elif survived < cfg.lower_at:
        level -= cfg.step
    return min(max(level, 0.0), 1.0)
