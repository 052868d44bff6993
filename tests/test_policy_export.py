"""ONNX export of the step graph: onnxruntime reproduces PyTorch, metadata carries the G1 constants."""

from __future__ import annotations

import json

import numpy as np
import onnx
import onnxruntime as ort
import torch
from typer.testing import CliRunner

from cli.app import app
from holodata.core.robot import g1
from holotrain.export import INPUTS, OUTPUTS, check_onnx, example_inputs, export_onnx
from holotrain.policy import param_counts, save_policy
from tests.helpers import TINY, make_policy

torch.set_num_threads(1)


def test_onnx_step_matches_pytorch_and_carries_robot_constants(tmp_path):
    policy = make_policy()
    path = tmp_path / "policy.onnx"
    export_onnx(policy, path)
    assert check_onnx(policy, path, batch=4) < 1e-5

    # Drive the exported graph as a deployment would: feed the cache back, restart one env mid-way.
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    obs = torch.randn(2, 3 * TINY.context, TINY.obs_dim, generator=torch.Generator().manual_seed(11))
    _, k, v, pos = example_inputs(policy, batch=2)
    feed = {"k_cache": np.zeros_like(k.numpy()), "v_cache": np.zeros_like(v.numpy()),
            "pos": np.zeros(2, dtype=np.int64)}
    cache = policy.new_cache(2)
    for t in range(obs.shape[1]):
        feed["obs"] = obs[:, t].numpy()
        action, feed["k_cache"], feed["v_cache"], feed["pos"] = session.run(OUTPUTS, feed)
        with torch.no_grad():
            expected = policy.step(obs[:, t], cache)
        np.testing.assert_allclose(action, expected.numpy(), atol=1e-5)
        if t == 10:
            feed["pos"][1] = 0
            cache.reset(torch.tensor([1]))

    props = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    spec = g1()
    assert props["joint_names"].split(",") == list(spec.joint_names)
    for key, value in (("default_joint_pos", spec.default_dof_pos), ("action_scale", spec.action_scale),
                       ("kp", spec.kp), ("kd", spec.kd)):
        np.testing.assert_allclose(np.array(props[key].split(","), dtype=float), value, rtol=1e-8)
    assert json.loads(props["policy_config"])["context"] == TINY.context
    assert [i.name for i in session.get_inputs()] == INPUTS


def test_cli_export_and_policy_info(tmp_path):
    ckpt = tmp_path / "model.pt"
    save_policy(make_policy(), ckpt)
    out = tmp_path / "policy.onnx"
    runner = CliRunner()
    result = runner.invoke(app, ["export", "--policy", str(ckpt), "--out", str(out), "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert out.is_file() and summary["max_abs_error"] < 1e-4

    bad = tmp_path / "bad.pt"
    bad.write_text("not torch")
    result = runner.invoke(app, ["export", "--policy", str(bad), "--out", str(out)])
    assert result.exit_code == 1
    assert str(bad) in result.output and "Traceback" not in result.output

    result = runner.invoke(app, ["policy", "info", "--config", "paper", "--json"])
    assert result.exit_code == 0, result.output
    counts = json.loads(result.stdout.strip().splitlines()[-1])
    assert counts["total"] > 50 * counts["active"]
    result = runner.invoke(app, ["policy", "info", "--policy", str(ckpt), "--json"])
    assert json.loads(result.stdout.strip().splitlines()[-1])["total"] == param_counts(TINY)["total"]
