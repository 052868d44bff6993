"""Data-parallel PPO: two gloo processes with different data end up with the same gradients and weights."""

from __future__ import annotations

import os
import socket

import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from holotrain import ppo
from holotrain.train import average_normalizers, broadcast_module
from tests.helpers import ScriptedEnv, tiny_policy

WORLD = 2


def _gather(x: torch.Tensor) -> list[torch.Tensor]:
    out = [torch.empty_like(x) for _ in range(WORLD)]
    dist.all_gather(out, x)
    return out


def _flat_grads(policy) -> torch.Tensor:
    return torch.cat([p.grad.reshape(-1) for p in policy.parameters() if p.grad is not None])


def _worker(rank: int, port: int) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    dist.init_process_group("gloo", rank=rank, world_size=WORLD)
    torch.set_num_threads(1)
    try:
        # Rank 1 starts from other weights: broadcast_module must replace them with rank 0's.
        policy = tiny_policy(seed=rank)
        broadcast_module(policy)
        # Each rank's own environments, with episode ends in different places.
        env = ScriptedEnv(4, terminate={(rank, 2)}, truncate={(3 - rank, 4)}, seed=10 + rank)
        first = env.reset()
        rollout, _, _ = ppo.collect_rollout(policy, env, first, 6, torch.Generator().manual_seed(rank))
        rollout.advantages, rollout.returns = ppo.gae(rollout.rewards, rollout.values, rollout.next_values,
                                                      rollout.terminated, rollout.dones, 0.99, 0.95)
        cfg = ppo.PPOConfig(minibatches=2, epochs=2, actor_lr=1e-3, critic_lr=1e-3)

        # Gradients: the averaged gradient is the mean of the per-rank gradients, the same on both ranks.
        ppo.ppo_loss(policy, rollout, cfg, policy.std.detach()).total.backward()
        local = _gather(_flat_grads(policy))
        assert not torch.allclose(local[0], local[1]), "the ranks' data should give different gradients"
        ppo.average_gradients(policy)
        averaged = _gather(_flat_grads(policy))
        torch.testing.assert_close(averaged[0], averaged[1], rtol=0, atol=0)
        torch.testing.assert_close(averaged[rank], (local[0] + local[1]) / 2)
        policy.zero_grad()

        # A whole update keeps the replicas identical, learning rate schedule included.
        opt = ppo.make_optimizer(policy, cfg)
        scale, _ = ppo.update(policy, opt, rollout, cfg, 1.0, torch.Generator().manual_seed(0))
        params = _gather(torch.cat([p.detach().reshape(-1) for p in policy.parameters()]))
        torch.testing.assert_close(params[0], params[1], rtol=0, atol=0)
        scales = [None] * WORLD
        dist.all_gather_object(scales, scale)
        assert scales[0] == scales[1]

        # Normalisers fed with different rollouts are averaged back into agreement.
        policy.update_normalizers(rollout.obs, rollout.critic_obs)
        average_normalizers(policy)
        means = _gather(policy.normalizer.mean.clone())
        torch.testing.assert_close(means[0], means[1], rtol=0, atol=0)
    finally:
        dist.destroy_process_group()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_agree_on_gradients_and_weights():
    # fork: the children inherit the imported modules instead of importing torch and mujoco again.
    mp.start_processes(_worker, args=(_free_port(),), nprocs=WORLD, join=True, start_method="fork")
