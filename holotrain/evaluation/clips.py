"""Which clips an evaluation runs: from a motion database, a folder of HoloMotion NPZ, or a catalog suite.

A clip is named by a small picklable `EvalClip` (where it lives, never its arrays), so worker processes
load their own clips. Its dataset, the unit of the per-dataset averages, comes from the database's
`source_dataset` metadata, else the NPZ's, else a `catalog.parquet` beside the NPZ files (what `holo run`
writes), else the NPZ's folder name; a suite's clips belong to their catalog source.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from holodata.core.errors import HoloError
from holodata.core.npzio import load_npz, read_json_array
from holodata.core.robot import RobotSpec
from holodata.formats.motion import DEFAULT_FPS, RobotMotion, resample
from holodata.pack.motiondb import MANIFEST, SOURCE_KEY, MotionDB

CATALOG_FILE = "catalog.parquet"


@dataclass(frozen=True)
class EvalClip:
    """One clip to evaluate. `path` is a database folder (`key` = its motion key) or an NPZ file."""

    name: str
    dataset: str
    path: Path
    key: str | None = None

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


_DBS: dict[tuple[Path, str], MotionDB] = {}


def _open_db(path: Path, spec: RobotSpec) -> MotionDB:
    """One open database per process and robot: its manifest is parsed once, not once per clip."""
    key = (path, str(spec.xml_path))
    if key not in _DBS:
        _DBS[key] = MotionDB(path, spec)
    return _DBS[key]


def load_clip(clip: EvalClip, spec: RobotSpec, fps: float = DEFAULT_FPS) -> RobotMotion:
    """The clip at the control rate with its body states (FK when the file does not store them)."""
    from holodata.formats.holonpz import read_holomotion_npz

    if clip.key is not None:
        motion = _open_db(clip.path, spec).clip(clip.key)
    else:
        motion = read_holomotion_npz(clip.path, spec)
    return resample(motion, fps).with_bodies(spec)
