"""The G1 motion-tracking environment: N MuJoCo simulations with the report's observations, rewards,
terminations and domain randomisation. `TrackingEnv` is the entry point; `EnvConfig.deployment()` is the
evaluation setting."""

from holotrain.env.config import (
    CurriculumConfig,
    EnvConfig,
    ObservationConfig,
    RandomizationConfig,
    RewardConfig,
    TerminationConfig,
)
from holotrain.env.observations import ObsLayout
from holotrain.env.reference import MotionListSource, ReferenceSource, WeightedSource
from holotrain.env.tracking_env import AuxTargets, Observation, StepOutput, TrackingEnv

__all__ = [
    "AuxTargets", "CurriculumConfig", "EnvConfig", "MotionListSource", "ObsLayout", "Observation", "ObservationConfig",
    "RandomizationConfig", "ReferenceSource", "RewardConfig", "StepOutput", "TerminationConfig", "TrackingEnv",
    "WeightedSource",
]
