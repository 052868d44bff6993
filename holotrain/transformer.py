"""Causal grouped-query self-attention: pre-norm RMSNorm, RoPE, QK-norm and a per-head sigmoid output gate.

The same attention runs two ways that compute the same function:
- `Attention.forward` over whole rollout segments x: (B, T, d) under an episode-aware causal mask, for
  sequence-level PPO;
- `Attention.step` for one token x: (B, d) against the ring KV cache, for acting and the ONNX export.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from holotrain.config import PolicyConfig
from holotrain.kv_cache import ring_valid, ring_write


class RMSNorm(nn.Module):
    """x / rms(x) * weight over the last dimension."""

    def __init__(self, dim: int, eps: float = 1e-6):
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + self.eps) * self.weight


def rope(x: torch.Tensor, pos: torch.Tensor, theta: float) -> torch.Tensor:
    """Rotate x: (..., H, hd) by its positions pos: (...) int64 (rotate-half pairing)."""
    half = x.shape[-1] // 2
    inv_freq = theta ** (-torch.arange(half, device=x.device, dtype=torch.float32) / half)
    angle = pos.to(torch.float32)[..., None, None] * inv_freq  # (..., 1, half)
    cos, sin = angle.cos().to(x.dtype), angle.sin().to(x.dtype)
    x1, x2 = x[..., :half], x[..., half:]
    return torch.cat([x1 * cos - x2 * sin, x1 * sin + x2 * cos], dim=-1)


def episode_layout(dones: torch.Tensor, context: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Positions and attention mask of a rollout segment from its done flags.

    dones: (B, T) bool, True where an episode ended at that step, so the next token starts a new one
    (the first token of the segment starts one too). Returns pos: (B, T) int64, the position within the
    episode, and mask: (B, 1, T, T) bool, True where query t may attend to key s: same episode
    (segment id = cumulative sum of episode starts), s <= t, and s within the last `context` tokens,
    which is exactly what the ring cache holds when stepping.
    """
    B, T = dones.shape
    starts = torch.ones_like(dones, dtype=torch.bool)
    starts[:, 1:] = dones[:, :-1]
    segment = starts.long().cumsum(1)
    t = torch.arange(T, device=dones.device)
    last_start = torch.where(starts, t, torch.zeros_like(t)).cummax(1).values
    pos = t - last_start
    causal = (t[None, :] <= t[:, None]) & (t[:, None] - t[None, :] < context)  # (T query, T key)
    mask = (segment[:, :, None] == segment[:, None, :]) & causal
    return pos, mask[:, None]


class Attention(nn.Module):
    """n_heads query heads share n_kv_heads key/value heads (query head h reads kv head h // group)."""

    def __init__(self, cfg: PolicyConfig):
        super().__init__()
        self.n_heads, self.n_kv, self.hd = cfg.n_heads, cfg.n_kv_heads, cfg.head_dim
        self.context, self.theta = cfg.context, cfg.rope_theta
        self.q = nn.Linear(cfg.d_model, self.n_heads * self.hd, bias=False)
        self.kv = nn.Linear(cfg.d_model, 2 * self.n_kv * self.hd, bias=False)
        self.q_norm = RMSNorm(self.hd)
        self.k_norm = RMSNorm(self.hd)
        # Gated attention: one sigmoid per head, read from the same (normed) input as q, k, v.
        self.gate = nn.Linear(cfg.d_model, self.n_heads)
        self.out = nn.Linear(self.n_heads * self.hd, cfg.d_model, bias=False)

    def _qkv(self, x: torch.Tensor, pos: torch.Tensor):
        """x: (..., d), pos: (...) -> q: (..., n_heads, hd); k, v: (..., n_kv, hd)."""
        q = self.q(x).unflatten(-1, (self.n_heads, self.hd))
        k, v = self.kv(x).unflatten(-1, (2, self.n_kv, self.hd)).unbind(-3)
        q = rope(self.q_norm(q), pos, self.theta)
        k = rope(self.k_norm(k), pos, self.theta)
        return q, k, v

    def _gated_out(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """x: (..., d) the attention input, y: (..., n_heads, hd) -> (..., d)."""
        y = y * torch.sigmoid(self.gate(x))[..., None]
        return self.out(y.flatten(-2))

    def forward(self, x: torch.Tensor, pos: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """x: (B, T, d), pos: (B, T), mask: (B, 1, T, T) from `episode_layout` -> (B, T, d)."""
        q, k, v = self._qkv(x, pos)
        group = self.n_heads // self.n_kv
        # Explicit repeats instead of SDPA's enable_gqa: the ONNX export (dynamo=False) cannot convert
        # scaled_dot_product_attention with enable_gqa=True (torch 2.13: "not implemented").
        k, v = (t.transpose(1, 2).repeat_interleave(group, dim=1) for t in (k, v))
        y = F.scaled_dot_product_attention(q.transpose(1, 2), k, v, attn_mask=mask)
        return self._gated_out(x, y.transpose(1, 2))

    def step(self, x: torch.Tensor, pos: torch.Tensor, k_cache: torch.Tensor, v_cache: torch.Tensor):
        """One token. x: (B, d), pos: (B,), k_cache, v_cache: (B, C, n_kv, hd).

        Returns y: (B, d) and the caches with this token written.
        """
        B = x.shape[0]
        q, k, v = self._qkv(x, pos)
        k_cache = ring_write(k_cache, k, pos)
        v_cache = ring_write(v_cache, v, pos)
        q = q.reshape(B, self.n_kv, self.n_heads // self.n_kv, self.hd)  # (B, n_kv, group, hd)
        scores = q @ k_cache.permute(0, 2, 3, 1) / math.sqrt(self.hd)  # (B, n_kv, group, C)
        valid = ring_valid(pos, self.context)[:, None, None, :]
        scores = scores.masked_fill(~valid, float("-inf"))
        y = scores.softmax(-1) @ v_cache.transpose(1, 2)  # (B, n_kv, group, hd)
        return self._gated_out(x, y.reshape(B, self.n_heads, self.hd)), k_cache, v_cache
