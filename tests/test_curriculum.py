"""The randomisation curriculum: level 0 is the nominal episode, 1 the configured table, the level follows
the share of episodes that end without a failure, and an environment keeps its level across a checkpoint."""

from __future__ import annotations

import dataclasses

import numpy as np

from holotrain.env import CurriculumConfig, EnvConfig, MotionListSource, TrackingEnv
from holotrain.env.config import RandomizationConfig
from holotrain.env.curriculum import EPISODE_RANGES, at_level, next_level
from tests.helpers import standing_motion


def test_levels_scale_the_per_episode_ranges_only():
    r = RandomizationConfig()
    assert at_level(r, 1.0) == r
    zero = at_level(r, 0.0)
    assert zero.action_delay == (0, 0) and zero.push_lin_vel == (0.0, 0.0, 0.0) and zero.init_yaw == 0.0
    half = at_level(r, 0.5)
    assert half.action_delay == (0, 1) and half.init_lin_vel_xy == 0.25
    # Physical parameters are drawn once per environment and never scaled.
    for name in ("static_friction", "body_mass", "pd_gain_scale", "terrain_height"):
        assert getattr(zero, name) == getattr(r, name), name
    assert set(EPISODE_RANGES) <= {f.name for f in dataclasses.fields(r)}


def test_the_level_follows_how_many_episodes_survive():
    cfg = CurriculumConfig(enabled=True, step=0.1, raise_at=0.5, lower_at=0.2)
    assert next_level(cfg, 0.3, ended=10, failed=5) == 0.4  # half survived: harder
    assert np.isclose(next_level(cfg, 0.3, ended=10, failed=9), 0.2)  # 10 % survived: easier
    assert next_level(cfg, 0.3, ended=10, failed=7) == 0.3  # in between: stay
    assert next_level(cfg, 0.3, ended=0, failed=0) == 0.3  # nothing ended: no evidence
    assert next_level(cfg, 1.0, ended=4, failed=0) == 1.0 and next_level(cfg, 0.0, ended=4, failed=4) == 0.0
    assert next_level(dataclasses.replace(cfg, enabled=False), 0.3, ended=10, failed=0) == 0.3


def _env(level_start: float, seed: int = 0) -> TrackingEnv:
    source = MotionListSource([standing_motion(frames=200)])
    cfg = EnvConfig(num_envs=4, episode_steps=50, randomization=RandomizationConfig(terrain_height=(0.0, 0.0)),
                    curriculum=CurriculumConfig(enabled=True, start=level_start))
    return TrackingEnv(source, cfg, seed=seed)


def test_level_zero_starts_on_the_reference_and_a_checkpoint_keeps_the_level():
    env = _env(0.0)
    env.reset()
    w = env.windows
    s = env.sim.state()
    # No perturbation at level 0, although the configured table has ±5 cm, ±0.1 rad, ±0.5 m/s.
    np.testing.assert_allclose(s.root_pos_w, w.root_pos_w[:, 0], atol=1e-9)
    np.testing.assert_allclose(s.dof_pos, w.dof_pos[:, 0], atol=1e-9)
    assert env.delay.max() == 0
    env.set_curriculum_level(1.0)
    env.reset()
    s = env.sim.state()
    assert np.abs(s.root_pos_w - env.windows.root_pos_w[:, 0]).max() > 1e-3
    saved = env.state_dict()
    other = _env(0.0)
    other.reset()
    other.load_state_dict(saved)
    assert other.curriculum_level == 1.0 and other._episode_rand == env._episode_rand
    zeros = np.zeros((4, 29))
    a, b = env.step(zeros), other.step(zeros)
    np.testing.assert_array_equal(a.obs, b.obs)
