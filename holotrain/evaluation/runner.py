"""Evaluate many clips, each in a worker process: rollout, metrics, dump and video per clip, then the tables.

Output folder:
    clips.parquet, clips.csv        one row per clip (`report.CLIP_SCHEMA`)
    datasets.parquet, datasets.csv  per-dataset means and the macro-average row `macro`
    summary.json                    the policy, the macro-average, missing datasets and failed clips
    plots/<metric>.png              a bar chart per metric across datasets
    rollouts/<dataset>/<clip>.npz   HoloMotion NPZ: `ref_*` of the reference and `robot_*` of the robot,
                                    frame-aligned over the evaluated frames
    videos/<dataset>/<clip>.mp4     robot with the reference as a ghost (failures, or all, or none)
"""

from __future__ import annotations

import functools
import json
import os
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from holodata.errors import write_text_atomic
from holodata.holonpz import motion_arrays, write_holomotion_npz
from holodata.robot import RobotSpec, g1
from holodata.workers import run_jobs
from holotrain import metrics as M
from holotrain.evaluation import report
from holotrain.evaluation.clips import EvalClip, load_clip
from holotrain.evaluation.controllers import KINEMATIC, make_controller
from holotrain.evaluation.rollout import Rollout, kinematic, simulate

RENDER_MODES = ("failures", "all", "none")


@dataclass(frozen=True)
class EvalSettings:
    """What every clip of one evaluation shares; picklable, so workers rebuild their controller from it.

    policy: `kinematic`, `pd-replay`, a checkpoint or an `.onnx` file · out: output folder (None: metrics
    only, no dumps or videos) · render: which clips get a video · video_seconds: videos show the last this
    many seconds of a rollout (the moments before a failure), since rendering costs far more than simulating ·
    noise: the actor observation noise of training (off in deployment).
    """

    policy: str
    out: Path | None = None
    render: str = "failures"
    dump: bool = True
    video_seconds: float = 5.0
    noise: bool = False
    robot_xml: str | None = None

    def __post_init__(self):
        if self.render not in RENDER_MODES:
            raise ValueError(f"render must be one of {', '.join(RENDER_MODES)}, got {self.render!r}")


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name) or "clip"


@functools.lru_cache(maxsize=2)
def _controller(policy: str):
    """One controller per worker process and policy (a checkpoint is loaded once, not once per clip)."""
    return make_controller(policy)


def rollout_clip(clip: EvalClip, settings: EvalSettings, spec: RobotSpec) -> Rollout:
    ref = load_clip(clip, spec)
    if settings.policy == KINEMATIC:
        return kinematic(ref)
    return simulate(ref, _controller(settings.policy), spec, settings.noise)


def evaluate_clip(clip: EvalClip, settings: EvalSettings) -> dict:
    """Roll one clip out and measure it; writes its dump and video under `settings.out`. Returns its row."""
    start = time.perf_counter()
    spec = g1(settings.robot_xml)
    r = rollout_clip(clip, settings, spec)
    b, rb = r.robot.bodies, r.ref.bodies
    m = M.clip_metrics(b.body_pos_w, b.body_quat_w, r.robot.dof_pos, rb.body_pos_w, rb.body_quat_w,
                       r.ref.dof_pos, r.clip_frames)
    row = {"clip": clip.name, "dataset": clip.dataset, "clip_frames": r.clip_frames,
           **{k: getattr(m, k) for k in M.ClipMetrics.__dataclass_fields__}, "rollout": None, "video": None}
    if settings.out is not None:
        rel = Path(_safe(clip.dataset)) / _safe(clip.name)
        if settings.dump:
            path = settings.out / "rollouts" / rel.with_suffix(".npz")
            ref = r.ref.replace(metadata={**r.ref.metadata, "eval": {
                "policy": settings.policy, "clip": clip.name, "dataset": clip.dataset,
                "clip_frames": r.clip_frames, "success": m.success, "failure_frame": m.failure_frame}})
            write_holomotion_npz(path, ref, spec, extra=motion_arrays(r.robot, spec, prefix="robot"))
            row["rollout"] = str(path.relative_to(settings.out))
        if settings.render == "all" or (settings.render == "failures" and not m.success):
            from holodata.render import render_qpos

            first = max(0, r.robot.num_frames - int(round(settings.video_seconds * r.robot.fps)))
            path = settings.out / "videos" / rel.with_suffix(".mp4")
            render_qpos(r.robot.qpos()[first:], r.robot.fps, path, spec, ghost_qpos=r.ref.qpos()[first:])
            row["video"] = str(path.relative_to(settings.out))
    row["seconds"] = time.perf_counter() - start
    return row


@dataclass(frozen=True)
class EvalResult:
    """rows: one per evaluated clip, in the order of the clips given · errors: (clip id, one-line error) of
    clips that could not be evaluated."""

    rows: list[dict]
    errors: list[tuple[str, str]]

    @property
    def datasets(self) -> list[dict]:
        return report.dataset_rows(self.rows)


def evaluate(clips: Sequence[EvalClip], settings: EvalSettings, workers: int = 1,
             on_done: Callable[[EvalClip], None] | None = None) -> EvalResult:
    """Evaluate `clips`, in `workers` spawned processes (1: in this process). A failing clip is recorded,
    never fatal. `on_done(clip)` is called as each finishes (progress bars)."""
    done = run_jobs(functools.partial(evaluate_clip, settings=settings), clips, workers,
                    on_done=None if on_done is None else lambda i, row, error: on_done(clips[i]))
    return EvalResult(rows=[row for row, _ in done if row is not None],
                      errors=[(clip.id, error) for clip, (_, error) in zip(clips, done, strict=True) if error])


def write_outputs(result: EvalResult, settings: EvalSettings, out: str | os.PathLike,
                  missing: Sequence[tuple[str, str]] = ()) -> dict:
    """The tables, the plots and summary.json in `out`; `missing` lists (dataset, why) of suite datasets
    without local clips. Returns the summary."""
    out = Path(out)
    report.write_table(report.clip_table(result.rows), out, "clips")
    datasets = result.datasets
    report.write_table(report.dataset_table(datasets), out, "datasets")
    if datasets:
        report.plot_metrics(datasets, out / "plots", Path(settings.policy).name)
    summary = {
        "policy": settings.policy,
        "clips": len(result.rows),
        "macro": next((d for d in datasets if d["dataset"] == report.MACRO), None),
        "datasets": [d for d in datasets if d["dataset"] != report.MACRO],
        "missing_datasets": [{"dataset": d, "why": w} for d, w in missing],
        "failed_clips": [{"clip": c, "error": e} for c, e in result.errors],
    }
    summary = _nan_to_none(summary)
    write_text_atomic(out / "summary.json", json.dumps(summary, indent=2, allow_nan=False) + "\n")
    return summary


def _nan_to_none(obj):
    """NaN (a metric with too few frames) as JSON null: NaN is not JSON, and other readers reject it."""
    if isinstance(obj, dict):
        return {k: _nan_to_none(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_nan_to_none(v) for v in obj]
    return None if isinstance(obj, float) and obj != obj else obj
