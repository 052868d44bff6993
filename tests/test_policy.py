"""The MoE Transformer policy: step with the ring KV cache == sequence forward, routing, losses, counts."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from holodata.core.errors import HoloError
from holotrain.config import PolicyConfig
from holotrain.moe import MoE, Routing, dead_expert_loss
from holotrain.normalizer import Normalizer
from holotrain.policy import AuxTargets, Policy, load_policy, param_counts, save_policy
from tests.helpers import TINY, make_policy

torch.set_num_threads(1)

def step_through(policy: Policy, obs: torch.Tensor, dones: torch.Tensor) -> torch.Tensor:
    """Act token by token like a rollout: reset the envs whose episode ended after each step."""
    cache = policy.new_cache(obs.shape[0])
    means = []
    for t in range(obs.shape[1]):
        means.append(policy.step(obs[:, t], cache))
        cache.reset(dones[:, t])
    return torch.stack(means, 1)


# 3 envs x top-2 < 8 experts: the step gathers expert weights; 6 envs: it groups tokens by expert.
@pytest.mark.parametrize("n_layers,B", [(1, 3), (2, 3), (1, 6)])
def test_step_with_cache_equals_sequence_forward_across_episode_resets(n_layers, B):
    policy = make_policy(dataclasses.replace(TINY, n_layers=n_layers))
    g = torch.Generator().manual_seed(1)
    T = 30  # T > context, so windows slide inside long episodes too
    obs = torch.randn(B, T, TINY.obs_dim, generator=g)
    dones = torch.zeros(B, T, dtype=torch.bool)
    dones[0, [4, 5, 17]] = True  # includes a one-token episode
    dones[1, 20] = True  # env 2 runs one episode of 30 tokens
    with torch.no_grad():
        seq = policy.forward_sequence(obs, dones).mean
        stepped = step_through(policy, obs, dones)
    assert torch.allclose(stepped, seq, atol=1e-5, rtol=0)
    # Guard against a vacuous pass: the context really changes the outputs.
    with torch.no_grad():
        alone = policy.forward_sequence(obs, torch.ones(B, T, dtype=torch.bool)).mean
    assert (alone - seq).abs().max() > 1e-3


def test_step_after_ring_wraps_equals_recomputing_last_context_tokens():
    policy = make_policy()
    C = TINY.context
    obs = torch.randn(2, 3 * C + 3, TINY.obs_dim, generator=torch.Generator().manual_seed(2))
    cache = policy.new_cache(2)
    with torch.no_grad():
        for t in range(obs.shape[1]):
            mean = policy.step(obs[:, t], cache)
            if t >= C:
                window = obs[:, t - C + 1: t + 1]
                fresh = policy.forward_sequence(window, torch.zeros(2, C, dtype=torch.bool)).mean[:, -1]
                assert torch.allclose(mean, fresh, atol=1e-5, rtol=0), t
    assert cache.pos.tolist() == [3 * C + 3] * 2  # RoPE position kept counting past the ring


def test_reset_clears_only_the_given_envs():
    policy = make_policy()
    obs = torch.randn(3, 5, TINY.obs_dim, generator=torch.Generator().manual_seed(3))
    cache = policy.new_cache(3)
    with torch.no_grad():
        for t in range(5):
            policy.step(obs[:, t], cache)
        k_before = cache.k.clone()
        cache.reset(torch.tensor([1]))
        assert cache.pos.tolist() == [5, 0, 5]
        assert cache.k[1].abs().sum() == 0 and torch.equal(cache.k[[0, 2]], k_before[[0, 2]])
        after = policy.step(obs[:, 0], cache)
        first = policy.step(obs[1:2, 0], policy.new_cache(1))
    assert torch.allclose(after[1], first[0], atol=1e-6)


def test_routing_depends_only_on_the_reference_part():
    policy = make_policy()
    lo, hi = TINY.ref_slice
    g = torch.Generator().manual_seed(4)
    obs = torch.randn(2, 12, TINY.obs_dim, generator=g)
    dones = torch.zeros(2, 12, dtype=torch.bool)
    other = obs.clone()
    other[..., :lo] = torch.randn(2, 12, lo, generator=g)  # proprioception only
    with torch.no_grad():
        a, b = policy.forward_sequence(obs, dones), policy.forward_sequence(other, dones)
        assert not torch.allclose(a.mean, b.mean)
        assert torch.equal(a.routing[0].experts, b.routing[0].experts)
        assert torch.equal(a.routing[0].scores, b.routing[0].scores)
        ref_changed = obs.clone()
        ref_changed[..., lo:hi] += 1.0
        c = policy.forward_sequence(ref_changed, dones)
    assert not torch.allclose(a.routing[0].scores, c.routing[0].scores)


def test_grouped_and_gathered_experts_agree_in_value_and_gradient():
    torch.manual_seed(5)
    moe = MoE(TINY)
    u = torch.randn(40, TINY.d_model)
    routing = moe.route(torch.randn(40, TINY.d_model))
    grads = []
    outs = []
    for path in (moe._gathered, moe._grouped):
        moe.zero_grad()
        y = path(u, routing)
        y.square().sum().backward(retain_graph=True)
        outs.append(y.detach())
        grads.append(moe.w_in.grad.clone())
    assert torch.allclose(outs[0], outs[1], atol=1e-5)
    assert torch.allclose(grads[0], grads[1], atol=1e-4)


def naive_dead_expert_loss(scores, experts, dead=None):
    """The report's formula written with loops; dead defaults to the experts that got no token."""
    N, E = scores.shape
    scores = scores.detach()
    if dead is None:
        dead = [e for e in range(E) if e not in set(experts.flatten().tolist())]
    total = 0.0
    for n in range(N):
        tau = scores[n, experts[n, -1]]
        for e in dead:
            total += max(float(tau - scores[n, e]), 0.0)
    return total / (N * max(1, len(dead)))


def test_dead_expert_loss_matches_formula_and_reaches_experts_without_tokens():
    torch.manual_seed(6)
    moe = MoE(TINY)
    routing = moe.route(torch.randn(2, TINY.d_model))  # 2 tokens x top-2: at least 4 of 8 experts idle
    loss = dead_expert_loss(routing)
    assert loss.item() == pytest.approx(naive_dead_expert_loss(routing.scores, routing.experts), rel=1e-5)
    loss.backward()
    idle = torch.ones(TINY.n_experts, dtype=torch.bool)
    idle[routing.experts.flatten()] = False
    assert idle.sum() >= 4
    row_grad = moe.router.weight.grad.abs().sum(1)
    assert (row_grad[idle] > 0).all()


def test_dead_expert_threshold_counts_rarely_used_experts_as_dead():
    # The released code's variant: experts under threshold x the busiest expert's usage count as dead.
    scores = torch.rand(4, 8, generator=torch.Generator().manual_seed(10)).softmax(-1)
    experts = torch.tensor([[0, 1], [0, 1], [0, 2], [0, 1]])  # usage 4, 3, 1, then 0 for 3..7
    routing = Routing(scores, experts, torch.full((4, 2), 0.5))
    for threshold, dead in ((0.0, [3, 4, 5, 6, 7]), (0.3, [2, 3, 4, 5, 6, 7]), (0.8, [1, 2, 3, 4, 5, 6, 7])):
        expected = naive_dead_expert_loss(scores, experts, dead)
        assert dead_expert_loss(routing, threshold).item() == pytest.approx(expected, rel=1e-5)


def test_aux_loss_uses_report_weights_and_ignores_masked_tokens():
    policy = make_policy()
    policy.train()
    B, T, kc, kp = 2, 6, TINY.n_contact_bodies, TINY.n_key_bodies
    g = torch.Generator().manual_seed(7)
    obs = torch.randn(B, T, TINY.obs_dim, generator=g)
    out = policy.forward_sequence(obs, torch.zeros(B, T, dtype=torch.bool))
    targets = AuxTargets(torch.randn(B, T, 3, generator=g), (torch.rand(B, T, kc, generator=g) > 0.5).float(),
                         torch.randn(B, T, kp, 3, generator=g), torch.randn(B, T, kp, 3, generator=g))
    mask = torch.ones(B, T)
    mask[1, 4:] = 0
    total, terms = policy.aux_loss(out, targets, mask)
    weights = {"vel": 0.01, "contact": 0.01, "ref_pos": 0.1, "robot_pos": 0.1, "dead": 0.1}
    assert set(terms) == set(weights)
    assert total.item() == pytest.approx(sum(weights[k] * v.item() for k, v in terms.items()), rel=1e-6)
    garbled = AuxTargets(*(t.clone() for t in targets))
    for t in garbled:
        t[1, 4:] = 7.0
    total_garbled, _ = policy.aux_loss(out, garbled, mask)
    assert total_garbled.item() == pytest.approx(total.item(), rel=1e-6)
    total.backward()
    assert policy.aux_vel.weight.grad.abs().sum() > 0 and policy.token[0].weight.grad.abs().sum() > 0


def test_normalizer_tracks_statistics_in_training_and_is_frozen_in_eval():
    norm = Normalizer(3, momentum=0.1)
    g = torch.Generator().manual_seed(8)
    for _ in range(200):
        norm.update(torch.randn(256, 3, generator=g) * torch.tensor([1.0, 2.0, 0.5]) + 3.0)
    assert torch.allclose(norm.mean, torch.full((3,), 3.0), atol=0.1)
    assert torch.allclose(norm.var, torch.tensor([1.0, 4.0, 0.25]), rtol=0.15)
    frozen = norm.mean.clone()
    norm.eval()
    norm.update(torch.zeros(10, 3))
    assert torch.equal(norm.mean, frozen)


def test_critic_reads_clean_and_privileged_observations():
    policy = make_policy()
    critic_obs = torch.randn(2, 5, TINY.obs_dim + TINY.priv_dim)
    value = policy.value(critic_obs)
    assert value.shape == (2, 5)
    changed = critic_obs.clone()
    changed[..., -1] += 1.0
    assert not torch.allclose(policy.value(changed), value)
    policy.train()
    policy.update_normalizers(torch.randn(64, TINY.obs_dim) + 5.0, critic_obs)
    assert policy.normalizer.mean.mean() > 4.0
    policy.eval()
    frozen = policy.critic_normalizer.mean.clone()
    policy.update_normalizers(torch.randn(64, TINY.obs_dim), torch.zeros_like(critic_obs))
    assert torch.equal(policy.critic_normalizer.mean, frozen)


def test_paper_config_has_about_400m_parameters_and_7m_active():
    counts = param_counts(PolicyConfig.paper())
    assert 390e6 < counts["total"] < 420e6
    assert 6.0e6 < counts["active"] < 8.0e6
    # The idle-expert subtraction assumes this bank layout: 3 d x h matrices per expert.
    moe = make_policy().blocks[0].ffn
    assert moe.w_in.numel() + moe.w_out.numel() == TINY.n_experts * 3 * TINY.d_model * TINY.expert_hidden
    real = sum(p.numel() for name, p in make_policy().named_parameters()
               if not name.startswith(("aux_", "critic")))
    assert param_counts(TINY)["total"] == real


def test_dense_variant_steps_like_it_runs_sequences():
    policy = make_policy(dataclasses.replace(TINY, n_experts=0, shared_hidden=48))
    obs = torch.randn(2, 12, TINY.obs_dim, generator=torch.Generator().manual_seed(9))
    dones = torch.zeros(2, 12, dtype=torch.bool)
    dones[0, 3] = True
    with torch.no_grad():
        out = policy.forward_sequence(obs, dones)
        assert out.routing == []
        assert torch.allclose(step_through(policy, obs, dones), out.mean, atol=1e-5, rtol=0)


def test_checkpoint_round_trip_and_bad_files(tmp_path):
    policy = make_policy()
    path = tmp_path / "policy.pt"
    save_policy(policy, path, iteration=3)
    loaded = load_policy(path)
    assert loaded.cfg == TINY
    obs = torch.randn(4, TINY.obs_dim)
    with torch.no_grad():
        assert torch.equal(loaded.step(obs, loaded.new_cache(4)), policy.step(obs, policy.new_cache(4)))
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    for bad in (junk, tmp_path / "missing.pt"):
        with pytest.raises(HoloError, match=str(bad)):
            load_policy(bad)
    wrong = tmp_path / "wrong.pt"
    torch.save({"config": dataclasses.asdict(dataclasses.replace(TINY, d_model=64, n_heads=4)),
                "model": policy.state_dict()}, wrong)
    with pytest.raises(HoloError, match="do not match"):
        load_policy(wrong)
