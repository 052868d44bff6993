"""FK + velocity derivation throughput of `compute_body_states` on a long clip, one core.

Baseline, side by side in the same process, what a user would write: the G1 MJCF loaded once (outside the
timing), `mj_kinematics` per frame, then numpy time differences for the velocities. Prints frames/s of both
and their ratio.

    python benchmarks/bench_motion.py [--frames 50000] [--json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import mujoco
import numpy as np

from holodata.core import rotations as rot
from holodata.core.robot import g1
from holodata.formats.motion import DEFAULT_ANG_VEL, RobotMotion, compute_body_states

SHARED_WALK = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "g1_csv" / "walk1_subject1.csv"


def long_clip(frames: int) -> RobotMotion:
    """The real walking clip tiled to `frames` (or a synthetic sway when ../shared is absent)."""
    spec = g1()
    if SHARED_WALK.is_file():
        from holodata.ingest.convert import convert_file

        base = convert_file(SHARED_WALK)
        reps = int(np.ceil(frames / base.num_frames))
        take = lambda x: np.concatenate([x] * reps)[:frames]  # noqa: E731
        return RobotMotion(50.0, take(base.root_pos_w), take(base.root_quat_w), take(base.dof_pos))
    t = np.arange(frames) / 50.0
    dof = spec.default_dof_pos + 0.3 * np.sin(t)[:, None]
    return RobotMotion(50.0, np.c_[0.5 * t, 0 * t, 0.76 + 0 * t], rot.quat_from_rotvec(np.c_[0 * t, 0 * t, 0.2 * t]),
                       dof)


def baseline(model: mujoco.MjModel, data: mujoco.MjData, motion: RobotMotion) -> None:
    qpos = motion.qpos()
    pos = np.empty((motion.num_frames, model.nbody, 3))
    quat = np.empty((motion.num_frames, model.nbody, 4))
    for t in range(motion.num_frames):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        pos[t], quat[t] = data.xpos, data.xquat
    dt = 1 / motion.fps
    np.gradient(pos, dt, axis=0)
    rot.angular_velocity_world(quat, dt, DEFAULT_ANG_VEL)
    np.gradient(motion.dof_pos, dt, axis=0)


def best_of(fns, repeats: int = 5) -> list[float]:
    """Best time (s) of each function, run in turn, so that a busy machine slows them alike."""
    best = [float("inf")] * len(fns)
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            t0 = time.perf_counter()
            fn()
            best[i] = min(best[i], time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=50_000)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    motion = long_clip(args.frames)
    compute_body_states(motion)  # both models are built outside the timing
    model = mujoco.MjModel.from_xml_path(str(g1().xml_path))
    data = mujoco.MjData(model)
    holo_s, base_s = best_of([lambda: compute_body_states(motion), lambda: baseline(model, data, motion)])
    res = {
        "frames": motion.num_frames,
        "frames_per_s": motion.num_frames / holo_s,
        "baseline_mj_kinematics_frames_per_s": motion.num_frames / base_s,
        "ratio": base_s / holo_s,
    }
    print(f"holo FK + velocities: {res['frames_per_s']:,.0f} frames/s")
    print(f"per-frame mj_kinematics on the MJCF: {res['baseline_mj_kinematics_frames_per_s']:,.0f} frames/s")
    print(f"ratio: {res['ratio']:.2f}x")
    if args.json:
        print(json.dumps(res))


if __name__ == "__main__":
    main()
