"""Policy configuration: one frozen dataclass, with the report's released values as `paper()`."""

from __future__ import annotations

from dataclasses import dataclass

from holodata.core.config import dataclass_from_dict
from holodata.core.robot import FOOT_BODIES, KEY_BODIES

# Observation layout of the report's Table "Observation design": proprioception first
# (gravity 3, angular velocity 3, joint pos 29, joint vel 29, last action 29 = 93), then the reference
# terms for the current frame and H = 10 look-ahead frames (gravity 3, lin vel 3, ang vel 3, joints 29,
# height 1 = 39 per frame, 11 frames = 429).
PROPRIO_DIM = 93
REF_DIM = 11 * 39
# Privileged critic terms: anchor pose difference (9), heading-aligned reference root (15) and 30 exact
# link states (15 each). The environment's ObsLayout (holotrain.env.observations) owns the layout.
NUM_BODIES = 30  # the G1's MJCF bodies without the world body
PRIV_DIM = 9 + 15 + NUM_BODIES * 15


@dataclass(frozen=True)
class PolicyConfig:
    """Sizes of the actor, critic and auxiliary heads. `compact()` (the default) trains on a CPU."""

    # Observation layout: obs is (..., obs_dim); obs[..., ref_slice[0]:ref_slice[1]] is the reference
    # part, the only input of the router. The critic reads clean obs concatenated with priv_dim terms.
    obs_dim: int = PROPRIO_DIM + REF_DIM
    ref_slice: tuple[int, int] = (PROPRIO_DIM, PROPRIO_DIM + REF_DIM)
    priv_dim: int = PRIV_DIM
    num_actions: int = 29

    # Transformer.
    d_model: int = 128
    n_heads: int = 4
    n_kv_heads: int = 2
    n_layers: int = 1
    context: int = 32
    rope_theta: float = 10_000.0
    token_hidden: int = 256

    # Mixture of experts. n_experts = 0 turns the FFN into one dense SwiGLU of width shared_hidden
    # (the dense baseline of the benchmark, and the compact preset: see `compact`).
    n_experts: int = 0
    expert_hidden: int = 64
    top_k: int = 2
    shared_hidden: int = 64
    router_hidden: int = 256

    # Gaussian action head.
    head_hidden: int = 128
    init_std: float = 0.3  # the report: 1.0 (white noise of 0.35–0.55 rad per joint); see compact()
    # Std of the action head's last-layer weights (bias zero); 0 keeps PyTorch's default init (the report
    # does not say).
    head_init_std: float = 0.01
    std_min: float = 0.01
    std_max: float = 1.2

    # Critic MLP over clean + privileged observations.
    critic_hidden: tuple[int, ...] = (256, 256, 256, 256)

    # Auxiliary heads on the pre-MoE hidden state and their loss weights (report, "Auxiliary Losses").
    # The G1's supervised bodies: contacts of the feet, positions of holodata.core.robot's key bodies.
    n_contact_bodies: int = len(FOOT_BODIES)
    n_key_bodies: int = len(KEY_BODIES)
    w_vel: float = 0.01
    w_contact: float = 0.01
    w_ref_pos: float = 0.1
    w_robot_pos: float = 0.1
    w_dead: float = 0.1
    # An expert is dead when it gets no token (the report); HoloMotion's code instead counts experts
    # below 0.1 x the busiest expert's usage, which this threshold reproduces when set to 0.1.
    dead_threshold: float = 0.0

    # EMA rate of the observation normalisers.
    norm_momentum: float = 0.01

    def __post_init__(self):
        lo, hi = self.ref_slice
        if not 0 <= lo < hi <= self.obs_dim:
            raise ValueError(f"ref_slice {self.ref_slice} is not inside obs_dim {self.obs_dim}")
        if self.d_model % self.n_heads or self.n_heads % self.n_kv_heads:
            raise ValueError("d_model must divide into n_heads, and n_heads into n_kv_heads groups")
        if (self.d_model // self.n_heads) % 2:
            raise ValueError("RoPE needs an even head dimension")
        if self.n_experts and not 0 < self.top_k <= self.n_experts:
            raise ValueError(f"top_k {self.top_k} must be in 1..n_experts ({self.n_experts})")

    @property
    def head_dim(self) -> int:
        return self.d_model // self.n_heads

    @property
    def ref_dim(self) -> int:
        return self.ref_slice[1] - self.ref_slice[0]

    @classmethod
    def paper(cls, **overrides) -> PolicyConfig:
        """HoloMotion-1's released configuration (the report and HoloMotion's code release): ~400M parameters,
        ~7M active."""
        # The report does not size the shared expert; it is taken as wide as one fine expert.
        values = dict(
            d_model=512, n_heads=8, n_kv_heads=4, n_layers=1, context=32, token_hidden=2048,
            n_experts=1024, expert_hidden=256, top_k=2, shared_hidden=256, router_hidden=2048,
            head_hidden=512, critic_hidden=(2048,) * 4, init_std=1.0, head_init_std=0.0,
        )
        return cls(**{**values, **overrides})

    @classmethod
    def compact(cls, **overrides) -> PolicyConfig:
        """A CPU-sized policy with the paper's structure (the dataclass defaults), but a dense FFN: with 64
        environments, top-k flips of the router made most of each update's KL, so the KL-adaptive lr held the
        MoE policy to half the step of the dense one, and it learned slower per sample (README, "Training").
        `compact(n_experts=16)` is the sparse variant. Initial std 0.3 instead of 1.0 and a near-zero initial
        mean: PPO spent its first samples shrinking the noise while tracking stayed flat."""
        return cls(**overrides)

    @classmethod
    def from_dict(cls, d: dict) -> PolicyConfig:
        """Inverse of `dataclasses.asdict`; unknown keys raise HoloError."""
        return dataclass_from_dict(cls, d)
