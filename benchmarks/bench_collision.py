"""Training collision model: what the minimal model saves per physics step, and what it changes in evaluation.

    python benchmarks/bench_collision.py [--policy pd-replay|CHECKPOINT] [--window 2] [--every 1] [--json]

(a) µs per 5 ms physics step of the full and the minimal model (`holodata.robot.COLLISION_MODELS`), side by
side in this process: `--envs` bare simulations (one thread) started at reference states of the walking clip
and driven by PD replay of it for `--steps` control steps (0.4 s: still upright, as a training episode
mostly is), best of `--repeats`; contacts per physics step alongside.
(b) The same controller in the deployment environment under each model: windows of `--window` s every
`--every` s of the real clips (../shared/data/g1_csv, converted in-process), each started from its first
frame's reference state, and the means of the evaluation metrics per clip and model; `delta` is minimal − full
(relative for the error metrics).
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from pathlib import Path

import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from holodata.core.robot import COLLISION_MODELS, build_sim_model, g1  # noqa: E402
from holodata.formats.motion import RobotMotion  # noqa: E402
from holotrain import metrics as M  # noqa: E402
from holotrain.env.frames import to_local  # noqa: E402
from holotrain.evaluation.controllers import make_controller  # noqa: E402
from holotrain.evaluation.rollout import simulate  # noqa: E402

CLIPS = Path(__file__).resolve().parents[2] / "shared" / "data" / "g1_csv"
WALK = CLIPS / "walk1_subject1.csv"
DECIMATION = 4
METRICS = ("mpkpe_mm", "mpjpe_rad", "root_vel_err_mm_per_frame", "success", "frames")


def window_metrics(motion: RobotMotion, starts, frames: int, collision: str, policy: str = "pd-replay") \
        -> dict[str, float]:
    """Means over `policy`'s deployment rollouts of `motion`'s windows (frames start..start+frames−1), each
    from its first frame's reference state; `frames` the mean evaluated frames (up to a failure)."""
    spec = g1()
    controller = make_controller(policy)
    rows = []
    for s in starts:
        window = RobotMotion(fps=motion.fps, root_pos_w=motion.root_pos_w[s:s + frames],
                             root_quat_w=motion.root_quat_w[s:s + frames], dof_pos=motion.dof_pos[s:s + frames],
                             metadata={}).with_bodies(spec)
        r = simulate(window, controller, spec, collision=collision)
        b, rb = r.robot.bodies, r.ref.bodies
        rows.append(M.clip_metrics(b.body_pos_w, b.body_quat_w, r.robot.dof_pos, rb.body_pos_w, rb.body_quat_w,
                                   r.ref.dof_pos, r.clip_frames))
    return {k: float(np.nanmean([float(getattr(m, k)) for m in rows])) for k in METRICS}


def physics_step_us(motion: RobotMotion, n: int, steps: int, repeats: int) -> dict[str, dict[str, float]]:
    """collision model → µs per physics step and contacts per physics step under PD replay of `motion`."""
    spec = g1()
    b = motion.with_bodies(spec).bodies
    starts = np.linspace(0, motion.num_frames - steps - 2, n).astype(int)
    qpos = np.concatenate([motion.root_pos_w[starts], motion.root_quat_w[starts], motion.dof_pos[starts]], -1)
    qvel = np.concatenate([b.body_lin_vel_w[starts, 0], to_local(motion.root_quat_w[starts],
                                                                  b.body_ang_vel_w[starts, 0]), b.dof_vel[starts]], -1)
    runs = {}
    for name in COLLISION_MODELS:
        model = build_sim_model(spec, collision=name)
        models = [copy.copy(model) for _ in range(n)]
        runs[name] = (models, [mujoco.MjData(m) for m in models])
    best = {name: {"us_per_physics_step": float("inf"), "contacts_per_step": 0.0} for name in runs}
    for _ in range(repeats):
        for name, (models, datas) in runs.items():  # in turns: load from other jobs hits both alike
            for i, d in enumerate(datas):
                mujoco.mj_resetData(models[i], d)
                d.qpos[:], d.qvel[:] = qpos[i], qvel[i]
            contacts = 0
            t = time.perf_counter()
            for k in range(steps):
                for i, d in enumerate(datas):
                    d.ctrl[:] = motion.dof_pos[starts[i] + k + 1]
                    mujoco.mj_step(models[i], d, nstep=DECIMATION)
                    contacts += d.ncon
            us = 1e6 * (time.perf_counter() - t) / (n * steps * DECIMATION)
            best[name] = {"us_per_physics_step": min(best[name]["us_per_physics_step"], us),
                          "contacts_per_step": contacts / (n * steps)}
    return best


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", default="pd-replay", help="pd-replay, a checkpoint or an .onnx file")
    p.add_argument("--window", type=float, default=2.0, help="window length, s")
    p.add_argument("--every", type=float, default=1.0, help="window spacing, s")
    p.add_argument("--envs", type=int, default=32)
    p.add_argument("--steps", type=int, default=20, help="control steps per timing run")
    p.add_argument("--repeats", type=int, default=4)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    if not WALK.is_file():
        raise SystemExit(f"{CLIPS}: the real clips are needed (../shared/data/g1_csv)")
    from holodata.ingest.convert import convert_file

    motions = {f.stem: convert_file(f) for f in sorted(CLIPS.glob("*.csv"))}
    timing = physics_step_us(motions[WALK.stem], args.envs, args.steps, args.repeats)
    res: dict = {"physics": timing, "policy": args.policy, "window_s": args.window, "every_s": args.every,
                 "clips": {}}
    for clip, motion in motions.items():
        frames = int(round(args.window * motion.fps))
        starts = range(0, motion.num_frames - frames + 1, int(round(args.every * motion.fps)))
        per = {c: window_metrics(motion, starts, frames, c, args.policy) for c in COLLISION_MODELS}
        full, minimal = per["full"], per["minimal"]
        delta = {k: (minimal[k] - full[k]) / full[k] if k in METRICS[:3] else minimal[k] - full[k] for k in METRICS}
        res["clips"][clip] = {"windows": len(starts), **per, "delta": delta}
    if args.json:
        print(json.dumps(res))
        return 0
    print(f"(a) µs per physics step, {args.envs} simulations, PD replay of the walking clip, best of {args.repeats}")
    for name, t in timing.items():
        print(f"    {name:<8s} {t['us_per_physics_step']:6.1f} µs   {t['contacts_per_step']:5.1f} contacts")
    print(f"(b) {args.policy} on {args.window:g} s windows every {args.every:g} s, deployment env; "
          "delta = minimal − full")
    for clip, r in res["clips"].items():
        d = r["delta"]
        print(f"    {clip:<24s} {r['windows']:4d} windows  MPKPE {r['full']['mpkpe_mm']:6.1f} mm "
              f"({100 * d['mpkpe_mm']:+.1f}%)  MPJPE {r['full']['mpjpe_rad']:.4f} rad ({100 * d['mpjpe_rad']:+.1f}%)  "
              f"root vel {r['full']['root_vel_err_mm_per_frame']:5.2f} mm/frame "
              f"({100 * d['root_vel_err_mm_per_frame']:+.1f}%)  success {r['full']['success']:.2f} "
              f"({d['success']:+.2f})  frames {r['full']['frames']:5.1f} ({d['frames']:+.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
