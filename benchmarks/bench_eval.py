"""Evaluated frames per second of `holo eval` for pd-replay and a compact (untrained) policy, PyTorch and ONNX.

Two numbers per controller:
- end-to-end: `evaluate()` over windows of the real walking clip (clip load, FK of the reference, environment
  set-up, simulation up to the end or the fall, metrics; no dumps or videos), evaluated frames / wall time;
- steady state: the deployment environment stepped for `--steps` control steps with the controller in the
  loop and no fall stop (what a long clip tracked by a good policy costs per frame).

    python benchmarks/bench_eval.py [--windows 8] [--window-frames 250] [--steps 1000] [--workers 1] [--json]

Measured on this 2-core machine (mujoco 4, torch CPU, one worker): pd-replay 590 end-to-end / 510 steady
frames/s (env 2.0 ms per step); compact policy PyTorch 320 / 316 (policy step 1.2 ms), ONNX 420 / 460 (0.35 ms).
Untrained controllers fall within about a second, so end-to-end runs are short and per-clip set-up counts;
`--workers 2` pays ~2.5 s of process start-up, which only a suite of many clips wins back.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from holodata.core.robot import g1
from holodata.formats.holonpz import write_holomotion_npz
from holodata.ingest.convert import convert_file
from holotrain.config import PolicyConfig
from holotrain.env import MotionListSource, TrackingEnv
from holotrain.evaluation.clips import find_clips
from holotrain.evaluation.controllers import make_controller
from holotrain.evaluation.rollout import deployment_config
from holotrain.evaluation.runner import EvalSettings, evaluate
from holotrain.export import export_onnx
from holotrain.policy import Policy, save_policy

WALK = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "g1_csv" / "walk1_subject1.csv"


def controllers(tmp: Path) -> tuple[tuple[str, str], ...]:
    """(result name, --policy value) of each benchmarked controller; policy files live in `tmp`."""
    return (("pd_replay", "pd-replay"), ("compact_policy_torch", str(tmp / "compact.pt")),
            ("compact_policy_onnx", str(tmp / "compact.onnx")))


def write_windows(walk, folder: Path, windows: int, frames: int) -> None:
    starts = np.linspace(0, walk.num_frames - frames, windows).astype(int)
    for i, s in enumerate(starts):
        part = walk.replace(root_pos_w=walk.root_pos_w[s:s + frames], root_quat_w=walk.root_quat_w[s:s + frames],
                            dof_pos=walk.dof_pos[s:s + frames], bodies=None)
        write_holomotion_npz(folder / f"walk_{i:02d}.npz", part)


def end_to_end(folder: Path, policy: str, workers: int) -> dict:
    clips = find_clips(folder)
    evaluate(clips[:1], EvalSettings(policy, out=None))  # imports, the process's environment, the policy load
    t0 = time.perf_counter()
    result = evaluate(clips, EvalSettings(policy, out=None), workers=workers)
    wall = time.perf_counter() - t0
    frames = sum(r["frames"] for r in result.rows)
    return {"clips": len(result.rows), "frames": frames, "seconds": wall, "frames_per_s": frames / wall}


def steady_state(walk, policy: str, steps: int) -> dict:
    spec = g1()
    ref = walk.replace(root_pos_w=walk.root_pos_w[:steps + 1], root_quat_w=walk.root_quat_w[:steps + 1],
                       dof_pos=walk.dof_pos[:steps + 1], bodies=None).with_bodies(spec)
    source = MotionListSource([ref], spec)
    env = TrackingEnv(source, deployment_config(), spec)
    controller = make_controller(policy)
    ob = env.reset(windows=source.whole_clips([0]))
    controller.reset(ref, env.default_dof_pos[0], env.action_scale)
    act_s = 0.0
    t0 = time.perf_counter()
    for t in range(steps):
        t1 = time.perf_counter()
        action = controller.act(ob.obs, t)
        act_s += time.perf_counter() - t1
        ob = env.step(action)
    wall = time.perf_counter() - t0
    env.close()
    # The controller's share is reported apart: an untrained policy drives the robot into contact-heavy states
    # whose physics cost differs from a tracked clip's.
    return {"steps": steps, "seconds": wall, "frames_per_s": steps / wall,
            "controller_ms_per_step": 1e3 * act_s / steps,
            "env_ms_per_step": 1e3 * (wall - act_s) / steps}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=8)
    ap.add_argument("--window-frames", type=int, default=250)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(1)
    walk = convert_file(WALK)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        write_windows(walk, tmp / "clips", args.windows, args.window_frames)
        torch.manual_seed(0)
        policy = Policy(PolicyConfig.compact()).eval()
        save_policy(policy, tmp / "compact.pt")
        export_onnx(policy, tmp / "compact.onnx")
        res = {}
        for name, policy in controllers(tmp):
            res[name] = {"end_to_end": end_to_end(tmp / "clips", policy, args.workers),
                         "steady_state": steady_state(walk, policy, args.steps)}
    res["workers"] = args.workers
    for name, _ in controllers(Path()):
        e, s = res[name]["end_to_end"], res[name]["steady_state"]
        print(f"{name}: end-to-end {e['frames_per_s']:,.0f} evaluated frames/s ({e['frames']} frames, "
              f"{e['clips']} clips, {e['seconds']:.1f} s); steady state {s['frames_per_s']:,.0f} frames/s "
              f"(controller {s['controller_ms_per_step']:.2f} ms + env {s['env_ms_per_step']:.2f} ms per step)")
    if args.json:
        print(json.dumps(res))


if __name__ == "__main__":
    main()
