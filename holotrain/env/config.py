"""Configuration of the tracking environment: one frozen dataclass per concern, gathered in `EnvConfig`.

Every number defaults to the report's tables ("Observation", "Reward", "Termination", "Domain
Randomization", "Action and Low-Level Control"). `EnvConfig.deployment()` is the evaluation setting: no
randomisation, no noise, flat floor, full collision, episodes from frame 0 of a whole clip to its end or a
fall.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from holodata.core.config import dataclass_from_dict


@dataclass(frozen=True)
class ObservationConfig:
    """Look-ahead and the actor's uniform noise half-widths U(−a, a), in each term's unit.

    The previous action gets no noise (report). `noise=False` gives the actor the clean observation.
    """

    horizon: int = 10  # H: reference frames t..t+H (11 frames)
    noise: bool = True
    gravity_noise: float = 0.1
    ang_vel_noise: float = 0.2  # rad/s
    joint_pos_noise: float = 0.01  # rad
    joint_vel_noise: float = 0.5  # rad/s
    ref_gravity_noise: float = 0.1
    ref_lin_vel_noise: float = 0.1  # m/s
    ref_ang_vel_noise: float = 0.1  # rad/s
    ref_joint_pos_noise: float = 0.05  # rad
    ref_height_noise: float = 0.1  # m
    # The critic's anchor-pose term is taken at this body (BeyondMimic's anchor on the G1).
    anchor_body: str = "torso_link"
    # Give the actor the same anchor pose difference (9 terms, after proprioception): where the reference is
    # relative to the robot. The report's actor has none, so it cannot see a drift it is terminated for;
    # BeyondMimic's actor gets this term. Needs a state estimate of the root position on hardware.
    anchor_in_actor: bool = False
    anchor_noise: float = 0.05  # m and 6D units, U(−a, a)


@dataclass(frozen=True)
class RewardConfig:
    """Weights w_i of r_t = Σ w_i r_i(t) and the kernels' parameters (report, "Reward" table).

    The report's formula is applied as written: no multiplication by the control period (IsaacLab and mjlab
    scale weights by dt; the ratios between terms, which is what PPO sees after normalisation, are the same).
    Absolute root position/orientation terms are disabled in the report's main configuration, so `anchor_pos`
    (the anchor body's world position, BeyondMimic's anchor term and σ) weighs 0 here.
    """

    alive: float = 0.1
    key_body_pos: float = 1.0
    key_body_rot: float = 1.0
    key_body_lin_vel: float = 1.0
    key_body_ang_vel: float = 1.0
    root_lin_vel_ratio: float = 1.0
    root_ang_vel_ratio: float = 1.0
    five_point: float = 2.0
    anchor_pos: float = 0.0
    action_rate: float = -0.2
    joint_acc: float = -1e-6
    joint_limit: float = -10.0
    undesired_contacts: float = -0.1

    key_body_pos_sigma: float = 0.3  # m
    key_body_rot_sigma: float = 0.4  # rad
    key_body_lin_vel_sigma: float = 1.0  # m/s
    key_body_ang_vel_sigma: float = 3.14  # rad/s
    root_ratio_sigma: float = 1.0
    ratio_eps: float = 0.1  # ε of ρ(v, v̂) = ‖v − v̂‖ / (‖v̂‖ + ε)
    five_point_sigma: float = 0.1  # m
    # B5's torso point is lifted along the torso's own z axis, so it moves with torso pitch and roll
    # (the torso origin alone sits near the waist joint and hardly moves relative to the pelvis).
    five_point_torso_offset: float = 0.3  # m
    anchor_pos_sigma: float = 0.3  # m
    # Joint limits as a fraction of the MJCF range about its centre (1.0 = the report's q_min, q_max;
    # mjlab penalises at 0.9).
    joint_limit_factor: float = 1.0
    contact_force_threshold: float = 1.0  # N, F_th of the undesired-contact term and of the contact labels

    def weights(self) -> dict[str, float]:
        """Term name → weight, in the order the terms are reported."""
        return {name: getattr(self, name) for name in REWARD_TERMS}


ACTION_OFFSETS = ("default", "reference", "feedforward")

REWARD_TERMS = (
    "alive", "key_body_pos", "key_body_rot", "key_body_lin_vel", "key_body_ang_vel",
    "root_lin_vel_ratio", "root_ang_vel_ratio", "five_point", "anchor_pos",
    "action_rate", "joint_acc", "joint_limit", "undesired_contacts",
)


@dataclass(frozen=True)
class TerminationConfig:
    """Failure thresholds (report, "Termination"); `enabled=False` keeps only time-outs."""

    enabled: bool = True
    gravity_distance: float = 0.8  # ‖g − ĝ‖ (unit vectors)
    key_body_height: float = 0.25  # m, max |z − ẑ| over pelvis, ankles, wrists
    pelvis_drift: float = 0.25  # m, ‖p_pelvis − p̂_pelvis‖
    # Not the report's: a joint this fast means the physics exploded (the G1's motors stay under ~30 rad/s).
    # Always on, also in deployment, so a blown-up step is a failure and never a reward of −1e11.
    unstable_joint_speed: float = 100.0  # rad/s


@dataclass(frozen=True)
class RandomizationConfig:
    """Domain randomisation (report, "Domain Randomization" table); each range is U[lo, hi].

    Physical parameters are drawn per environment at construction; the initial-state perturbations, action
    delay and push schedule per episode. `enabled=False` switches all of it off (deployment).
    """

    enabled: bool = True
    action_delay: tuple[int, int] = (0, 2)  # control steps, inclusive
    terrain_height: tuple[float, float] = (0.0, 0.04)  # m: peak-to-peak roughness amplitude per environment
    static_friction: tuple[float, float] = (0.3, 1.6)
    dynamic_friction: tuple[float, float] = (0.3, 1.2)
    restitution: tuple[float, float] = (0.0, 0.5)
    default_joint_pos: tuple[float, float] = (-0.01, 0.01)  # rad, added to q0
    body_mass: tuple[float, float] = (-1.0, 2.0)  # kg, added to the pelvis and (independently) the torso
    torso_com_x: tuple[float, float] = (-0.075, 0.075)  # m
    torso_com_y: tuple[float, float] = (-0.1, 0.1)
    torso_com_z: tuple[float, float] = (-0.1, 0.1)
    pd_gain_scale: tuple[float, float] = (0.9, 1.1)  # per joint, kp and kd drawn independently
    init_root_xy: float = 0.05  # m, ±
    init_root_z: float = 0.01
    init_roll_pitch: float = 0.1  # rad
    init_yaw: float = 0.2
    init_lin_vel_xy: float = 0.5  # m/s
    init_lin_vel_z: float = 0.2
    init_joint_pos: float = 0.1  # rad
    push_interval_s: tuple[float, float] = (1.0, 3.0)
    push_lin_vel: tuple[float, float, float] = (0.5, 0.5, 0.2)  # m/s, ± per world axis
    push_ang_vel: tuple[float, float, float] = (0.52, 0.52, 0.78)  # rad/s, ± roll, pitch, yaw (world axes)
    # Terrain grid: cell size and half-extent of the square height field centred under each episode's start.
    terrain_cell: float = 0.1  # m
    terrain_half_extent: float = 16.0  # m


@dataclass(frozen=True)
class CurriculumConfig:
    """The randomisation curriculum (`holotrain.env.curriculum`); `enabled=False`: the ranges as configured
    all along (level 1)."""

    enabled: bool = False
    start: float = 0.0  # the first iterations' level
    step: float = 0.05
    raise_at: float = 0.5  # share of ended episodes that did not fail
    lower_at: float = 0.2


@dataclass(frozen=True)
class SamplingConfig:
    """Where training episodes start. `adaptive=False`: windows as the source samples them (uniform over
    frames, or its own weights). `adaptive=True`: failure-adaptive, as BeyondMimic does over a clip's time.

    Every clip's possible start frames are cut into bins of `bin_s` seconds; each failure adds to the bin of
    the frame it happened at, in an exponential moving average (rate `ema` per control step). A start bin is
    drawn with weight Σ_k λ^k · failures[b + k], k < `kernel_bins` (so episodes start a little before the
    place they fail), except a `uniform_share` of starts that the source draws as it would without this.
    """

    adaptive: bool = False
    bin_s: float = 1.0
    ema: float = 1e-3
    kernel_bins: int = 3
    kernel_decay: float = 0.8
    uniform_share: float = 0.2


@dataclass(frozen=True)
class EnvConfig:
    """Everything the tracking environment needs besides the robot and the reference source."""

    num_envs: int = 16
    sim_dt: float = 0.005  # s: 200 Hz physics
    decimation: int = 4  # physics steps per control step: 50 Hz policy
    # Training: an episode lasts at most episode_steps (10 s; a shorter window times out at its end) and a
    # finished environment draws a new window. fixed_windows (evaluation): an episode runs to the end of the
    # window given to reset() (a whole clip) and a finished environment restarts it from its first frame.
    episode_steps: int = 500
    fixed_windows: bool = False
    num_threads: int = 2  # worker threads stepping chunks of environments (1 = in the calling thread)
    # "default": q_tar = q0 + s ⊙ a (the report). "reference": q_tar = q̂_{t+1} + s ⊙ a, a residual on the
    # reference's next joint angles, so that a = 0 is PD replay and the policy learns only the corrections.
    # "feedforward": q_tar = q̂_{t+1} + Δq_{t+1} + s ⊙ a, with Δq the PD-target shift that yields the
    # reference's inverse-dynamics torques (holotrain.env.feedforward), so that a = 0 no longer sags.
    action_offset: str = "default"
    # holodata.robot's COLLISION_MODELS: "minimal" (robot against the ground only) trains faster with the same
    # tracking metrics; evaluation (`deployment()`) collides the full robot.
    collision: str = "minimal"
    obs: ObservationConfig = field(default_factory=ObservationConfig)
    rewards: RewardConfig = field(default_factory=RewardConfig)
    terminations: TerminationConfig = field(default_factory=TerminationConfig)
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)
    sampling: SamplingConfig = field(default_factory=SamplingConfig)

    def __post_init__(self):
        if self.action_offset not in ACTION_OFFSETS:
            raise ValueError(f"action_offset must be one of {', '.join(ACTION_OFFSETS)}, got {self.action_offset!r}")

    @property
    def control_dt(self) -> float:
        return self.sim_dt * self.decimation

    @classmethod
    def deployment(cls, **overrides) -> EnvConfig:
        """Evaluation/deployment: clean observations, nominal robot, flat floor, frame-0 starts, no pushes."""
        values = dict(
            obs=ObservationConfig(noise=False),
            randomization=RandomizationConfig(enabled=False),
            fixed_windows=True,
            collision="full",
        )
        return cls(**{**values, **overrides})

    def interface(self) -> dict:
        """What a policy's inputs and outputs mean in this environment; a checkpoint keeps it so that
        evaluation builds its deployment environment to match (`with_interface`)."""
        return {"action_offset": self.action_offset, "anchor_in_actor": self.obs.anchor_in_actor}

    def with_interface(self, interface: dict | None) -> EnvConfig:
        """This configuration with a policy's `interface()` (None or {}: the report's, as before it existed)."""
        interface = interface or {}
        obs = dataclasses.replace(self.obs, anchor_in_actor=bool(interface.get("anchor_in_actor", False)))
        return dataclasses.replace(self, obs=obs, action_offset=str(interface.get("action_offset", "default")))

    def replace(self, **changes) -> EnvConfig:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> EnvConfig:
        """Inverse of `to_dict` (lists from JSON/TOML become tuples); unknown keys raise HoloError."""
        return dataclass_from_dict(cls, d)
