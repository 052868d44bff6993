"""What drives the simulated robot during an evaluation: a trained policy (PyTorch or ONNX) or PD replay.

A controller maps the environment's actor observation (1, obs_dim) at control step t to a normalised
action (1, 29); the environment turns it into joint targets q0 + s ⊙ a. `reset` starts a new clip.
Controllers hold per-clip state (the policy's KV cache), so each worker builds its own.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Protocol

import numpy as np

from holodata.core.errors import HoloError
from holodata.formats.motion import RobotMotion

PD_REPLAY = "pd-replay"
KINEMATIC = "kinematic"
BASELINES = (PD_REPLAY, KINEMATIC)


class Controller(Protocol):
    obs_dim: int | None  # the observation width it needs (None: it ignores observations)
    interface: dict  # what its observations and actions mean (`EnvConfig.interface`; {}: the report's)

    def reset(self, motion: RobotMotion, default_dof_pos: np.ndarray, action_scale: np.ndarray) -> None: ...

    def act(self, obs: np.ndarray, step: int) -> np.ndarray: ...


class PdReplay:
    """The reference's next joint angles as PD targets: a = (q̂_{t+1} − q0) / s, so q_tar = q̂_{t+1}.

    Step t moves the robot from frame t to frame t + 1 (the environment compares it with frame t + 1), so
    the target is the angle the reference reaches at the end of the step.
    """

    obs_dim = None
    interface: dict = {}

    def reset(self, motion: RobotMotion, default_dof_pos: np.ndarray, action_scale: np.ndarray) -> None:
        last = motion.num_frames - 1
        self._actions = (motion.dof_pos[np.minimum(np.arange(motion.num_frames) + 1, last)]
                         - default_dof_pos) / action_scale

    def act(self, obs: np.ndarray, step: int) -> np.ndarray:
        return self._actions[step][None]


class TorchPolicy:
    """A policy stepped with its KV cache (action mean, no sampling) on its own device: a `save_policy`
    checkpoint (`load`), or the live policy of a training run (its periodic evaluation)."""

    def __init__(self, policy):
        import torch

        self._torch = torch
        self.policy = policy
        self.obs_dim = policy.cfg.obs_dim
        self.interface = policy.interface
        self._device = policy.log_std.device

    @classmethod
    def load(cls, path: str | os.PathLike) -> TorchPolicy:
        import torch

        from holotrain.policy import load_policy

        # Batch-1 steps of a small network only lose time to intra-op threads (badly so on a loaded machine:
        # ~8 ms instead of ~1 ms per step here), and evaluation spreads clips over processes instead.
        torch.set_num_threads(1)
        return cls(load_policy(path))

    def reset(self, motion: RobotMotion, default_dof_pos: np.ndarray, action_scale: np.ndarray) -> None:
        self._cache = self.policy.new_cache(1)

    def act(self, obs: np.ndarray, step: int) -> np.ndarray:
        torch = self._torch
        with torch.no_grad():
            mean = self.policy.step(torch.as_tensor(obs, dtype=torch.float32, device=self._device), self._cache)
        return mean.cpu().numpy().astype(np.float64)


class OnnxPolicy:
    """`holo export`'s step graph in onnxruntime; the controller owns the cache tensors and position."""

    def __init__(self, path: str | os.PathLike):
        import onnxruntime as ort

        from holotrain.export import INPUTS, OUTPUTS

        options = ort.SessionOptions()
        options.intra_op_num_threads = 1  # batch-1 steps gain nothing from a thread pool; workers use the cores
        try:
            self.session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        except Exception as e:  # onnxruntime raises its own exception types for unreadable graphs
            raise HoloError(path, f"not a loadable ONNX model ({type(e).__name__})") from None
        meta = self.session.get_modelmeta().custom_metadata_map
        try:
            self.obs_dim = int(meta["obs_dim"])
            self._cache_shape = (1, int(meta["n_layers"]), int(meta["context"]), int(meta["n_kv_heads"]),
                                 int(meta["head_dim"]))
            self.interface = json.loads(meta.get("interface", "{}"))
        except (KeyError, ValueError):
            raise HoloError(path, "ONNX model lacks holo's policy metadata (export it with holo export)") \
                from None
        self._inputs, self._outputs = INPUTS, OUTPUTS

    def reset(self, motion: RobotMotion, default_dof_pos: np.ndarray, action_scale: np.ndarray) -> None:
        self._k = np.zeros(self._cache_shape, np.float32)
        self._v = np.zeros(self._cache_shape, np.float32)
        self._pos = np.zeros(1, np.int64)

    def act(self, obs: np.ndarray, step: int) -> np.ndarray:
        feed = dict(zip(self._inputs, (obs.astype(np.float32), self._k, self._v, self._pos), strict=True))
        action, self._k, self._v, self._pos = self.session.run(self._outputs, feed)
        return action.astype(np.float64)


def make_controller(policy: str) -> Controller:
    """`pd-replay`, an `.onnx` file, or a PyTorch checkpoint (`kinematic` needs no controller)."""
    if policy == PD_REPLAY:
        return PdReplay()
    if policy == KINEMATIC:
        raise ValueError("the kinematic baseline does not simulate, so it has no controller")
    path = Path(policy)
    if not path.is_file():
        raise HoloError(path, f"policy not found (expected a checkpoint, an .onnx file, {' or '.join(BASELINES)})")
    return OnnxPolicy(path) if path.suffix.lower() == ".onnx" else TorchPolicy.load(path)
