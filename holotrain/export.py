"""ONNX export of the policy's step function, with the KV cache and position as explicit tensors.

Graph (opset 17), B dynamic:
    obs (B, D) float32, k_cache / v_cache (B, L, C, n_kv, hd) float32, pos (B,) int64
 -> action (B, A), k_cache_out, v_cache_out, pos_out = pos + 1
The normaliser is inside the graph, so the deployment feeds raw observations. The deployment owns the
cache: start it at zeros with pos 0, feed the outputs back, and zero pos when an episode restarts.
metadata_props carry the robot constants the controller needs: q_target = default_joint_pos +
action_scale * action, tracked with kp, kd, in `joint_names` order.
"""

from __future__ import annotations

import dataclasses
import json
import os
import warnings

import numpy as np
import torch
from torch import nn

from holotrain.policy import Policy

INPUTS = ["obs", "k_cache", "v_cache", "pos"]
OUTPUTS = ["action", "k_cache_out", "v_cache_out", "pos_out"]


class _Step(nn.Module):
    def __init__(self, policy: Policy):
        super().__init__()
        self.policy = policy

    def forward(self, obs, k, v, pos):
        return self.policy.step_kv(obs, k, v, pos)


def example_inputs(policy: Policy, batch: int = 1, seed: int = 0) -> tuple[torch.Tensor, ...]:
    """Random inputs of the exported graph; positions spread past C so the ring has wrapped."""
    cfg = policy.cfg
    g = torch.Generator().manual_seed(seed)
    shape = (batch, cfg.n_layers, cfg.context, cfg.n_kv_heads, cfg.head_dim)
    obs = torch.randn(batch, cfg.obs_dim, generator=g)
    k = torch.randn(shape, generator=g)
    v = torch.randn(shape, generator=g)
    pos = torch.randint(0, 3 * cfg.context, (batch,), generator=g)
    return obs, k, v, pos


def robot_metadata() -> dict[str, str]:
    """The G1 deployment constants from holodata.core.robot, as comma-separated strings."""
    from holodata.core.robot import g1

    spec = g1()

    def floats(a) -> str:
        return ",".join(f"{x:.9g}" for x in np.asarray(a, dtype=np.float64))

    return {
        "joint_names": ",".join(spec.joint_names),
        "default_joint_pos": floats(spec.default_dof_pos),
        "action_scale": floats(spec.action_scale),
        "kp": floats(spec.kp),
        "kd": floats(spec.kd),
    }


def export_onnx(policy: Policy, path: str | os.PathLike, metadata: dict[str, str] | None = None,
                interface: dict | None = None) -> None:
    """Write the step graph to `path`; metadata defaults to the G1's robot constants. `interface` (the
    training environment's `EnvConfig.interface`) is kept as JSON under `interface`."""
    import onnx

    cfg = policy.cfg
    if metadata is None:
        metadata = robot_metadata()
    was_training = policy.training
    batch_axes = {name: {0: "batch"} for name in INPUTS + OUTPUTS}
    # The TorchScript exporter: the torch.export-based one needs onnxscript, which holo does not install.
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(_Step(policy.eval()), example_inputs(policy), str(path), opset_version=17,
                          input_names=INPUTS, output_names=OUTPUTS, dynamic_axes=batch_axes, dynamo=False)
    policy.train(was_training)
    model = onnx.load(str(path))
    layout = {
        "obs_dim": cfg.obs_dim, "num_actions": cfg.num_actions, "context": cfg.context,
        "n_layers": cfg.n_layers, "n_kv_heads": cfg.n_kv_heads, "head_dim": cfg.head_dim,
        "ref_slice": ",".join(map(str, cfg.ref_slice)),
    }
    props = {**{k: str(v) for k, v in layout.items()}, **metadata,
             "policy_config": json.dumps(dataclasses.asdict(cfg)), "interface": json.dumps(interface or {})}
    for key, value in props.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.save(model, str(path))


def check_onnx(policy: Policy, path: str | os.PathLike, batch: int = 4, seed: int = 0) -> float:
    """Max abs difference between onnxruntime and PyTorch over all outputs, on random inputs."""
    import onnxruntime as ort

    inputs = example_inputs(policy, batch, seed)
    was_training = policy.training
    with torch.no_grad():
        expected = policy.eval().step_kv(*inputs)
    policy.train(was_training)
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got = session.run(OUTPUTS, {name: t.numpy() for name, t in zip(INPUTS, inputs, strict=True)})
    return max(float(np.abs(g - e.numpy()).max()) for g, e in zip(got, expected, strict=True))
