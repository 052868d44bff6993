"""Retargeting throughput and faithfulness: holo's retargeter vs a GMR-style baseline, same clip, same targets.

Both solvers get the same scaled human targets at 50 fps, in one process, one after the other. The baseline
follows GMR's public loop: two stages of mink `FrameTask`s with GMR's SMPL-X → G1 weights
(lm_damping 1), damping 0.5, daqp, each stage re-solved while the stacked task error improves by more than
0.001 (at most 10 extra solves), warm-started from the previous frame; unlike GMR it passes its
`ConfigurationLimit` by keyword, so its joint limits do apply. It has no contact handling, so it gets the
scaled targets; holo gets the same targets with its planted feet. Key-body errors are measured against the
scaled targets for both.

Rates are frames per CPU-second of the benchmark process (best of `--repeats`), which other jobs on a shared
machine barely inflate; wall-clock rates are printed beside them. `--workers N` also runs holo on N copies of
the clip in N processes at once and reports the aggregate wall-clock rate against one process.

    python benchmarks/bench_retarget.py [--clip FILE] [--repeats 3] [--workers 2] [--json]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import time
import warnings
from pathlib import Path

import mink
import mujoco
import numpy as np

from holodata.core.contacts import ContactChecker
from holodata.formats.human import resample
from holodata.ingest.importer import import_file
from holodata.retarget.clip import drop_reference_frames
from holodata.retarget.config import config_path_for, load_config
from holodata.retarget.report import retarget_report
from holodata.retarget.solver import Retargeter, SolveStats
from holodata.retarget.targets import Targets, build_targets, plant_feet

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
DEFAULT_CLIP = SHARED / "amass" / "accad_c17_run_change_direction_smplx_stageii.npz"

# GMR's SMPL-X → G1 table: robot body → (stage-1 position, orientation cost), (stage-2 ...). The menagerie
# G1 has no toe link; its foot is the ankle roll link.
GMR_TABLE = {
    "pelvis": ((100, 10), (100, 5)),
    "left_ankle_roll_link": ((100, 10), (100, 50)),
    "right_ankle_roll_link": ((100, 10), (100, 50)),
    "left_hip_roll_link": ((0, 10), (10, 5)),
    "right_hip_roll_link": ((0, 10), (10, 5)),
    "left_knee_link": ((0, 10), (10, 5)),
    "right_knee_link": ((0, 10), (10, 5)),
    "left_shoulder_yaw_link": ((0, 10), (10, 5)),
    "right_shoulder_yaw_link": ((0, 10), (10, 5)),
    "left_elbow_link": ((0, 10), (10, 5)),
    "right_elbow_link": ((0, 10), (10, 5)),
    "left_wrist_yaw_link": ((0, 10), (10, 5)),
    "right_wrist_yaw_link": ((0, 10), (10, 5)),
    "torso_link": ((0, 10), (0, 10)),
}
QUALITY_KEYS = ("mean_err_mm", "max_err_mm", "contact_height_max_mm", "contact_slide_max_mm", "limit_violations",
                "max_penetration_m", "self_collision_frames", "jerk_mean", "max_joint_speed")
# GMR drives the shoulder yaw link with the human shoulder, whose target holo builds for the shoulder roll link
# (the same human joint and, at q = 0, the same rest rotation).
TARGET_OF = {"left_shoulder_yaw_link": "left_shoulder_roll_link", "right_shoulder_yaw_link": "right_shoulder_roll_link"}


class GMRStyle:
    """GMR's per-frame two-stage IK on a given model."""

    def __init__(self, model: mujoco.MjModel, q0: np.ndarray, bodies: tuple[str, ...]):
        self.configuration = mink.Configuration(model, q0)
        self.columns = [bodies.index(TARGET_OF.get(b, b)) for b in GMR_TABLE]
        self.stages = [[mink.FrameTask(b, "body", position_cost=w[s][0], orientation_cost=w[s][1], lm_damping=1.0)
                        for b, w in GMR_TABLE.items()] for s in (0, 1)]
        self.limits = [mink.ConfigurationLimit(model)]
        self.dt = model.opt.timestep

    def _error(self, tasks) -> float:
        return float(np.linalg.norm(np.concatenate([t.compute_error(self.configuration) for t in tasks])))

    def _stage(self, tasks) -> None:
        cfg = self.configuration
        err = self._error(tasks)
        for _ in range(11):
            v = mink.solve_ik(cfg, tasks, self.dt, "daqp", damping=0.5, limits=self.limits)
            cfg.integrate_inplace(v, self.dt)
            new = self._error(tasks)
            if err - new <= 0.001:
                break
            err = new

    def solve(self, targets: Targets) -> np.ndarray:
        out = np.empty((len(targets.pos), self.configuration.model.nq))
        for t in range(len(targets.pos)):
            for tasks in self.stages:
                for task, k in zip(tasks, self.columns, strict=True):
                    task.set_target(mink.SE3(np.concatenate([targets.quat[t, k], targets.pos[t, k]])))
                self._stage(tasks)
            out[t] = self.configuration.q
        return out


def quality(retargeter: Retargeter, qpos: np.ndarray, scaled: Targets, planted: Targets,
            checker: ContactChecker) -> dict:
    """holo's retarget report for any solution of these targets (contacts judged on the human's)."""
    rep = retarget_report(retargeter, qpos, scaled, planted, 50.0, checker, SolveStats(np.ones(len(qpos)), 0.0))
    return {k: rep[k] for k in QUALITY_KEYS}


def best_of(fn, repeats: int) -> dict:
    """Fastest of `repeats` runs: CPU seconds of this process (what other jobs on a shared machine do not
    inflate) and wall seconds."""
    cpu, wall = np.inf, np.inf
    for _ in range(repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        fn()
        cpu, wall = min(cpu, time.process_time() - c0), min(wall, time.perf_counter() - w0)
    return {"cpu": cpu, "wall": wall}


def prepare(clip: Path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        # The same input preparation as `holodata.retarget.clip.retarget`.
        human = resample(drop_reference_frames(import_file(clip))[0], 50.0)
    config = load_config(config_path_for(human.skeleton))
    retargeter = Retargeter(config)
    scaled = build_targets(human, config, retargeter.rest)
    planted = plant_feet(scaled, human, config, retargeter.rest)
    return retargeter, scaled, planted


def _holo_worker(args) -> tuple[int, float]:
    """Frames retargeted and CPU seconds spent, in one worker process."""
    clip, repeats = args
    retargeter, _, planted = prepare(Path(clip))
    start = time.process_time()
    for _ in range(repeats):
        retargeter.solve(planted, 50.0)
    return len(planted.pos) * repeats, time.process_time() - start


def parallel_rate(clip: Path, workers: int, repeats: int) -> tuple[float, float]:
    """Aggregate wall-clock holo frames/s of `workers` processes retargeting the clip at the same time, and
    their mean frames per CPU-second (which stays flat when the work parallelises and cores are free)."""
    ctx = mp.get_context("spawn")
    with ctx.Pool(workers) as pool:
        pool.map(_holo_worker, [(str(clip), 0)] * workers)  # imports and model builds, outside the clock
        start = time.perf_counter()
        results = pool.map(_holo_worker, [(str(clip), repeats)] * workers)
        wall = time.perf_counter() - start
    return sum(n for n, _ in results) / wall, float(np.mean([n / c for n, c in results]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clip", type=Path, default=DEFAULT_CLIP)
    ap.add_argument("--repeats", type=int, default=3, help="best of this many runs per solver")
    ap.add_argument("--workers", type=int, default=0, help="also measure N parallel holo processes")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    retargeter, scaled, planted = prepare(args.clip)
    T = len(scaled.pos)
    holo_q, _ = retargeter.solve(planted, 50.0)
    holo_t = best_of(lambda: retargeter.solve(planted, 50.0), args.repeats)
    # Both start from the same settled first frame; the baseline keeps its last run's result.
    base = {}

    def run_baseline():
        base["q"] = GMRStyle(retargeter.model, holo_q[0], scaled.bodies).solve(scaled)

    base_t = best_of(run_baseline, args.repeats)
    result = {
        "clip": args.clip.name,
        "frames": T,
        "holo_frames_per_s": T / holo_t["cpu"],
        "baseline_frames_per_s": T / base_t["cpu"],
        "speedup": base_t["cpu"] / holo_t["cpu"],
        "holo_wall_frames_per_s": T / holo_t["wall"],
        "baseline_wall_frames_per_s": T / base_t["wall"],
    }
    checker = ContactChecker(retargeter.spec)
    holo_quality = quality(retargeter, holo_q, scaled, planted, checker)
    base_quality = quality(retargeter, base["q"], scaled, planted, checker)
    result.update({"holo_mean_err_mm": holo_quality["mean_err_mm"],
                   "baseline_mean_err_mm": base_quality["mean_err_mm"],
                   "holo": holo_quality, "baseline": base_quality})
    if args.workers:
        one, one_cpu = parallel_rate(args.clip, 1, args.repeats)
        many, many_cpu = parallel_rate(args.clip, args.workers, args.repeats)
        result.update({"workers": args.workers, "one_worker_frames_per_s": one,
                       f"{args.workers}_workers_frames_per_s": many, "parallel_scaling": many / one,
                       "one_worker_cpu_frames_per_s": one_cpu, "per_worker_cpu_frames_per_s": many_cpu})
    print(f"clip {result['clip']}: {T} frames at 50 fps")
    print(f"holo      {result['holo_frames_per_s']:8.0f} frames/s per CPU-s ({result['holo_wall_frames_per_s']:.0f} "
          f"wall)   mean key-body error {result['holo_mean_err_mm']:6.1f} mm")
    print(f"GMR-style {result['baseline_frames_per_s']:8.0f} frames/s per CPU-s "
          f"({result['baseline_wall_frames_per_s']:.0f} wall)   mean key-body error "
          f"{result['baseline_mean_err_mm']:6.1f} mm")
    print(f"speedup   {result['speedup']:8.2f}x")
    print(f"{'quality':24s} {'holo':>10s} {'GMR-style':>10s}")
    for k in QUALITY_KEYS:
        print(f"{k:24s} {holo_quality[k]:10.3f} {base_quality[k]:10.3f}")
    if args.workers:
        print(f"workers   1: {result['one_worker_frames_per_s']:.0f} frames/s, {args.workers}: "
              f"{result[f'{args.workers}_workers_frames_per_s']:.0f} frames/s ({result['parallel_scaling']:.2f}x "
              f"wall); per CPU-s per worker {one_cpu:.0f} alone, {many_cpu:.0f} with {args.workers}")
    if args.json:
        print(json.dumps(result))


if __name__ == "__main__":
    main()
