"""Evaluate many clips, each in a worker process: rollout, metrics, dump and video per clip, then the tables.

Output folder:
    clips.parquet, clips.csv        one row per clip (`report.CLIP_SCHEMA`)
    datasets.parquet, datasets.csv  per-dataset means and the macro-average row `macro`
    summary.json                    the policy, the macro-average, missing datasets and failed clips
                                    (written last: its presence marks a complete set of tables)
    plots/<metric>.png              a bar chart per metric across datasets
    rollouts/<dataset>/<clip>.npz   HoloMotion NPZ: `ref_*` of the reference and `robot_*` of the robot,
                                    frame-aligned over the evaluated frames
    videos/<dataset>/<clip>.mp4     robot with the reference as a ghost (failures, or all, or none), rendered
                                    after the tables are written, so that no rendering problem costs metrics
"""

from __future__ import annotations

import functools
import json
import os
import re
import unicodedata
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from holodata.core.errors import HoloError
from holodata.core.files import json_safe, write_text_atomic
from holodata.core.robot import RobotSpec, g1
from holodata.core.workers import run_jobs
from holodata.formats.holonpz import motion_arrays, write_holomotion_npz
from holodata.render import offscreen
from holotrain import metrics as M
from holotrain.evaluation import report
from holotrain.evaluation.clips import EvalClip, load_clip
from holotrain.evaluation.controllers import KINEMATIC, Controller, make_controller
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
    """A file name keeping every letter and digit of `name`, in any script (`走路 walk` → `走路_walk`)."""
    return re.sub(r"[^\w.-]+", "_", unicodedata.normalize("NFC", name)).lstrip(".") or "clip"


def output_names(clips: Sequence[EvalClip]) -> list[str]:
    """Per clip, `<dataset>/<clip>` (no suffix) for its dump and video: unique, also on a file system that
    ignores case; a name that clashes once made safe gets `_2`, `_3`, … in the order of `clips`."""
    taken: set[str] = set()
    names = []
    for c in clips:
        base = f"{_safe(c.dataset)}/{_safe(c.name)}"
        name, n = base, 1
        while name.casefold() in taken:
            n += 1
            name = f"{base}_{n}"
        taken.add(name.casefold())
        names.append(name)
    return names


@functools.lru_cache(maxsize=2)
def _controller(policy: str):
    """One controller per worker process and policy (a checkpoint is loaded once, not once per clip)."""
    return make_controller(policy)


def rollout_clip(clip: EvalClip, settings: EvalSettings, spec: RobotSpec,
                 controller: Controller | None = None) -> Rollout:
    """The clip's rollout, driven by `controller` (a live policy during training) or else `settings.policy`'s;
    a clip of one frame at the control rate is refused (`HoloError`): with no control step there is nothing
    to track, no velocity to compare and no success to claim."""
    ref = load_clip(clip, spec)
    if ref.num_frames < 2:
        where = clip.path if clip.key is None else f"{clip.path} (clip {clip.key!r})"
        raise HoloError(where, f"has {ref.num_frames} frame at {ref.fps:g} fps; evaluation needs at least 2 "
                        "(one control step)")
    if settings.policy == KINEMATIC:
        return kinematic(ref)
    return simulate(ref, controller or _controller(settings.policy), spec, settings.noise)


@dataclass(frozen=True)
class Video:
    """A video still to render: the last `video_seconds` of a rollout, (T, 36) qpos of the robot and of the
    reference (its ghost) at `fps`; `path` is relative to the output folder."""

    path: str
    robot_qpos: np.ndarray
    ref_qpos: np.ndarray
    fps: float


def evaluate_clip(clip: EvalClip, settings: EvalSettings, out_name: str | None = None,
                  controller: Controller | None = None) -> dict:
    """Roll one clip out and measure it; writes its dump under `settings.out` as `out_name` (default: from
    `output_names`). Returns its row. `controller` drives the robot instead of `settings.policy`'s (a live
    policy during training)."""
    return _evaluate_clip(clip, settings, out_name, controller)[0]


def _evaluate_clip(clip: EvalClip, settings: EvalSettings, out_name: str | None = None,
                   controller: Controller | None = None) -> tuple[dict, Video | None]:
    """The clip's row, and the video it should get (rendered later, by `render_videos`)."""
    spec = g1(settings.robot_xml)
    r = rollout_clip(clip, settings, spec, controller)
    b, rb = r.robot.bodies, r.ref.bodies
    m = M.clip_metrics(b.body_pos_w, b.body_quat_w, r.robot.dof_pos, rb.body_pos_w, rb.body_quat_w,
                       r.ref.dof_pos, r.clip_frames)
    row = {"clip": clip.name, "dataset": clip.dataset, "clip_frames": r.clip_frames,
           **{k: getattr(m, k) for k in M.ClipMetrics.__dataclass_fields__}, "rollout": None, "video": None}
    video = None
    if settings.out is not None:
        rel = out_name or output_names([clip])[0]
        if settings.dump:
            path = settings.out / "rollouts" / f"{rel}.npz"
            ref = r.ref.replace(metadata={**r.ref.metadata, "eval": {
                "policy": settings.policy, "clip": clip.name, "dataset": clip.dataset,
                "clip_frames": r.clip_frames, "success": m.success, "failure_frame": m.failure_frame}})
            write_holomotion_npz(path, ref, spec, extra=motion_arrays(r.robot, spec, prefix="robot"))
            row["rollout"] = str(path.relative_to(settings.out))
        if settings.render == "all" or (settings.render == "failures" and not m.success):
            first = max(0, r.robot.num_frames - int(round(settings.video_seconds * r.robot.fps)))
            video = Video(f"videos/{rel}.mp4", r.robot.qpos()[first:], r.ref.qpos()[first:], r.robot.fps)
    return row, video


@dataclass(frozen=True)
class EvalResult:
    """rows: one per evaluated clip, in the order of the clips given · errors: (clip id, one-line error) of
    clips that could not be evaluated · videos: (index into rows, video) still to render."""

    rows: list[dict]
    errors: list[tuple[str, str]]
    videos: tuple[tuple[int, Video], ...] = ()

    @property
    def datasets(self) -> list[dict]:
        return report.dataset_rows(self.rows)


def evaluate(clips: Sequence[EvalClip], settings: EvalSettings, workers: int = 1,
             on_done: Callable[[EvalClip], None] | None = None) -> EvalResult:
    """Evaluate `clips`, in `workers` spawned processes (1: in this process). A failing clip is recorded,
    never fatal. `on_done(clip)` is called as each finishes (progress bars)."""
    names = output_names(clips)
    done = run_jobs(_evaluate_job, [(clip, settings, name) for clip, name in zip(clips, names, strict=True)],
                    workers, on_done=None if on_done is None else lambda i, result, error: on_done(clips[i]))
    kept = [result for result, error in done if error is None]
    return EvalResult(rows=[row for row, _ in kept],
                      errors=[(clip.id, error) for clip, (_, error) in zip(clips, done, strict=True) if error],
                      videos=tuple((k, video) for k, (_, video) in enumerate(kept) if video is not None))


def _evaluate_job(job: tuple[EvalClip, EvalSettings, str]) -> tuple[dict, Video | None]:
    return _evaluate_clip(*job)


def _render_video(job: tuple[Path, Video, str, str | None]) -> None:
    from holodata.render.video import render_qpos

    path, video, backend, robot_xml = job
    render_qpos(video.robot_qpos, video.fps, path, g1(robot_xml), ghost_qpos=video.ref_qpos, backend=backend)


def render_videos(result: EvalResult, settings: EvalSettings, out: str | os.PathLike, workers: int = 1,
                  on_done: Callable[[int], None] | None = None) -> str | None:
    """Render `result.videos` under `out` and record them in its rows and `clips.*`; call it after
    `write_outputs`. Returns None, or why no video could be rendered here (no working OpenGL backend)."""
    if not result.videos:
        return None
    backend, why = offscreen.choose()
    if backend is None:
        return why
    out = Path(out)
    done = run_jobs(_render_video, [(out / v.path, v, backend, settings.robot_xml) for _, v in result.videos],
                    workers, on_done=None if on_done is None else lambda i, result, error: on_done(i))
    for (k, video), (_, error) in zip(result.videos, done, strict=True):
        if error is not None:
            raise HoloError(None, error)  # an output that cannot be written, such as a full disk: no use going on
        result.rows[k]["video"] = video.path
    report.write_table(report.clip_table(result.rows), out, "clips")
    return None


def write_outputs(result: EvalResult, settings: EvalSettings, out: str | os.PathLike,
                  missing: Sequence[tuple[str, str]] = ()) -> dict:
    """The tables, the plots and summary.json in `out`; `missing` lists (dataset, why) of suite datasets
    without local clips. Returns the summary."""
    out = Path(out)
    # Whatever summary an earlier run left would otherwise vouch for tables this run may fail to finish.
    (out / "summary.json").unlink(missing_ok=True)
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
    summary = json_safe(summary)
    write_text_atomic(out / "summary.json", json.dumps(summary, indent=2, allow_nan=False) + "\n")
    return summary
