"""PPO figures of issue 8: (b) sequence-level vs step-level sliding-window PPO update throughput with the same
dense Transformer at C = T = 32, and (c) one training iteration split into rollout and update.

(b) runs both updates on the same synthetic rollout (B environments × T steps, random episode ends at a
2% rate per step): the sequence method does one forward per minibatch of whole segments; the baseline
shuffles single steps and recomputes each step's 32-token prefix (building the prefixes is timed with
it, since step-level PPO has to store them). Throughput counts trained samples (environment steps) per
second of update. (c) runs `holo train`'s Trainer on the real walking clip in the compact configuration.

    python benchmarks/bench_train_ppo.py [--envs 64] [--dense compact|paper] [--device cpu] [--no-iteration]
                                         [--json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from holotrain import ppo  # noqa: E402
from holotrain.config import PolicyConfig  # noqa: E402
from holotrain.policy import AuxTargets, Policy  # noqa: E402

WALK_CSV = Path(__file__).resolve().parents[2] / "shared" / "data" / "g1_csv" / "walk1_subject1.csv"


def dense_config(name: str) -> PolicyConfig:
    """The dense Transformer both methods train: the named preset with one SwiGLU FFN instead of the MoE."""
    base = PolicyConfig.paper() if name == "paper" else PolicyConfig.compact()
    return dataclasses.replace(base, n_experts=0, context=32)


def synthetic_rollout(cfg: PolicyConfig, envs: int, steps: int, device: torch.device, seed: int = 0) -> ppo.Rollout:
    """Random observations and targets in the shapes a real rollout has; advantages already set."""
    g = torch.Generator().manual_seed(seed)

    def randn(*shape):
        return torch.randn(*shape, generator=g).to(device)

    B, T, A, K = envs, steps, cfg.num_actions, cfg.n_key_bodies
    dones = (torch.rand(B, T, generator=g) < 0.02).to(device)
    return ppo.Rollout(
        obs=randn(B, T, cfg.obs_dim), critic_obs=randn(B, T, cfg.obs_dim + cfg.priv_dim),
        actions=randn(B, T, A), log_probs=randn(B, T) - 40.0, means=randn(B, T, A), values=randn(B, T),
        next_values=randn(B, T), rewards=randn(B, T), terminated=dones.clone(), dones=dones,
        aux=AuxTargets(randn(B, T, 3), (randn(B, T, cfg.n_contact_bodies) > 0).float(), randn(B, T, K, 3),
                       randn(B, T, K, 3)),
        advantages=randn(B, T), returns=randn(B, T))


def sliding_window_update(policy: Policy, optimizer: torch.optim.Optimizer, rollout: ppo.Rollout,
                          cfg: ppo.PPOConfig, generator: torch.Generator) -> None:
    """Step-level PPO, the report's baseline: steps shuffled individually into minibatches, each step's action
    log-probability recomputed from its own C-token prefix (C forward tokens per trained token). Same loss as
    `ppo.update` (without the auxiliary heads, which read the same forward and would only add the same cost)."""
    C = policy.cfg.context
    obs, dones = ppo.prefix_windows(rollout, C)
    flat = {k: getattr(rollout, k).flatten(0, 1) for k in ("critic_obs", "actions", "log_probs", "values",
                                                            "advantages", "returns")}
    N = obs.shape[0]
    for _ in range(cfg.epochs):
        for steps in torch.randperm(N, generator=generator).chunk(cfg.minibatches):
            mean = policy.forward_sequence(obs[steps], dones[steps]).mean[:, -1]  # (n, A): last token
            dist_new = policy.distribution(mean)
            ratio = (dist_new.log_prob(flat["actions"][steps]).sum(-1) - flat["log_probs"][steps]).exp()
            adv = flat["advantages"][steps]
            surrogate = -torch.min(ratio * adv, ratio.clamp(1 - cfg.clip, 1 + cfg.clip) * adv).mean()
            value = policy.value(flat["critic_obs"][steps])
            v_old, ret = flat["values"][steps], flat["returns"][steps]
            value_clipped = v_old + (value - v_old).clamp(-cfg.clip, cfg.clip)
            value_loss = torch.max((value - ret) ** 2, (value_clipped - ret) ** 2).mean()
            loss = surrogate + cfg.value_coef * value_loss - cfg.entropy_coef * dist_new.entropy().sum(-1).mean()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            for group in optimizer.param_groups:
                torch.nn.utils.clip_grad_norm_(group["params"], cfg.max_grad_norm)
            optimizer.step()


def _timed(fn, device: torch.device) -> float:
    if device.type == "cuda":
        torch.cuda.synchronize()
    t = time.perf_counter()
    fn()
    if device.type == "cuda":
        torch.cuda.synchronize()
    return time.perf_counter() - t


def ppo_speedup(dense: str = "compact", envs: int = 64, minibatches: int = 4, repeats: int = 3,
                device: str = "cpu", threads: int = 1) -> dict:
    """(b): best-of-`repeats` time of one epoch of each method on the same rollout; ratio of throughputs.

    One intra-op thread by default, as `holo train` runs (spinning OpenMP workers on shared cores cost
    more than they give)."""
    torch.set_num_threads(threads)
    dev = torch.device(device)
    cfg = dense_config(dense)
    T = cfg.context  # C = T
    rollout = synthetic_rollout(cfg, envs, T, dev)
    pcfg = ppo.PPOConfig(rollout_steps=T, epochs=1, minibatches=minibatches)
    torch.manual_seed(0)
    policy = Policy(cfg).to(dev)
    opt = ppo.make_optimizer(policy, pcfg)
    gen = torch.Generator().manual_seed(0)

    def seq():
        r = dataclasses.replace(rollout)  # update normalises the advantages in place
        ppo.update(policy, opt, r, pcfg, 1.0, gen)

    def sliding():
        sliding_window_update(policy, opt, rollout, pcfg, gen)

    # The Transformer alone (the critic MLP costs the same in both methods): forward and backward of the
    # actions' log-probabilities, all minibatches of one epoch.
    def actor(obs, dones, last_only):
        for rows in torch.arange(obs.shape[0]).chunk(minibatches):
            mean = policy.forward_sequence(obs[rows], dones[rows]).mean
            (mean[:, -1] if last_only else mean).sum().backward()

    def seq_actor():
        actor(rollout.obs, rollout.dones, False)

    def sliding_actor():
        actor(*ppo.prefix_windows(rollout, cfg.context), True)

    # The critic MLP's forward and backward over the same samples: a cost both methods pay per step, which
    # bounds the full update's ratio however cheap the actor becomes.
    def critic():
        for rows in torch.arange(rollout.obs.shape[0]).chunk(minibatches):
            policy.value(rollout.critic_obs[rows]).sum().backward()

    times = {}
    for name, fn in (("seq", seq), ("sliding", sliding), ("seq_actor", seq_actor),
                     ("sliding_actor", sliding_actor), ("critic", critic)):
        fn()  # warm-up (allocator, kernels)
        times[name] = min(_timed(fn, dev) for _ in range(repeats))
    samples = envs * T
    return {"dense_config": dense, "envs": envs, "context": cfg.context, "rollout_steps": T,
            "minibatches": minibatches, "device": str(dev), "seq_samples_per_s": samples / times["seq"],
            "sliding_samples_per_s": samples / times["sliding"],
            "seq_ppo_speedup": times["sliding"] / times["seq"],
            "actor_speedup": times["sliding_actor"] / times["seq_actor"],
            "critic_share_of_seq_update": times["critic"] / times["seq"]}


def iteration_split(iterations: int = 3, envs: int = 32) -> dict:
    """(c): rollout and update seconds of one compact-configuration iteration on the real walking clip
    (the median of `iterations` after one warm-up iteration)."""
    from holodata.ingest.convert import convert_file
    from holotrain.env import MotionListSource
    from holotrain.train import TrainConfig, Trainer

    source = MotionListSource([convert_file(WALK_CSV)])
    cfg = TrainConfig.from_dict({"env": {"num_envs": envs}})
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(cfg, source, tmp)
        trainer.run(1 + iterations, lambda m: rows.append(m))
        trainer.env.close()
    rows = sorted(rows[1:], key=lambda m: m["rollout_s"] + m["update_s"])
    mid = rows[len(rows) // 2]
    return {"iteration_envs": envs, "iteration_steps": envs * cfg.ppo.rollout_steps,
            "rollout_s": mid["rollout_s"], "update_s": mid["update_s"]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--envs", type=int, default=64, help="environments of the synthetic rollout for (b)")
    p.add_argument("--minibatches", type=int, default=4)
    p.add_argument("--dense", choices=("compact", "paper"), default="compact")
    p.add_argument("--device", default="cpu")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    p.add_argument("--no-iteration", action="store_true", help="skip (c), which needs the real walking clip")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    res = ppo_speedup(args.dense, args.envs, args.minibatches, args.repeats, args.device, args.threads)
    if not args.no_iteration:
        res.update(iteration_split())
    if args.json:
        print(json.dumps(res))
        return 0
    print_figures(res)
    return 0


def print_figures(res: dict) -> None:
    """The (b) and (c) lines of `bench_train.py`'s report."""
    print(f"(b) PPO update, dense {res['dense_config']} Transformer, C = T = {res['context']}, {res['envs']} envs, "
          f"{res['device']}: sequence {res['seq_samples_per_s']:.0f} samples/s, sliding window "
          f"{res['sliding_samples_per_s']:.0f} samples/s, speed-up {res['seq_ppo_speedup']:.1f}x "
          f"(the Transformer's forward and backward alone: {res['actor_speedup']:.1f}x; the critic MLP, which "
          f"both pay per step, is {100 * res['critic_share_of_seq_update']:.0f}% of the sequence update)")
    if "rollout_s" in res:
        total = res["rollout_s"] + res["update_s"]
        print(f"(c) one compact iteration ({res['iteration_steps']} steps): rollout {res['rollout_s']:.2f} s "
              f"({100 * res['rollout_s'] / total:.0f}%), update {res['update_s']:.2f} s")


if __name__ == "__main__":
    raise SystemExit(main())
