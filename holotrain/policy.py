"""The HoloMotion-1 actor-critic: normaliser -> token MLP -> Transformer blocks with an MoE FFN -> Gaussian.

Actor, per token:  x = MLP(norm(obs));  per block  x += Attn(RMSNorm(x));  h = x (pre-MoE hidden, read by
the auxiliary heads);  x += MoE(RMSNorm(x), router feature);  action mean = MLP(RMSNorm(x)).
The router feature is an MLP of the normalised reference terms only. The critic is a plain MLP over the
clean observation and the privileged terms.
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from holodata.core.errors import HoloError
from holotrain.config import PolicyConfig
from holotrain.kv_cache import KVCache
from holotrain.moe import MoE, Routing, SwiGLU, dead_expert_loss
from holotrain.normalizer import Normalizer
from holotrain.transformer import Attention, RMSNorm, episode_layout

# Clamp of the auxiliary velocity head's predicted standard deviation (report: "a fixed interval").
VEL_STD_MIN, VEL_STD_MAX = 1e-2, 10.0


def mlp(sizes: list[int] | tuple[int, ...]) -> nn.Sequential:
    """Linear layers with SiLU between them (none after the last)."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.SiLU())
    return nn.Sequential(*layers)


class Block(nn.Module):
    def __init__(self, cfg: PolicyConfig):
        super().__init__()
        self.attn_norm = RMSNorm(cfg.d_model)
        self.attn = Attention(cfg)
        self.ffn_norm = RMSNorm(cfg.d_model)
        self.ffn = MoE(cfg) if cfg.n_experts else SwiGLU(cfg.d_model, cfg.shared_hidden)

    def _ffn(self, x: torch.Tensor, r: torch.Tensor | None) -> tuple[torch.Tensor, Routing | None]:
        """x, r: (..., d), flattened to tokens for the MoE."""
        u = self.ffn_norm(x)
        if r is None:
            return self.ffn(u), None
        y, routing = self.ffn(u.reshape(-1, u.shape[-1]), r.reshape(-1, r.shape[-1]))
        return y.view_as(x), routing

    def forward(self, x, r, pos, mask):
        """x, r: (B, T, d) -> x, pre-MoE hidden (B, T, d), routing over the B*T tokens."""
        x = x + self.attn(self.attn_norm(x), pos, mask)
        y, routing = self._ffn(x, r)
        return x + y, x, routing

    def step(self, x, r, pos, k_cache, v_cache):
        """x, r: (B, d), caches (B, C, n_kv, hd)."""
        a, k_cache, v_cache = self.attn.step(self.attn_norm(x), pos, k_cache, v_cache)
        x = x + a
        y, _ = self._ffn(x, r)
        return x + y, k_cache, v_cache


class SequenceOutput(NamedTuple):
    """mean: (B, T, A) action mean; hidden: (B, T, d) pre-MoE state of the last block; routing: one per
    MoE layer, over the B*T tokens in row-major order (empty for the dense variant)."""

    mean: torch.Tensor
    hidden: torch.Tensor
    routing: list[Routing]


class AuxTargets(NamedTuple):
    """Supervision of the auxiliary heads, all (B, T, ...): base_lin_vel (3), contacts (Kc) in {0, 1},
    ref_body_pos and robot_body_pos (Kp, 3) root-relative."""

    base_lin_vel: torch.Tensor
    contacts: torch.Tensor
    ref_body_pos: torch.Tensor
    robot_body_pos: torch.Tensor


class Policy(nn.Module):
    """Actor (sequence forward for training, cached step for acting), auxiliary heads and critic."""

    def __init__(self, cfg: PolicyConfig):
        super().__init__()
        self.cfg = cfg
        # What its observations and actions mean in the environment (`EnvConfig.interface`), set from the
        # checkpoint by `load_policy`; {} is the report's (checkpoints from before it existed have none).
        self.interface: dict = {}
        d = cfg.d_model
        self.normalizer = Normalizer(cfg.obs_dim, cfg.norm_momentum)
        self.token = mlp([cfg.obs_dim, cfg.token_hidden, d])
        self.router = mlp([cfg.ref_dim, cfg.router_hidden, d]) if cfg.n_experts else None
        self.blocks = nn.ModuleList(Block(cfg) for _ in range(cfg.n_layers))
        self.norm = RMSNorm(d)
        self.head = mlp([d, cfg.head_hidden, cfg.num_actions])
        if cfg.head_init_std > 0:
            # cleanrl's small last layer: the untrained mean is ~0, i.e. the environment's offset (the default
            # pose, or the reference itself with residual actions), not a random pose up to 0.85 rad away.
            last = self.head[-1]
            nn.init.normal_(last.weight, std=cfg.head_init_std)
            nn.init.zeros_(last.bias)
        self.log_std = nn.Parameter(torch.full((cfg.num_actions,), math.log(cfg.init_std)))
        # Training-only parts: auxiliary heads and the critic.
        self.aux_vel = nn.Linear(d, 6)  # mean and log-std of the base linear velocity
        self.aux_contact = nn.Linear(d, cfg.n_contact_bodies)
        self.aux_ref_pos = nn.Linear(d, 3 * cfg.n_key_bodies)
        self.aux_robot_pos = nn.Linear(d, 3 * cfg.n_key_bodies)
        self.critic_normalizer = Normalizer(cfg.obs_dim + cfg.priv_dim, cfg.norm_momentum)
        self.critic = mlp([cfg.obs_dim + cfg.priv_dim, *cfg.critic_hidden, 1])

    # ---- actor -------------------------------------------------------------------------------------

    def _embed(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """obs: (..., D) -> token (..., d) and router feature (..., d) or None."""
        x = self.normalizer(obs)
        lo, hi = self.cfg.ref_slice
        return self.token(x), (self.router(x[..., lo:hi]) if self.router is not None else None)

    def forward_sequence(self, obs: torch.Tensor, dones: torch.Tensor) -> SequenceOutput:
        """Whole rollout segments: obs (B, T, D); dones (B, T) bool, True where an episode ended.

        Attention stays inside episodes and inside the last `context` tokens, so token t gets exactly
        what `step` gives it when the cache starts empty at t = 0 and is reset after every done.
        """
        x, r = self._embed(obs)
        pos, mask = episode_layout(dones, self.cfg.context)
        routings = []
        for block in self.blocks:
            x, hidden, routing = block(x, r, pos, mask)
            if routing is not None:
                routings.append(routing)
        return SequenceOutput(self.head(self.norm(x)), hidden, routings)

    def step_kv(self, obs, k, v, pos):
        """One token per environment, functional: obs (B, D); k, v (B, L, C, n_kv, hd); pos (B,) int64.

        Returns the action mean (B, A) and the updated k, v, pos (pos + 1). This is what is exported.
        """
        x, r = self._embed(obs)
        ks, vs = [], []
        for i, block in enumerate(self.blocks):
            x, ki, vi = block.step(x, r, pos, k[:, i], v[:, i])
            ks.append(ki)
            vs.append(vi)
        return self.head(self.norm(x)), torch.stack(ks, 1), torch.stack(vs, 1), pos + 1

    def step(self, obs: torch.Tensor, cache: KVCache) -> torch.Tensor:
        """obs: (B, D) -> action mean (B, A); advances `cache`. Reset it for envs whose episode ended."""
        mean, cache.k, cache.v, cache.pos = self.step_kv(obs, cache.k, cache.v, cache.pos)
        return mean

    def new_cache(self, batch: int) -> KVCache:
        """An empty cache for `batch` environments, on this policy's device and dtype."""
        p = self.log_std
        return KVCache(self.cfg, batch, device=p.device, dtype=p.dtype)

    @property
    def std(self) -> torch.Tensor:
        """(A,) state-independent action standard deviation."""
        return self.log_std.exp().clamp(self.cfg.std_min, self.cfg.std_max)

    def distribution(self, mean: torch.Tensor) -> torch.distributions.Normal:
        return torch.distributions.Normal(mean, self.std.expand_as(mean))

    # ---- critic and normalisers --------------------------------------------------------------------

    def value(self, critic_obs: torch.Tensor) -> torch.Tensor:
        """critic_obs: (..., D + priv_dim) clean observation then privileged terms -> (...)."""
        return self.critic(self.critic_normalizer(critic_obs)).squeeze(-1)

    def update_normalizers(self, obs: torch.Tensor, critic_obs: torch.Tensor) -> None:
        """EMA update from rollout data (no-op in eval mode, which freezes them for deployment)."""
        self.normalizer.update(obs)
        self.critic_normalizer.update(critic_obs)

    # ---- auxiliary losses --------------------------------------------------------------------------

    def aux_loss(self, out: SequenceOutput, targets: AuxTargets,
                 mask: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The report's L_aux: weighted masked losses of the heads on the pre-MoE hidden state plus the
        dead-expert margin loss (averaged over MoE layers). mask: (B, T) valid tokens.

        Returns the weighted total and the unweighted terms.
        """
        cfg = self.cfg
        m = mask.to(out.hidden.dtype)
        n = m.sum().clamp(min=1)
        h = out.hidden
        mu, log_sigma = self.aux_vel(h).chunk(2, dim=-1)
        sigma = log_sigma.exp().clamp(VEL_STD_MIN, VEL_STD_MAX)
        nll = 0.5 * (((targets.base_lin_vel - mu) / sigma) ** 2 + 2 * sigma.log()).sum(-1)
        bce = F.binary_cross_entropy_with_logits(self.aux_contact(h), targets.contacts.to(h.dtype),
                                                 reduction="none").sum(-1)
        kp = cfg.n_key_bodies

        def squared_error(head: nn.Linear, target: torch.Tensor) -> torch.Tensor:
            return (head(h).unflatten(-1, (kp, 3)) - target).pow(2).sum((-1, -2))

        ref_se = squared_error(self.aux_ref_pos, targets.ref_body_pos)
        robot_se = squared_error(self.aux_robot_pos, targets.robot_body_pos)
        terms = {
            "vel": (m * nll).sum() / n,
            "contact": (m * bce).sum() / (n * cfg.n_contact_bodies),
            "ref_pos": (m * ref_se).sum() / (3 * n * kp),
            "robot_pos": (m * robot_se).sum() / (3 * n * kp),
        }
        if out.routing:
            terms["dead"] = torch.stack([dead_expert_loss(r, cfg.dead_threshold) for r in out.routing]).mean()
        weights = {"vel": cfg.w_vel, "contact": cfg.w_contact, "ref_pos": cfg.w_ref_pos,
                   "robot_pos": cfg.w_robot_pos, "dead": cfg.w_dead}
        total = sum(weights[name] * term for name, term in terms.items())
        return total, terms


# ---- parameter counts and checkpoints --------------------------------------------------------------


def param_counts(cfg: PolicyConfig) -> dict[str, int]:
    """Parameter counts without allocating the weights (the model is built on the meta device).

    total: the deployed actor; active: what one step multiplies with (the actor less the experts that
    are not chosen); aux and critic: the training-only parts.
    """
    with torch.device("meta"):
        model = Policy(cfg)
    counts = {"total": 0, "aux": 0, "critic": 0}
    for name, p in model.named_parameters():
        key = "aux" if name.startswith("aux_") else "critic" if name.startswith("critic") else "total"
        counts[key] += p.numel()
    per_expert = 3 * cfg.d_model * cfg.expert_hidden
    idle = cfg.n_layers * (cfg.n_experts - cfg.top_k) * per_expert if cfg.n_experts else 0
    counts["active"] = counts["total"] - idle
    return counts


def save_policy(policy: Policy, path: str | os.PathLike, **extra) -> None:
    """Checkpoint: {"config": asdict(cfg), "model": state_dict, **extra} (plain types only)."""
    torch.save({"config": dataclasses.asdict(policy.cfg), "model": policy.state_dict(), **extra}, path)


def load_policy(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> Policy:
    """Rebuild a policy from `save_policy`'s file, in eval mode; bad files raise HoloError."""
    if not os.path.isfile(path):
        raise HoloError(path, "no such checkpoint file")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # torch raises many types for a file that is not a checkpoint
        raise HoloError(path, f"not a torch checkpoint ({type(e).__name__})") from None
    if not isinstance(ckpt, dict) or "config" not in ckpt or "model" not in ckpt:
        raise HoloError(path, "not a policy checkpoint (needs 'config' and 'model' entries)")
    try:
        cfg = PolicyConfig.from_dict(ckpt["config"])
    except (HoloError, TypeError, ValueError) as e:
        raise HoloError(path, f"bad policy config: {e}") from None
    policy = Policy(cfg)
    try:
        policy.load_state_dict(ckpt["model"])
    except RuntimeError as e:
        first = str(e).strip().splitlines()
        raise HoloError(path, f"weights do not match the config: {' '.join(first[:2])}") from None
    policy.interface = dict(ckpt.get("interface", {}))
    return policy.eval()
