"""Sequence PPO: GAE by hand, the rollout/update consistency under the episode mask, time-out bootstrapping,
the sliding-window baseline's prefixes, the loss and the KL-adaptive learning rate."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from holotrain import ppo
from holotrain.policy import Policy
from tests.helpers import TINY_PPO as TINY
from tests.helpers import ScriptedEnv, tiny_policy


def rollout_of(env: ScriptedEnv, steps: int, seed: int = 0, policy: Policy | None = None):
    policy = policy or tiny_policy(seed)
    first = env.reset()
    policy.update_normalizers(torch.as_tensor(first.obs, dtype=torch.float32),
                              torch.as_tensor(first.critic_obs, dtype=torch.float32))
    rollout, last, stats = ppo.collect_rollout(policy, env, first, steps, torch.Generator().manual_seed(seed))
    return policy, rollout, last, stats


def test_gae_hand_computed_with_timeout_and_termination():
    # Row 0: a time-out at t = 1 (bootstrapped from its final value 10) and a failure at t = 3.
    # Row 1: no episode end; the last step bootstraps from the value after the segment (5).
    rewards = torch.tensor([[1.0, 2.0, 3.0, 4.0], [1.0, 1.0, 1.0, 1.0]])
    values = torch.tensor([[0.5, 1.0, 1.5, 2.0], [0.0, 0.0, 0.0, 0.0]])
    next_values = torch.tensor([[1.0, 10.0, 2.0, 7.0], [0.0, 0.0, 0.0, 5.0]])
    terminated = torch.tensor([[False, False, False, True], [False] * 4])
    dones = torch.tensor([[False, True, False, True], [False] * 4])
    adv, ret = ppo.gae(rewards, values, next_values, terminated, dones, gamma=0.9, lam=0.5)
    # δ = r + 0.9 (1 − term) V' − V:  row 0: 1.4, 10.0, 3.3, 2.0;  row 1: 1, 1, 1, 5.5
    # A_t = δ_t + 0.45 (1 − done_t) A_{t+1}
    expected = torch.tensor([[1.4 + 0.45 * 10.0, 10.0, 3.3 + 0.45 * 2.0, 2.0],
                             [2.1536875, 2.56375, 3.475, 5.5]])
    torch.testing.assert_close(adv, expected)
    torch.testing.assert_close(ret, expected + values)


def test_sequence_forward_reproduces_rollout_log_probs_across_episode_ends():
    # Ends at several places, including two in one env and one at the first step; T > context so the
    # context window is exercised too.
    env = ScriptedEnv(4, terminate={(0, 3), (1, 0), (2, 9)}, truncate={(0, 7), (3, 5)})
    policy, rollout, _, _ = rollout_of(env, steps=12)
    assert rollout.obs.shape == (4, 12, TINY.obs_dim) and rollout.dones.sum() == 5
    with torch.no_grad():
        out = policy.forward_sequence(rollout.obs, rollout.dones)
        log_prob = policy.distribution(out.mean).log_prob(rollout.actions).sum(-1)
    torch.testing.assert_close(log_prob, rollout.log_probs, atol=1e-5, rtol=0)
    torch.testing.assert_close(out.mean, rollout.means, atol=1e-5, rtol=0)


def test_episode_mask_blocks_attention_across_episode_ends():
    """Changing the tokens of an earlier episode must not change any later episode's action."""
    env = ScriptedEnv(2, terminate={(0, 4)}, truncate={(1, 6)})
    policy, rollout, _, _ = rollout_of(env, steps=10)
    with torch.no_grad():
        base = policy.forward_sequence(rollout.obs, rollout.dones).mean
        obs = rollout.obs.clone()
        obs[0, :5] += 3.0  # env 0's first episode: steps 0..4
        obs[1, :7] -= 3.0  # env 1's first episode: steps 0..6
        moved = policy.forward_sequence(obs, rollout.dones).mean
    torch.testing.assert_close(moved[0, 5:], base[0, 5:])
    torch.testing.assert_close(moved[1, 7:], base[1, 7:])
    assert not torch.allclose(moved[0, :5], base[0, :5])  # the edited tokens themselves did change


def test_timeouts_bootstrap_from_the_final_state_and_failures_not_at_all():
    env = ScriptedEnv(3, terminate={(1, 2)}, truncate={(0, 2)})
    policy, rollout, _, _ = rollout_of(env, steps=4)
    with torch.no_grad():
        final_v = policy.value(torch.as_tensor(env.finals[2][0], dtype=torch.float32))
        next_v = policy.value(rollout.critic_obs[0, 3])
    assert rollout.next_values[0, 2] == pytest.approx(float(final_v), abs=1e-6)
    assert rollout.next_values[0, 2] != pytest.approx(float(next_v), abs=1e-3)
    # Where nothing ended, V' is the value of the next step's observation.
    torch.testing.assert_close(rollout.next_values[2, :3], rollout.values[2, 1:])
    assert rollout.terminated[1, 2] and rollout.dones[1, 2] and rollout.dones[0, 2] and not rollout.terminated[0, 2]


def test_prefix_windows_give_each_step_the_context_it_acted_with():
    env = ScriptedEnv(3, terminate={(0, 5)}, truncate={(2, 1), (2, 10)})
    policy, rollout, _, _ = rollout_of(env, steps=14)
    obs, dones = ppo.prefix_windows(rollout, TINY.context)
    assert obs.shape == (3 * 14, TINY.context, TINY.obs_dim)
    with torch.no_grad():
        last = policy.forward_sequence(obs, dones).mean[:, -1]
    torch.testing.assert_close(last.view(3, 14, -1), rollout.means, atol=1e-5, rtol=0)


def test_update_improves_the_surrogate_and_keeps_parameters_finite():
    env = ScriptedEnv(8, terminate={(0, 3), (5, 9)}, truncate={(2, 6)})
    policy, rollout, _, _ = rollout_of(env, steps=10)
    rollout.advantages, rollout.returns = ppo.gae(rollout.rewards, rollout.values, rollout.next_values,
                                                  rollout.terminated, rollout.dones, 0.99, 0.95)
    cfg = ppo.PPOConfig(minibatches=4, epochs=2, actor_lr=1e-3, critic_lr=1e-3)
    opt = ppo.make_optimizer(policy, cfg)
    critic_before = policy.critic[0].weight.detach().clone()
    _, stats = ppo.update(policy, opt, rollout, cfg, 1.0, torch.Generator().manual_seed(0))
    assert all(np.isfinite(v) for v in stats.values())
    assert all(torch.isfinite(p).all() for p in policy.parameters())
    assert not torch.equal(policy.critic[0].weight, critic_before)
    # After the update the policy prefers the advantaged actions: the surrogate on the same data is lower.
    with torch.no_grad():
        after = ppo.ppo_loss(policy, rollout, cfg, policy.std).surrogate
    assert after < 0.0  # at the old policy the surrogate is −mean(normalised A) = 0


def test_update_refuses_too_few_environments_for_the_minibatches():
    env = ScriptedEnv(2, set(), set())
    policy, rollout, _, _ = rollout_of(env, steps=4)
    rollout.advantages, rollout.returns = rollout.rewards.clone(), rollout.rewards.clone()
    cfg = ppo.PPOConfig(minibatches=3)
    with pytest.raises(ValueError, match="cannot fill 3 minibatches"):
        ppo.update(policy, ppo.make_optimizer(policy, cfg), rollout, cfg, 1.0, torch.Generator())


def test_nan_loss_raises_before_the_optimiser_step():
    env = ScriptedEnv(2, set(), set())
    policy, rollout, _, _ = rollout_of(env, steps=4)
    rollout.advantages, rollout.returns = rollout.rewards.clone(), rollout.rewards.clone()
    rollout.returns[0, 1] = float("nan")
    cfg = ppo.PPOConfig(minibatches=1)
    opt = ppo.make_optimizer(policy, cfg)
    before = {k: v.clone() for k, v in policy.state_dict().items()}
    with pytest.raises(ppo.NonFiniteLoss, match="value"):
        ppo.update(policy, opt, rollout, cfg, 1.0, torch.Generator())
    for k, v in policy.state_dict().items():
        torch.testing.assert_close(v, before[k], msg=k)


def test_adaptive_lr_follows_the_kl():
    policy = tiny_policy()
    cfg = ppo.PPOConfig()
    opt = ppo.make_optimizer(policy, cfg)
    assert ppo.adapt_lr(opt, 1.0, 0.05, cfg) == pytest.approx(1 / 1.5)  # KL > 2 × 0.01
    assert ppo.adapt_lr(opt, 1.0, 0.001, cfg) == pytest.approx(1.5)  # KL < 0.01 / 2
    assert ppo.adapt_lr(opt, 1.0, 0.01, cfg) == 1.0
    assert opt.param_groups[0]["lr"] == pytest.approx(3e-5) and opt.param_groups[1]["lr"] == pytest.approx(5e-5)
    assert ppo.adapt_lr(opt, 100.0, 0.0, cfg) == 100.0  # bounded


def test_gaussian_kl_matches_torch():
    a = torch.distributions.Normal(torch.tensor([0.0, 1.0]), torch.tensor([1.0, 0.5]))
    b = torch.distributions.Normal(torch.tensor([0.3, 0.2]), torch.tensor([0.8, 0.9]))
    expected = torch.distributions.kl_divergence(a, b).sum()
    got = ppo.gaussian_kl(a.mean, b.mean, a.stddev, b.stddev)
    torch.testing.assert_close(got, expected)


def test_paper_defaults_are_the_reports():
    c = ppo.PPOConfig.paper()
    assert (c.rollout_steps, c.epochs, c.minibatches, c.gamma, c.lam, c.clip, c.entropy_coef, c.desired_kl,
            c.actor_lr, c.critic_lr) == (32, 3, 24, 0.99, 0.95, 0.2, 5e-3, 0.01, 3e-5, 5e-5)
    assert ppo.PPOConfig.compact().minibatches < c.minibatches
