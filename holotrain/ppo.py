"""Sequence-level PPO for the Transformer policy (report, "Sequence-Level Policy Optimization").

One iteration, read top to bottom:
1. `collect_rollout`: every environment steps T times with the KV cache (cleared at the rollout start and
   after each episode end), so each environment's T steps stay one contiguous segment (B, T).
2. `gae`: advantages with time-outs bootstrapped from the value of the state the episode was cut at.
3. `update`: E epochs; each shuffles the environments and splits them into M minibatches; a minibatch is
   ONE sequence forward over its (B/M, T) segments under the episode-aware causal mask, which gives every
   step exactly the log-probability the behaviour policy had; clipped surrogate + clipped value loss
   − entropy + the policy's auxiliary losses; the learning rate adapts to the measured KL.

`prefix_windows` gives each step the C-token prefix it acted with, which the step-level baseline the report
compares against recomputes per sampled step (`benchmarks/bench_train_ppo.py`).

Tensor names: B environments, T rollout steps, D actor observation, Dc critic observation, A actions.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
import torch.distributed as dist

from holotrain.env import AuxTargets as EnvAux
from holotrain.env import Observation, TrackingEnv
from holotrain.policy import AuxTargets, Policy


@dataclass(frozen=True)
class PPOConfig:
    """PPO hyper-parameters; the defaults are HoloMotion-1's released values (the report and its code release)."""

    rollout_steps: int = 32  # T: steps per environment per iteration, kept as one segment
    epochs: int = 3
    minibatches: int = 24  # split by environment: each holds num_envs / minibatches whole segments
    # Rewards enter GAE multiplied by this. The environment applies the report's weights as written;
    # IsaacLab multiplies them by the control period (0.02 s), which is the scale the value clip (0.2,
    # an absolute bound on the value change per update) and the learning rates were tuned at.
    reward_scale: float = 0.02
    gamma: float = 0.99
    lam: float = 0.95
    clip: float = 0.2  # surrogate ratio clip, and the value clip around the rollout's value
    clip_value: bool = True  # clip the value loss (rsl_rl); off, the critic may move freely each update
    value_coef: float = 1.0
    entropy_coef: float = 5e-3
    desired_kl: float = 0.01
    # rsl_rl's schedule: lr ÷ 1.5 when KL > 2 × desired, × 1.5 when KL < desired / 2. Actor and critic
    # share one scale so their ratio stays as configured; the scale stays inside lr_scale_bounds.
    lr_factor: float = 1.5
    lr_scale_bounds: tuple[float, float] = (0.01, 100.0)
    # "minibatch": adapt after every minibatch on its own KL (rsl_rl); "epoch": after every epoch on the mean
    # KL of its minibatches, which a few dozen environments measure with far less noise.
    kl_every: str = "minibatch"
    actor_lr: float = 3e-5
    critic_lr: float = 5e-5
    weight_decay: float = 0.0
    max_grad_norm: float = 1.0

    def __post_init__(self):
        if self.rollout_steps < 1 or self.epochs < 1 or self.minibatches < 1:
            raise ValueError("rollout_steps, epochs and minibatches must be at least 1")
        if self.kl_every not in ("minibatch", "epoch"):
            raise ValueError(f"kl_every must be minibatch or epoch, got {self.kl_every!r}")

    @classmethod
    def paper(cls, **overrides) -> PPOConfig:
        return cls(**overrides)

    @classmethod
    def compact(cls, **overrides) -> PPOConfig:
        """CPU preset (each difference is measured in the README's training section): a few dozen
        environments cannot fill 24 minibatches; a small policy takes a larger step than the 400M-parameter
        one, and with samples the scarce thing, each rollout is used for 5 epochs under a KL target of 0.02; the
        KL is adapted once per epoch on the epoch's mean, because one minibatch of 16 environments measures it
        too noisily (the per-minibatch schedule pinned the lr at its floor); the value loss is not clipped,
        since 0.2 per update is a small step against returns that grow to ~10."""
        values = dict(minibatches=4, epochs=5, desired_kl=0.02, actor_lr=3e-4, critic_lr=5e-4,
                      lr_scale_bounds=(0.1, 3.0), kl_every="epoch", clip_value=False)
        return cls(**{**values, **overrides})


# ---- 1. rollout -----------------------------------------------------------------------------------


@dataclass
class Rollout:
    """T steps of B environments, one contiguous segment per environment: every tensor is (B, T, ...).

    dones: the episode ended at this step (terminated or truncated), so the next token starts a new
    episode; next_values: V of the state each step reached (V of the final state for time-outs, of the
    next observation otherwise; unused where terminated); log_probs, values, means: the behaviour
    policy's. advantages and returns are filled in by `gae`.
    """

    obs: torch.Tensor  # (B, T, D)
    critic_obs: torch.Tensor  # (B, T, Dc)
    actions: torch.Tensor  # (B, T, A)
    log_probs: torch.Tensor  # (B, T)
    means: torch.Tensor  # (B, T, A)
    values: torch.Tensor  # (B, T)
    next_values: torch.Tensor  # (B, T)
    rewards: torch.Tensor  # (B, T)
    terminated: torch.Tensor  # (B, T) bool
    dones: torch.Tensor  # (B, T) bool
    aux: AuxTargets  # each (B, T, ...)
    advantages: torch.Tensor | None = None  # (B, T)
    returns: torch.Tensor | None = None  # (B, T)

    def select(self, envs: torch.Tensor) -> Rollout:
        """The segments of environments `envs` (n,) int64: a minibatch."""
        def pick(x):
            return None if x is None else x[envs]
        fields = {f.name: pick(getattr(self, f.name)) for f in dataclasses.fields(self) if f.name != "aux"}
        return Rollout(**fields, aux=AuxTargets(*(pick(a) for a in self.aux)))


def _tensor(x: np.ndarray, device: torch.device, dtype=torch.float32) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x), dtype=dtype, device=device)


def _aux(a: EnvAux, device: torch.device) -> AuxTargets:
    return AuxTargets(*(_tensor(x, device) for x in (a.base_lin_vel, a.contacts, a.ref_key_body_pos,
                                                     a.robot_key_body_pos)))


@dataclass
class EpisodeStats:
    """What the rollout saw: returns and lengths of the episodes that ended in it (n,), the number of
    failures among them, and each reward term's mean over all B·T steps (unweighted)."""

    returns: np.ndarray
    lengths: np.ndarray
    failures: int
    reward_terms: dict[str, float]


@torch.no_grad()
def collect_rollout(policy: Policy, env: TrackingEnv, first: Observation, steps: int,
                    generator: torch.Generator) -> tuple[Rollout, Observation, EpisodeStats]:
    """Step `env` `steps` times from observation `first`, sampling actions from the policy one token per
    environment. Returns the rollout, the observation to continue from and the episode statistics.

    The cache starts empty, so the first token of the rollout is position 0 of a fresh context even
    mid-episode: that is exactly what `forward_sequence` over the segment reproduces in the update.
    """
    dev = policy.log_std.device
    cache = policy.new_cache(env.num_envs)
    obs, critic_obs, aux = _tensor(first.obs, dev), _tensor(first.critic_obs, dev), _aux(first.aux, dev)
    value = policy.value(critic_obs)
    keys = ("obs", "critic_obs", "actions", "log_probs", "means", "values", "next_values", "rewards",
            "terminated", "dones", "aux")
    record: dict[str, list] = {k: [] for k in keys}
    returns, lengths, failures, term_sums = [], [], 0, {}
    for _ in range(steps):
        mean = policy.step(obs, cache)
        # The noise comes from a CPU generator on every device, so a seed means the same on all of them.
        action = mean + policy.std * torch.randn(mean.shape, generator=generator).to(dev)
        log_prob = policy.distribution(mean).log_prob(action).sum(-1)
        out = env.step(action.cpu().numpy())
        terminated, truncated = _tensor(out.terminated, dev, torch.bool), _tensor(out.truncated, dev, torch.bool)
        done = terminated | truncated
        next_obs, next_critic = _tensor(out.obs, dev), _tensor(out.critic_obs, dev)
        next_value = policy.value(next_critic)
        # A time-out cuts a return that goes on: bootstrap from the state the step reached, which the
        # auto-reset has replaced in next_critic.
        bootstrap = next_value.clone()
        if truncated.any():
            bootstrap[truncated] = policy.value(_tensor(out.final_critic_obs, dev)[truncated])
        for key, val in zip(keys, (obs, critic_obs, action, log_prob, mean, value, bootstrap,
                                   _tensor(out.reward, dev), terminated, done, aux), strict=True):
            record[key].append(val)
        cache.reset(done)
        ended = out.done
        returns.append(out.episode_return[ended])
        lengths.append(out.episode_length[ended])
        failures += int(out.terminated.sum())
        for name, v in out.reward_terms.items():
            term_sums[name] = term_sums.get(name, 0.0) + float(np.mean(v))
        obs, critic_obs, aux, value = next_obs, next_critic, _aux(out.aux, dev), next_value
    stacked = {k: torch.stack(v, 1) for k, v in record.items() if k != "aux"}
    rollout = Rollout(**stacked, aux=AuxTargets(*(torch.stack(a, 1) for a in zip(*record["aux"], strict=True))))
    last = Observation(obs=out.obs, critic_obs=out.critic_obs, aux=out.aux)
    stats = EpisodeStats(np.concatenate(returns), np.concatenate(lengths), failures,
                         {k: v / steps for k, v in term_sums.items()})
    return rollout, last, stats


# ---- 2. advantages --------------------------------------------------------------------------------


def gae(rewards: torch.Tensor, values: torch.Tensor, next_values: torch.Tensor, terminated: torch.Tensor,
        dones: torch.Tensor, gamma: float, lam: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimation over (B, T) segments; returns advantages and returns (B, T).

    δ_t = r_t + γ (1 − term_t) V'_t − V_t, with V'_t the value of the state step t reached;
    A_t = δ_t + γ λ (1 − done_t) A_{t+1}, A_T = 0 beyond the segment (its last V' bootstraps it).
    A failure contributes no future value; a time-out contributes V' but, like a failure, stops the
    recursion, because step t + 1 belongs to another episode.
    """
    not_term = (~terminated).to(values.dtype)
    not_done = (~dones).to(values.dtype)
    delta = rewards + gamma * not_term * next_values - values
    adv = torch.zeros_like(values)
    running = torch.zeros_like(values[:, 0])
    for t in reversed(range(values.shape[1])):
        running = delta[:, t] + gamma * lam * not_done[:, t] * running
        adv[:, t] = running
    return adv, adv + values


# ---- 3. update ------------------------------------------------------------------------------------


def gaussian_kl(mean_old: torch.Tensor, mean_new: torch.Tensor, std_old: torch.Tensor,
                std_new: torch.Tensor) -> torch.Tensor:
    """KL(old ‖ new) of diagonal Gaussians, summed over the last (action) dimension: (...)."""
    var_ratio = (std_old / std_new) ** 2
    return 0.5 * (var_ratio + ((mean_new - mean_old) / std_new) ** 2 - 1 - var_ratio.log()).sum(-1)


class LossTerms(NamedTuple):
    """Scalars of one minibatch; `total` is what is differentiated."""

    total: torch.Tensor
    surrogate: torch.Tensor
    value: torch.Tensor
    entropy: torch.Tensor
    aux: torch.Tensor
    kl: torch.Tensor
    clip_frac: torch.Tensor


def ppo_loss(policy: Policy, batch: Rollout, cfg: PPOConfig, std_old: torch.Tensor) -> LossTerms:
    """PPO loss of a minibatch of whole segments (b, T): one sequence forward for all b·T steps.

    Every token is a real step (segments are never padded), so means over all tokens are the report's
    means over valid tokens; the episode boundaries live in the attention mask built from `dones`.
    """
    out = policy.forward_sequence(batch.obs, batch.dones)
    dist_new = policy.distribution(out.mean)
    log_prob = dist_new.log_prob(batch.actions).sum(-1)  # (b, T)
    ratio = (log_prob - batch.log_probs).exp()
    adv = batch.advantages
    surrogate = -torch.min(ratio * adv, ratio.clamp(1 - cfg.clip, 1 + cfg.clip) * adv).mean()

    value = policy.value(batch.critic_obs)
    value_loss = (value - batch.returns) ** 2
    if cfg.clip_value:
        value_clipped = batch.values + (value - batch.values).clamp(-cfg.clip, cfg.clip)
        value_loss = torch.max(value_loss, (value_clipped - batch.returns) ** 2)
    value_loss = value_loss.mean()

    entropy = dist_new.entropy().sum(-1).mean()
    aux, _ = policy.aux_loss(out, batch.aux, torch.ones_like(batch.dones))
    total = surrogate + cfg.value_coef * value_loss - cfg.entropy_coef * entropy + aux
    with torch.no_grad():
        kl = gaussian_kl(batch.means, out.mean, std_old, policy.std).mean()
        clip_frac = ((ratio - 1).abs() > cfg.clip).float().mean()
    return LossTerms(total, surrogate, value_loss, entropy, aux, kl, clip_frac)


def make_optimizer(policy: Policy, cfg: PPOConfig) -> torch.optim.AdamW:
    """AdamW with two groups: the critic (and nothing else) at critic_lr, everything else at actor_lr."""
    critic = [p for n, p in policy.named_parameters() if n.startswith("critic")]
    actor = [p for n, p in policy.named_parameters() if not n.startswith("critic")]
    return torch.optim.AdamW([{"params": actor, "lr": cfg.actor_lr, "base_lr": cfg.actor_lr},
                              {"params": critic, "lr": cfg.critic_lr, "base_lr": cfg.critic_lr}],
                             weight_decay=cfg.weight_decay, fused=True)


class NonFiniteLoss(RuntimeError):
    """A loss became NaN or Inf; the parameters were not touched by that minibatch."""


def _world() -> int:
    return dist.get_world_size() if dist.is_available() and dist.is_initialized() else 1


def _all_mean(x: torch.Tensor) -> torch.Tensor:
    """Average a tensor over data-parallel ranks (identity in a single process)."""
    if _world() > 1:
        dist.all_reduce(x)
        x /= _world()
    return x


def average_gradients(policy: Policy) -> None:
    """Data parallel: replace every gradient by its mean over ranks (one flat all-reduce)."""
    if _world() == 1:
        return
    grads = [p.grad for p in policy.parameters() if p.grad is not None]
    flat = _all_mean(torch.cat([g.reshape(-1) for g in grads]))
    offset = 0
    for g in grads:
        g.copy_(flat[offset:offset + g.numel()].view_as(g))
        offset += g.numel()


def adapt_lr(optimizer: torch.optim.Optimizer, lr_scale: float, kl: float, cfg: PPOConfig) -> float:
    """One step of the KL-adaptive schedule; returns the new scale and sets each group's lr."""
    if kl > 2 * cfg.desired_kl:
        lr_scale /= cfg.lr_factor
    elif kl < cfg.desired_kl / 2:
        lr_scale *= cfg.lr_factor
    lr_scale = min(max(lr_scale, cfg.lr_scale_bounds[0]), cfg.lr_scale_bounds[1])
    for group in optimizer.param_groups:
        group["lr"] = group["base_lr"] * lr_scale
    return lr_scale


def update(policy: Policy, optimizer: torch.optim.Optimizer, rollout: Rollout, cfg: PPOConfig,
           lr_scale: float, generator: torch.Generator) -> tuple[float, dict[str, float]]:
    """E epochs of minibatch PPO over `rollout` (advantages already in it). Returns the new lr scale and
    the mean loss terms. Raises NonFiniteLoss on a NaN/Inf loss or gradient, before that optimiser step."""
    B = rollout.obs.shape[0]
    if B < cfg.minibatches:
        raise ValueError(f"{B} environments cannot fill {cfg.minibatches} minibatches")
    # Normalised once over the whole rollout, so every minibatch sees the same scale.
    adv = rollout.advantages
    rollout.advantages = (adv - adv.mean()) / (adv.std() + 1e-8)
    std_old = policy.std.detach()
    sums: dict[str, float] = {}
    count = 0
    for _ in range(cfg.epochs):
        epoch_kl = []
        for envs in torch.randperm(B, generator=generator).chunk(cfg.minibatches):
            terms = ppo_loss(policy, rollout.select(envs), cfg, std_old)
            # Ranks must agree on stopping, or the survivors would wait forever in the all-reduce.
            bad = _all_mean(torch.isfinite(terms.total).logical_not().float())
            if bad.item() > 0:
                raise NonFiniteLoss({k: float(v.detach()) for k, v in terms._asdict().items()})
            optimizer.zero_grad(set_to_none=True)
            terms.total.backward()
            average_gradients(policy)
            # Actor and critic are clipped apart: early value errors are orders of magnitude larger
            # than the surrogate's, and one joint norm would scale the actor's gradient to nothing.
            norms = [torch.nn.utils.clip_grad_norm_(g["params"], cfg.max_grad_norm, foreach=True)
                     for g in optimizer.param_groups]
            if not all(torch.isfinite(n) for n in norms):  # averaged gradients: every rank sees the same
                raise NonFiniteLoss({"grad_norm": [float(n) for n in norms]})
            optimizer.step()
            kl = _all_mean(terms.kl.clone()).item()
            epoch_kl.append(kl)
            if cfg.kl_every == "minibatch":
                lr_scale = adapt_lr(optimizer, lr_scale, kl, cfg)
            for k, v in terms._asdict().items():
                sums[k] = sums.get(k, 0.0) + float(v.detach())
            count += 1
        if cfg.kl_every == "epoch":
            lr_scale = adapt_lr(optimizer, lr_scale, float(np.mean(epoch_kl)), cfg)
    stats = {k: v / count for k, v in sums.items()}
    stats["lr_actor"] = optimizer.param_groups[0]["lr"]
    return lr_scale, stats


# ---- step-level sliding-window baseline (its update is in benchmarks/bench_train_ppo.py) ---------------


def prefix_windows(rollout: Rollout, context: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Each step's own observation prefix, as step-level PPO must store it.

    Returns obs (B·T, C, D): the C tokens ending at each step (left-padded by repeating the first
    token), and dones (B·T, C): flags that put the padding and anything before the step's episode start
    into an earlier episode, so the last token sees exactly the context the behaviour policy had.
    """
    B, T, _ = rollout.obs.shape
    t = torch.arange(T)
    idx = (t[:, None] - context + 1 + torch.arange(context)[None, :])  # (T, C), may be negative
    obs = rollout.obs[:, idx.clamp(min=0)]  # (B, T, C, D)
    # The episode a step is in started after the last done before it (or at the segment start).
    done_before = torch.where(rollout.dones, t, torch.full_like(t, -1))  # (B, T)
    start = torch.cat([torch.zeros(B, 1, dtype=torch.long), done_before[:, :-1].cummax(1).values + 1], 1)
    # Token idx is outside the step's episode when idx < start: end an episode at the token before it.
    first_valid = start[:, :, None]  # (B, T, 1)
    dones = idx[None] == (first_valid - 1)  # (B, T, C)
    return obs.flatten(0, 1), dones.flatten(0, 1)


def explained_variance(values: torch.Tensor, returns: torch.Tensor) -> float:
    """1 − Var(R − V) / Var(R): how much of the return the critic explains (1 is perfect)."""
    var = returns.var()
    return float("nan") if var == 0 else float(1 - (returns - values).var() / var)

