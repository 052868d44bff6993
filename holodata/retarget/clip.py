"""Clips: retarget a `HumanMotion` in memory (`retarget`), a file to a HoloMotion NPZ with resume
(`retarget_file`), or a batch of files over worker processes (`retarget_files`).
"""

from __future__ import annotations

import functools
import json
import os
import time
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from holodata.core import rotations as rot
from holodata.core import stamps
from holodata.core.contacts import ContactChecker
from holodata.core.errors import HoloError
from holodata.core.files import sha256_file
from holodata.core.inputs import output_clashes
from holodata.core.robot import RobotSpec, g1
from holodata.core.workers import Executor, per_process, run_jobs
from holodata.formats.human import HumanMotion, resample
from holodata.formats.motion import DEFAULT_FPS, RobotMotion
from holodata.retarget.config import RetargetConfig, check_config, config_path_for, load_config
from holodata.retarget.report import retarget_report
from holodata.retarget.rest import RobotRest
from holodata.retarget.solver import Retargeter
from holodata.retarget.targets import Targets, build_targets, plant_feet

# No human joint moves faster than this (sprinting feet peak near 10 m/s; ProtoMotions' body-speed filter is 15).
MAX_HUMAN_SPEED_MPS = 15.0


# The modules a retargeted clip depends on besides its input file and its config.
_CODE_MODULES = ("holodata.retarget", "holodata.ingest.importer", "holodata.formats.human", "holodata.formats.smpl",
                 "holodata.formats.bvh")


def code_version() -> str:
    """holo's version plus a hash of the import and retarget modules: any change to the method (or to how raw
    files are imported) invalidates resumed outputs."""
    return stamps.code_version(*_CODE_MODULES)


@dataclass
class RetargetResult:
    """motion: the robot clip (report in `metadata['retarget']`) · targets: what the IK tracked · report ·
    ik_seconds: wall time of the IK loop (kept out of the report, so the same clip gives the same bytes)."""

    motion: RobotMotion
    targets: Targets
    report: dict
    ik_seconds: float


def drop_reference_frames(human: HumanMotion, max_speed_mps: float = MAX_HUMAN_SPEED_MPS,
                          max_frames: int = 3) -> tuple[HumanMotion, int]:
    """Drop leading frames that no body could leave in one frame time (a joint faster than `max_speed_mps`).

    Mocap exports often start with a T-pose reference frame (the CMU BVH conversions do): retargeted as
    motion it becomes a 30 m/s lunge into the first real pose. At most `max_frames` are dropped.
    """
    n = 0
    while n < max_frames and human.num_frames - n > 2:
        step = np.linalg.norm(human.joint_pos_w[n + 1] - human.joint_pos_w[n], axis=-1).max() * human.fps
        if step <= max_speed_mps:
            break
        n += 1
    if n == 0:
        return human, 0
    return replace(human, joint_pos_w=human.joint_pos_w[n:], joint_quat_w=human.joint_quat_w[n:]), n


def retargeter_for(config_path: str, robot_xml: str) -> tuple[Retargeter, ContactChecker]:
    """The Retargeter (and contact checker) of a config file's current content and a robot, built once per
    process: model building costs ~0.1 s per clip."""
    if not Path(config_path).is_file():
        raise HoloError(config_path, "retarget config not found")
    return _build_retargeter(config_path, sha256_file(config_path), robot_xml)


@per_process(maxsize=4)
def _build_retargeter(config_path: str, config_sha256: str, robot_xml: str) -> tuple[Retargeter, ContactChecker]:
    spec = g1(robot_xml)
    config = load_config(config_path)
    if config.sha256 != config_sha256:
        raise HoloError(config_path, "changed while it was being read")
    return Retargeter(config, spec), ContactChecker(spec)


@dataclass(frozen=True)
class TrackedTargets:
    """What the IK of a clip tracks, frame by frame at the robot's rate: `human` the clip as retargeted (its
    leading reference frames dropped, `dropped` of them, and resampled), `scaled` its targets, `planted` them
    with the feet planted (what the solver follows)."""

    human: HumanMotion
    dropped: int
    scaled: Targets
    planted: Targets


def track_targets(human: HumanMotion, config: RetargetConfig, rest: RobotRest, fps: float = DEFAULT_FPS) \
        -> TrackedTargets:
    """The targets `retarget` gives its solver for `human` at `fps` (frame k of the result is frame k of the
    retargeted clip)."""
    human, dropped = drop_reference_frames(human)
    resampled = resample(human, fps)
    if resampled.num_frames < 2:
        raise HoloError(human.metadata.get("source_file"), f"clip is shorter than one frame at {fps:g} fps")
    scaled = build_targets(resampled, config, rest)
    return TrackedTargets(resampled, dropped, scaled, plant_feet(scaled, resampled, config, rest))


def retarget(human: HumanMotion, config: RetargetConfig | str | Path | None = None,
             spec: RobotSpec | None = None, retargeter: Retargeter | None = None,
             checker: ContactChecker | None = None, fps: float = DEFAULT_FPS) -> RetargetResult:
    """Retarget one human clip to the robot at `fps` (the report's control rate by default).

    `config`: a loaded config, a TOML path, or None for the packaged one of the motion's skeleton. Raises
    `HoloError` for clips of fewer than two frames, unknown skeletons without a config, and configs naming
    bodies or joints that do not exist.
    """
    src = human.metadata.get("source_file")
    if human.num_frames < 2:
        raise HoloError(src, f"a clip needs at least 2 frames to retarget, got {human.num_frames}")
    if retargeter is None:
        if isinstance(config, RetargetConfig):
            retargeter = Retargeter(config, spec)
        else:
            path = config if config is not None else config_path_for(human.skeleton)
            spec = spec or g1()
            retargeter, checker = retargeter_for(str(path), str(spec.xml_path))
    cfg = retargeter.config
    check_config(cfg, retargeter.spec, human)
    tracked = track_targets(human, cfg, retargeter.rest, fps)
    scaled, planted, dropped = tracked.scaled, tracked.planted, tracked.dropped
    qpos, stats = retargeter.solve(planted, fps)
    checker = checker or ContactChecker(retargeter.spec)
    report = retarget_report(retargeter, qpos, scaled, planted, fps, checker, stats)
    meta = {
        "source_file": str(src) if src else None,
        "source_sha256": human.metadata.get("source_sha256"),
        "skeleton": human.skeleton,
        "height_m": human.metadata.get("height_m"),
        "retarget_config": Path(cfg.path).name,
        "config_sha256": cfg.sha256,
        "code_version": code_version(),
        "retarget": {**report, "dropped_leading_frames": dropped},
    }
    quat = rot.quat_normalize(qpos[:, 3:7])
    motion = RobotMotion(float(fps), qpos[:, :3].copy(), quat, qpos[:, 7:].copy(), meta)
    return RetargetResult(motion, planted, report, stats.seconds)



def _stored_metadata(path: Path) -> dict | None:
    """The metadata JSON of an existing HoloMotion NPZ (reads that one member only), or None."""
    try:
        with zipfile.ZipFile(path) as zf, zf.open("metadata.npy") as f:
            return json.loads(np.lib.format.read_array(f, allow_pickle=False).item())
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None


def is_up_to_date(out: Path, input_sha256: str, config: RetargetConfig) -> bool:
    """Whether `out` was retargeted from the same input bytes, config bytes and code version."""
    meta = _stored_metadata(out) if out.is_file() else None
    return bool(meta) and (meta.get("input_sha256"), meta.get("config_sha256"), meta.get("code_version")) == (
        input_sha256, config.sha256, code_version())


def retarget_file(src: str | Path, out_dir: str | Path, config: str | Path | None = None,
                  robot_xml: str | None = None, resume: bool = True) -> dict:
    """Import `src` (HumanMotion NPZ, AMASS NPZ or BVH), retarget it and write `out_dir/<stem>.npz`.

    Returns a summary row (file, out, ok, skipped, frames, seconds and frames_per_s of the whole file,
    ik_frames_per_s of the IK loop alone (None when skipped), mean_err_mm, max_err_mm, limit_violations,
    max_penetration_m, self_collision_frames). With `resume`, an output made from the same input, config and
    code version is kept and reported as skipped. Bad input raises `HoloError` and writes
    nothing.
    """
    from holodata.formats.holonpz import write_holomotion_npz
    from holodata.ingest.importer import import_file

    src, out = Path(src), Path(out_dir) / f"{Path(src).stem}.npz"
    start = time.perf_counter()
    if not src.is_file():
        raise HoloError(src, "file not found")
    digest = sha256_file(src)
    human = import_file(src)
    cfg_path = Path(config) if config is not None else config_path_for(human.skeleton)
    spec = g1(robot_xml)
    retargeter, checker = retargeter_for(str(cfg_path), str(spec.xml_path))
    row = {"file": str(src), "out": str(out), "ok": True, "skipped": False}
    if resume and is_up_to_date(out, digest, retargeter.config):
        rep = _stored_metadata(out)["retarget"]
        seconds = time.perf_counter() - start
        return {**row, "skipped": True, **_summary(rep), "seconds": seconds, "frames_per_s": rep["frames"] / seconds,
                "ik_frames_per_s": None}
    result = retarget(human, retargeter=retargeter, checker=checker)
    motion = result.motion.replace(metadata={**result.motion.metadata, "input_sha256": digest})
    write_holomotion_npz(out, motion, spec)
    seconds = time.perf_counter() - start
    frames = result.report["frames"]
    return {**row, **_summary(result.report), "seconds": seconds, "frames_per_s": frames / seconds,
            "ik_frames_per_s": frames / result.ik_seconds if result.ik_seconds > 0 else None}


def retarget_files(files: Sequence[str | os.PathLike], out_dir: str | os.PathLike,
                   config: str | os.PathLike | None = None, robot_xml: str | None = None, resume: bool = True,
                   workers: int | Executor = 1, on_done: Callable[..., None] | None = None) -> list[dict]:
    """`retarget_file` for every input, in `workers` processes: one row per input, in order. An input whose
    output would overwrite another's (or the input itself) is refused before anything is written; it and an
    input that fails get a row with `ok` False and the one-line `error`, and stop nothing else. `on_done` is
    called once per input as its row is known (progress bars)."""
    files = [Path(f) for f in files]
    clashes = output_clashes(files, Path(out_dir))
    rows: list[dict | None] = [None] * len(files)
    for i, f in enumerate(files):
        if f in clashes:
            rows[i] = {"file": str(f), "ok": False, "error": str(clashes[f])}
            if on_done is not None:
                on_done(i, None, rows[i]["error"])
    todo = [i for i, row in enumerate(rows) if row is None]
    one = functools.partial(retarget_file, out_dir=str(out_dir), config=None if config is None else str(config),
                            robot_xml=robot_xml, resume=resume)
    done = run_jobs(one, [str(files[i]) for i in todo], workers,
                    on_done=None if on_done is None else lambda k, row, error: on_done(todo[k], row, error))
    for i, (row, error) in zip(todo, done, strict=True):
        rows[i] = row or {"file": str(files[i]), "ok": False, "error": error}
    return rows


def _summary(report: dict) -> dict:
    keys = ("frames", "mean_err_mm", "max_err_mm", "limit_violations", "max_penetration_m",
            "self_collision_frames")
    return {k: report[k] for k in keys}
