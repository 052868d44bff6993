"""Inverse-dynamics feedforward: with a = 0 the robot holds the reference better than PD replay does, the
offsets reproduce the inverse-dynamics torques through the PD law, and a checkpointed environment keeps them."""

from __future__ import annotations

import math

import numpy as np

from holodata.core.robot import g1
from holotrain.env import EnvConfig, MotionListSource, TrackingEnv
from holotrain.env.config import TerminationConfig
from holotrain.env.feedforward import InverseDynamics
from tests.helpers import standing_motion


def _hold(offset: str, frames: int = 100) -> tuple[float, float]:
    """Mean joint error (rad) and final pelvis height error (m) of a = 0 on the standing reference for 2 s."""
    source = MotionListSource([standing_motion(frames=frames + 1)])
    cfg = EnvConfig.deployment(num_envs=1, num_threads=1, action_offset=offset,
                               terminations=TerminationConfig(enabled=False))
    env = TrackingEnv(source, cfg)
    env.reset(source.whole_clips([0]))
    errors = []
    for _ in range(frames - 1):
        out = env.step(np.zeros((1, 29)))
        errors.append(np.abs(out.state.dof_pos - out.ref.dof_pos).mean())
    return float(np.mean(errors)), float(abs(out.state.root_pos_w[0, 2] - out.ref.body_pos_w[0, 0, 2]))


def test_feedforward_holds_the_standing_pose_that_pd_replay_lets_sag():
    pd_joint, pd_height = _hold("reference")
    ff_joint, ff_height = _hold("feedforward")
    assert ff_joint < 0.5 * pd_joint, (ff_joint, pd_joint)
    assert ff_height < pd_height


def test_offsets_are_the_pd_targets_of_the_inverse_dynamics_torques():
    spec = g1()
    source = MotionListSource([standing_motion(frames=20)])
    clip = {k: v[0] for k, v in source.whole_clips([0]).items() if np.ndim(v) > 1}
    dq = InverseDynamics(spec).offsets(clip, source.fps)
    assert dq.shape == (20, 29) and np.isfinite(dq).all()
    # Standing still on both feet: the knees and hips carry weight, so their offsets are far from zero, and
    # the same at every frame.
    knees = [spec.joint_names.index(j) for j in ("left_knee_joint", "right_knee_joint")]
    assert np.abs(dq[:, knees]).min() > 0.01
    np.testing.assert_allclose(dq, dq[:1].repeat(20, axis=0), atol=1e-6)
    # Left and right mirror each other on a symmetric pose.
    np.testing.assert_allclose(dq[0, knees[0]], dq[0, knees[1]], rtol=1e-3)


def test_a_restored_environment_steps_with_the_same_offsets():
    source = MotionListSource([standing_motion(frames=120)])
    cfg = EnvConfig(num_envs=2, num_threads=1, episode_steps=40, action_offset="feedforward")
    a, b = TrackingEnv(source, cfg, seed=1), TrackingEnv(source, cfg, seed=1)
    a.reset()
    for _ in range(7):
        a.step(np.zeros((2, 29)))
    b.load_state_dict(a.state_dict())  # b never reset: its windows and offsets come from the state
    np.testing.assert_array_equal(a.windows.dof_ff, b.windows.dof_ff)
    zeros = np.zeros((2, 29))
    for _ in range(45):  # past an episode end, so that auto-reset windows get their offsets too
        oa, ob = a.step(zeros), b.step(zeros)
    np.testing.assert_array_equal(oa.obs, ob.obs)
    assert not math.isnan(float(np.abs(a.windows.dof_ff).sum()))
