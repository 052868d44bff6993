"""Which clips an evaluation runs: from a motion database, a folder of HoloMotion NPZ, or a catalog suite.

A clip is named by a small picklable `EvalClip` (where it lives, never its arrays), so worker processes
load their own clips. Its dataset, the unit of the per-dataset averages, comes from the database's
`source_dataset` metadata, else the NPZ's, else a `catalog.parquet` beside the NPZ files (what `holo run`
writes), else the NPZ's folder name; a suite's clips belong to their catalog source. `window_clips` cuts
clips into consecutive windows (`clip@start_s`, same dataset), each evaluated as a clip of its own from the
reference state of its first frame.
"""

from __future__ import annotations

import collections
import os
from dataclasses import dataclass, replace
from pathlib import Path

from holodata.core.errors import HoloError
from holodata.core.npzio import load_npz, read_json_array
from holodata.core.robot import RobotSpec
from holodata.formats.motion import DEFAULT_FPS, RobotMotion, resample, resample_times
from holodata.pack.motiondb import MANIFEST, SOURCE_KEY, MotionDB

CATALOG_FILE = "catalog.parquet"
# A clip's last window shorter than the others is kept when at least this long (s): shorter, its few
# frames say little, while a whole clip shorter than this is still evaluated as its one window.
MIN_WINDOW_S = 1.0


@dataclass(frozen=True)
class EvalClip:
    """One clip to evaluate. `path` is a database folder (`key` = its motion key) or an NPZ file."""

    name: str
    dataset: str
    path: Path
    key: str | None = None
    # A window of the clip: frames start..start+frames−1 at the control rate (frames None: to the end).
    start: int = 0
    frames: int | None = None

    @property
    def id(self) -> str:
        """Unique within an evaluation: clips of different datasets may share a name."""
        return f"{self.dataset}/{self.name}"


@dataclass(frozen=True)
class ClipSelection:
    """The clips found, and the datasets asked for (by a suite) that have no local clips, with why."""

    clips: tuple[EvalClip, ...]
    missing: tuple[tuple[str, str], ...] = ()


def find_clips(path: str | os.PathLike, dataset: str | None = None) -> list[EvalClip]:
    """Every clip of a database folder, an NPZ folder (recursive) or one NPZ file, in a stable order.

    `dataset` overrides what the files say (a suite source's clips are that source's).
    """
    path = Path(path)
    if (path / MANIFEST).is_file():
        db = MotionDB(path)
        return [EvalClip(c.motion_key, dataset or c.source, path, c.motion_key) for c in db.clips]
    if path.is_file() and path.suffix.lower() == ".npz":
        files = [path]
    elif path.is_dir():
        files = sorted(f for f in path.rglob("*.npz") if f.is_file())
        if not files:
            raise HoloError(path, "no motion database (manifest.json) and no .npz clips in this folder")
    else:
        raise HoloError(path, "not found (expected a motion database folder, an NPZ folder or an NPZ file)")
    catalog = _catalog_datasets(files)
    # Named by the path inside the folder without the suffix: unique, and just the stem for a flat folder.
    base = path if path.is_dir() else path.parent
    return [EvalClip(f.relative_to(base).with_suffix("").as_posix(), dataset or _npz_dataset(f, catalog), f)
            for f in files]


def _npz_dataset(path: Path, catalog: dict[str, str]) -> str:
    try:
        arrays, _ = load_npz(path, keys=("metadata",))
        meta = read_json_array(path, arrays["metadata"]) if "metadata" in arrays else {}
    except HoloError:
        meta = {}  # an unreadable clip is reported when it is evaluated, not here
    return str(meta.get(SOURCE_KEY) or catalog.get(path.stem) or path.parent.name)


def _catalog_datasets(files: list[Path]) -> dict[str, str]:
    """clip_id → source_dataset from each `catalog.parquet` in the NPZ files' folders or their parents."""
    import pyarrow.parquet as pq

    out: dict[str, str] = {}
    for folder in sorted({p for f in files for p in (f.parent, f.parent.parent)}):
        cat = folder / CATALOG_FILE
        if cat.is_file():
            t = pq.read_table(cat, columns=["clip_id", "source_dataset"]).to_pylist()
            out.update({r["clip_id"]: r["source_dataset"] for r in t if r["source_dataset"]})
    return out


def suite_clips(suite: str, motions: str | os.PathLike | None = None,
                catalog_dir: str | os.PathLike | None = None) -> ClipSelection:
    """The clips of a catalog suite (e.g. "evaluation", the report's five datasets).

    Without `motions`, each source's local copy (HOLO_SOURCE_<ID> or catalogs/local.toml) must hold robot
    clips (a database or NPZ, e.g. `holo run`'s output for it). With `motions`, its clips whose dataset is a
    source of the suite (by id or name, any case) are taken. A source without clips is reported missing.
    """
    from holodata.catalog.sources import load_sources

    sources = [s for s in load_sources(catalog_dir).values() if s.suite == suite]
    if not sources:
        raise HoloError(catalog_dir, f"no catalog suite named {suite!r}")
    clips: list[EvalClip] = []
    missing: list[tuple[str, str]] = []
    if motions is not None:
        found = find_clips(motions)
        for s in sources:
            names = {s.id.lower(), s.name.lower()}
            mine = [EvalClip(c.name, s.name, c.path, c.key) for c in found if c.dataset.lower() in names]
            clips.extend(mine)
            if not mine:
                missing.append((s.name, f"no clip of {Path(motions)} has source_dataset {s.id!r}"))
        return ClipSelection(tuple(clips), tuple(missing))
    for s in sources:
        try:
            clips.extend(find_clips(s.require_local(), dataset=s.name))
        except HoloError as e:
            missing.append((s.name, str(e)))
    return ClipSelection(tuple(clips), tuple(missing))


def clip_frames(clip: EvalClip, spec: RobotSpec, fps: float = DEFAULT_FPS) -> int:
    """The whole clip's frame count at `fps` (a database clip's from its manifest, without reading it)."""
    if clip.key is None:
        return _whole_clip(clip, spec, fps).num_frames
    info = _open_db(clip.path, spec).clip_info(clip.key)
    return info.length if abs(info.fps - fps) < 1e-9 else len(resample_times(info.length, info.fps, fps))


def window_clips(clips: list[EvalClip], seconds: float, spec: RobotSpec, fps: float = DEFAULT_FPS,
                 min_seconds: float = MIN_WINDOW_S) -> list[EvalClip]:
    """Each clip cut into consecutive windows of `seconds`, named `clip@start_s` (start in s, e.g.
    `walk1_subject1@10.0`); the last, shorter window is kept when it lasts at least `min_seconds` (a clip
    shorter than that is its own one window). A clip whose length cannot be read stays whole, so that its
    evaluation reports why."""
    size = max(1, int(round(seconds * fps)))
    least = max(1, int(round(min_seconds * fps)))
    out: list[EvalClip] = []
    for clip in clips:
        try:
            total = clip_frames(clip, spec, fps)
        except (HoloError, OSError):
            out.append(clip)
            continue
        starts = [s for s in range(0, total, size) if s == 0 or total - s >= least]
        out.extend(replace(clip, name=f"{clip.name}@{_seconds(s / fps)}", start=s, frames=min(size, total - s))
                   for s in starts)
    return out


def _seconds(t: float) -> str:
    """10.0, 2.5, 0.24: the fewest decimals (at least one) that state a frame time at the control rate."""
    text = f"{t:.3f}".rstrip("0")
    return text + "0" if text.endswith(".") else text


_DBS: dict[tuple[Path, str], MotionDB] = {}


def _open_db(path: Path, spec: RobotSpec) -> MotionDB:
    """One open database per process and robot: its manifest is parsed once, not once per clip."""
    key = (path, str(spec.xml_path))
    if key not in _DBS:
        _DBS[key] = MotionDB(path, spec)
    return _DBS[key]


def _stamp(path: Path) -> tuple[int, int]:
    """Changes when the file (or a database's manifest) is rewritten, so a cached clip is never stale."""
    try:
        st = (path / MANIFEST if path.is_dir() else path).stat()
    except OSError:
        return 0, 0  # the load that follows reports what is wrong with the path
    return st.st_mtime_ns, st.st_size


_WHOLE: collections.OrderedDict[tuple, RobotMotion] = collections.OrderedDict()
_WHOLE_KEEP = 2  # clips kept loaded per process: consecutive windows of one clip share one load and FK


def _whole_clip(clip: EvalClip, spec: RobotSpec, fps: float) -> RobotMotion:
    """The whole clip of `clip` at `fps` with its body states, from this process's small cache."""
    from holodata.formats.holonpz import read_holomotion_npz

    key = (clip.path, clip.key, str(spec.xml_path), fps, _stamp(clip.path))
    if key not in _WHOLE:
        motion = _open_db(clip.path, spec).clip(clip.key) if clip.key is not None \
            else read_holomotion_npz(clip.path, spec)
        _WHOLE[key] = resample(motion, fps).with_bodies(spec)
        while len(_WHOLE) > _WHOLE_KEEP:
            _WHOLE.popitem(last=False)
    _WHOLE.move_to_end(key)
    return _WHOLE[key]


def load_clip(clip: EvalClip, spec: RobotSpec, fps: float = DEFAULT_FPS) -> RobotMotion:
    """The clip (or its window) at the control rate with its body states (FK of the whole clip when the file
    does not store them, so a window's first frame has the velocities it has in the whole clip)."""
    motion = _whole_clip(clip, spec, fps)
    if clip.start == 0 and clip.frames is None:
        return motion
    stop = motion.num_frames if clip.frames is None else clip.start + clip.frames
    if not 0 <= clip.start < stop <= motion.num_frames:
        raise HoloError(clip.path, f"window {clip.start}..{stop} is outside the clip's {motion.num_frames} frames")
    return motion.sliced(clip.start, stop)
