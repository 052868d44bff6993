"""Frames per second of `holo score`'s full scoring (kinematics, contacts, inverse dynamics) on one core.

The clip is the real walk (../shared/data/g1_csv/walk1_subject1.csv, 261 s at 50 fps) tiled `--repeat`
times; without ../shared, a synthetic swaying stand of the same length. Reports wall-clock and CPU-time
rates (the CPU figure is the one to compare on a shared machine) and the split between the parts:
`mujoco_pass` (FK + collision, one C call pair per frame), `dynamics` (finite differences, batched RNEA,
contact reasoning) and `kinematic_and_rest` (the total minus those two: speeds, jerk, skating, limits,
decision).

Usage: python benchmarks/bench_score.py [--repeat N] [--runs N] [--json]
"""

from __future__ import annotations

import os

# One core: keep BLAS and pinocchio's pool from spreading over threads.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from holodata.formats.motion import RobotMotion  # noqa: E402
from holodata.score.scorer import Scorer  # noqa: E402

WALK = Path(__file__).resolve().parents[2] / "shared" / "data" / "g1_csv" / "walk1_subject1.csv"


def long_clip(scorer: Scorer, repeat: int) -> tuple[RobotMotion, str]:
    if WALK.is_file():
        from holodata.ingest.convert import convert_file

        m = convert_file(WALK)
        source = f"{WALK.name} x{repeat}"
    else:
        spec = scorer.spec
        T = 13066
        t = np.arange(T) / 50.0
        dof = np.tile(spec.default_dof_pos, (T, 1)) + 0.2 * np.sin(2 * np.pi * 0.5 * t)[:, None]
        root = np.tile([0.0, 0.0, spec.default_root_height], (T, 1))
        m = RobotMotion(50.0, root, np.tile([1.0, 0, 0, 0], (T, 1)), np.clip(dof, spec.dof_lower, spec.dof_upper))
        source = f"synthetic sway x{repeat}"
    # Tiling keeps the walk's own positions, so each copy repeats the same floor contacts.
    tile = lambda x: np.concatenate([x] * repeat)  # noqa: E731
    return m.replace(root_pos_w=tile(m.root_pos_w), root_quat_w=tile(m.root_quat_w), dof_pos=tile(m.dof_pos)), source


def timed(fn, *args):
    w, c = time.perf_counter(), time.process_time()
    out = fn(*args)
    return out, time.perf_counter() - w, time.process_time() - c


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2, help="tile the clip this many times")
    ap.add_argument("--runs", type=int, default=5, help="best of this many runs")
    ap.add_argument("--json", action="store_true", help="print one JSON object on the last line")
    args = ap.parse_args()

    scorer = Scorer()
    motion, source = long_clip(scorer, args.repeat)
    T = motion.num_frames
    scorer.score_motion(motion)  # warm caches
    c = scorer.config
    qpos = motion.qpos()
    rp = scorer.robot_pass(qpos)
    sup = scorer.support(rp)
    # Best of N for each part on its own: on a shared machine the minimum is the least disturbed run.
    wall = cpu = pass_cpu = dyn_cpu = float("inf")
    for _ in range(args.runs):
        _, w, t = timed(scorer.score_motion, motion)
        wall, cpu = min(wall, w), min(cpu, t)
        pass_cpu = min(pass_cpu, timed(scorer.robot_pass, qpos)[2])
        dyn_cpu = min(dyn_cpu, timed(scorer.dynamics.analyse, motion, rp.body_pos, rp.body_rot, sup,
                                     c.smooth_sigma_s, c.friction, c.cop_margin_m, c.force_tol_frac)[2])
    best = {"wall": wall, "cpu": cpu, "pass": pass_cpu, "dyn": dyn_cpu}
    kin = max(best["cpu"] - best["pass"] - best["dyn"], 0.0)
    result = {
        "clip": source,
        "frames": T,
        "frames_per_s": T / best["wall"],
        "frames_per_cpu_s": T / best["cpu"],
        "us_per_frame_cpu": {
            "total": 1e6 * best["cpu"] / T,
            "mujoco_pass": 1e6 * best["pass"] / T,
            "dynamics": 1e6 * best["dyn"] / T,
            "kinematic_and_rest": 1e6 * kin / T,
        },
        "target_frames_per_s": 30000,
    }
    if not args.json:
        us = result["us_per_frame_cpu"]
        print(f"{source}: {T} frames  {result['frames_per_s']:.0f} frames/s wall, "
              f"{result['frames_per_cpu_s']:.0f} frames/s CPU")
        print("  µs/frame (CPU): " + ", ".join(f"{k} {v:.1f}" for k, v in us.items()))
    print(json.dumps(result))


if __name__ == "__main__":
    main()
