"""Reading a packed motion database: clips, and random windows for training.

A database is a folder with `manifest.json` and `shards/holomotion_NNN.h5` in HoloMotion's HDF5 layout
(its packer `pack_hdf5_v2`): per shard, frame-major float32 datasets `ref_dof_pos` (N, 29),
`ref_root_pos` (N, 3) world m, `ref_root_rot` (N, 4) **x y z w**, and a `clips/` group (`start`, `length`,
`motion_key_id`, `metadata_json`). holo may also store the per-body states under HoloMotion's NPZ names
(`ref_dof_vel`, `ref_global_translation`, ...). The manifest is authoritative, as in HoloMotion's loader,
so a database built by either tool opens in the other.

Opening a database checks every shard against the sha256 its manifest records (`holodata.pack.integrity`: hashed
once per file state, so a re-open is cheap) and refuses a damaged one. `MotionDB` opens shards read-only with
HoloMotion's flags (`open_shard`) and lazily, keeps a few handles per process (reopened after a fork, so it is
safe in data-loader workers) and bounds HDF5's chunk cache per handle. Everything it returns is w x y z.
"""

from __future__ import annotations

import json
import os
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from holodata.core import rotations as rot
from holodata.core.errors import HoloError
from holodata.core.robot import RobotSpec, g1
from holodata.formats.motion import ANG_VEL_KEY, DEFAULT_ANG_VEL, BodyStates, Kinematics, RobotMotion, checked_ang_vel
from holodata.pack.integrity import MANIFEST, verify_shards

SHARD_DIR = "shards"
SHARD_NAME = "holomotion_{:03d}.h5"
MANIFEST_VERSION = 1  # HoloMotion's manifest version; holo's additions live under "holo"
CHUNK_FRAMES = 1024
# Root-and-joint arrays (what HoloMotion's v2 packer stores) and the optional body states.
ROOT_ARRAYS = ("ref_dof_pos", "ref_root_pos", "ref_root_rot")
BODY_ARRAYS = ("ref_dof_vel", "ref_global_translation", "ref_global_rotation_quat", "ref_global_velocity",
               "ref_global_angular_velocity")
# The clip metadata keys that name a clip's source dataset (e.g. "amass"), used for the source mix, and its
# licence (the catalog's `source_dataset` and `licence` columns).
SOURCE_KEY = "source_dataset"
LICENCE_KEY = "licence"
UNKNOWN_SOURCE = "unknown"
# What the manifest carries of each clip's metadata: HoloMotion's NPZ keys (what its loader reads) and holo's
# source, licence and angular-velocity convention. The whole metadata (provenance, the retarget report: 4 kB a
# clip) is in each shard's `clips/metadata_json`, where `MotionDB.clip` reads it, so that neither the manifest of
# a corpus of millions of clips nor every process that opens it holds every clip's reports.
MANIFEST_METADATA_KEYS = ("motion_key", "raw_motion_key", "motion_fps", "num_frames", "wallclock_len", "num_dofs",
                          "num_bodies", "clip_length", "valid_prefix_len", SOURCE_KEY, LICENCE_KEY, ANG_VEL_KEY)
DEFAULT_CACHE_BYTES = 32 << 20
DEFAULT_MAX_OPEN_SHARDS = 16


@dataclass(frozen=True)
class ClipInfo:
    """One clip of the database: where its frames live and what its metadata says.

    `start`/`length` are frames within shard `shard`'s datasets; `index` is the clip's position in
    `MotionDB.clips` (the manifest's order).
    """

    index: int
    motion_key: str
    shard: int
    clip_idx: int
    start: int
    length: int
    fps: float
    source: str
    metadata: dict

    @property
    def duration_s(self) -> float:
        return self.length / self.fps

    @property
    def licence(self) -> str | None:
        """The clip's licence as its metadata states it (`holo run` and `holo demo` record it), else None."""
        value = self.metadata.get(LICENCE_KEY)
        return None if value is None else str(value)


@dataclass(frozen=True)
class SourceTotals:
    """What a database holds of one source dataset."""

    clips: int
    frames: int
    hours: float


def read_manifest(db_dir: str | os.PathLike) -> dict:
    """The parsed `manifest.json` of a database folder (one-line `HoloError` when absent or broken)."""
    path = Path(db_dir) / MANIFEST
    if not Path(db_dir).is_dir():
        raise HoloError(db_dir, "database folder not found")
    if not path.is_file():
        raise HoloError(db_dir, f"not a motion database (no {MANIFEST})")
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError) as e:
        raise HoloError(path, f"not valid JSON ({e})") from None
    if not isinstance(manifest, dict) or not isinstance(manifest.get("hdf5_shards"), list) \
            or not isinstance(manifest.get("clips"), dict):
        raise HoloError(path, "manifest lacks 'hdf5_shards' (list) or 'clips' (object)")
    return manifest


def open_shard(path: str | os.PathLike, **cache) -> h5py.File:
    """A shard opened read-only the way HoloMotion's loader opens it (`libver="latest", swmr=True`): HDF5
    refuses a second handle on an open file with another SWMR flag, so holo and HoloMotion's reader can share
    one process only with the same flags. `cache`: h5py's rdcc_* options."""
    try:
        return h5py.File(path, "r", libver="latest", swmr=True, **cache)
    except OSError as e:
        raise HoloError(path, f"cannot open shard ({e})") from None


def manifest_source(manifest: dict, db_dir: Path) -> str | None:
    """The dataset a whole manifest belongs to, found as HoloMotion's loader finds it (its weighted bins
    are per manifest): `dataset_id`, else a `train_*` / `eval_*` folder name, else `dataset_name`,
    `dataset` or `source_name`."""
    if manifest.get("dataset_id"):
        return str(manifest["dataset_id"])
    for part in reversed(db_dir.resolve().parts):
        if part.lower().startswith(("train_", "eval_")):
            return part
    for key in ("dataset_name", "dataset", "source_name"):
        if manifest.get(key):
            return str(manifest[key])
    return None


def _clip_infos(path: Path, manifest: dict) -> tuple[ClipInfo, ...]:
    """Clips in manifest order; a clip's source is its `source_dataset` metadata, else the manifest's."""
    default_source = manifest_source(manifest, path.parent) or UNKNOWN_SOURCE
    infos = []
    num_shards = len(manifest["hdf5_shards"])
    for i, (key, c) in enumerate(manifest["clips"].items()):
        meta = c.get("metadata") if isinstance(c.get("metadata"), dict) else {}
        fps = meta.get("motion_fps", c.get("motion_fps"))
        try:
            shard, start, length, fps = int(c["shard"]), int(c["start"]), int(c["length"]), float(fps)
        except (KeyError, TypeError, ValueError):
            raise HoloError(path, f"clip {key!r} lacks a valid shard, start, length or motion_fps") from None
        if not 0 <= shard < num_shards or start < 0 or length <= 0 or not fps > 0:
            raise HoloError(path, f"clip {key!r} has shard {shard}, start {start}, length {length}, "
                            f"fps {fps}")
        source = meta.get(SOURCE_KEY) or default_source
        infos.append(ClipInfo(i, str(key), shard, int(c.get("clip_idx", 0)), start, length, fps, str(source),
                              meta))
    return tuple(infos)


class MotionDB:
    """A packed motion database, opened read-only.

    `cache_bytes` bounds HDF5's raw chunk cache of each open shard; at most `max_open_shards` shards are
    open at once per process (least recently used closed first). Body angular velocities follow convention
    `ang_vel` (default HoloMotion's forward difference): computed so by FK, and read when stored so (the
    clip's metadata says), else derived again from the stored body quaternions. `frame_cache_bytes` > 0 keeps
    up to that many bytes of whole clips (body states included) in memory, so that a trainer drawing many
    windows from a corpus that fits pays FK once per clip instead of once per window.
    """

    def __init__(self, path: str | os.PathLike, spec: RobotSpec | None = None,
                 cache_bytes: int = DEFAULT_CACHE_BYTES, max_open_shards: int = DEFAULT_MAX_OPEN_SHARDS,
                 ang_vel: str = DEFAULT_ANG_VEL, frame_cache_bytes: int = 0):
        self.ang_vel = checked_ang_vel(ang_vel)
        self.path = Path(path)
        self.manifest = read_manifest(self.path)
        self.clips = _clip_infos(self.path / MANIFEST, self.manifest)
        self.shard_files = tuple(self.path / s["file"] for s in self.manifest["hdf5_shards"])
        for f in self.shard_files:
            if not f.is_file():
                raise HoloError(f, "shard listed in the manifest is missing")
        verify_shards(self.path, self.manifest)
        self.array_names = tuple(self.manifest.get("array_names") or ROOT_ARRAYS)
        missing = [a for a in ROOT_ARRAYS if a not in self.array_names]
        if missing:
            raise HoloError(self.path / MANIFEST, f"database lacks {', '.join(missing)}")
        self.has_bodies = all(a in self.array_names for a in BODY_ARRAYS)
        # Clips whose stored angular velocities are in the requested convention.
        self._ang_vel_stored = np.array([self.has_bodies and c.metadata.get(ANG_VEL_KEY) == ang_vel
                                         for c in self.clips], dtype=bool)
        self._spec = spec
        self._kin: Kinematics | None = None
        self._cache_bytes = int(cache_bytes)
        # clip → its whole-clip window arrays (body states included), least recently used first.
        self._frames: OrderedDict[int, dict[str, np.ndarray]] = OrderedDict()
        self._frame_cache_bytes = int(frame_cache_bytes)
        self._max_open = max(1, int(max_open_shards))
        # shard → (open file, its datasets by name); looking a dataset up by name costs more than a read
        self._handles: OrderedDict[int, tuple[h5py.File, dict[str, h5py.Dataset]]] = OrderedDict()
        self._pid = os.getpid()
        self._lengths = np.array([c.length for c in self.clips], dtype=np.int64)
        self._index = {c.motion_key: c.index for c in self.clips}
        # HoloMotion's packer files a clip under "<input folder>_<stem>" and keeps the bare stem in its
        # metadata's motion_key: either name finds it.
        self._aliases: dict[str, list[int]] = {}
        for c in self.clips:
            alias = c.metadata.get("motion_key")
            if isinstance(alias, str) and alias != c.motion_key:
                self._aliases.setdefault(alias, []).append(c.index)

    # --- the catalogue of clips -------------------------------------------------------------------------
    @property
    def num_clips(self) -> int:
        return len(self.clips)

    @property
    def num_frames(self) -> int:
        return int(self._lengths.sum())

    @property
    def clip_lengths(self) -> np.ndarray:
        """(num_clips,) frames per clip, in clip-index order."""
        return self._lengths.copy()

    @property
    def duration_s(self) -> float:
        return float(sum(c.duration_s for c in self.clips))

    @property
    def spec(self) -> RobotSpec:
        if self._spec is None:
            self._spec = g1()
        return self._spec

    def sources(self) -> dict[str, int]:
        """Clips per source dataset (from each clip's `source_dataset` metadata)."""
        return {source: totals.clips for source, totals in self.source_totals().items()}

    def source_totals(self) -> dict[str, SourceTotals]:
        """Clips, frames and hours per source dataset, in the order the sources first appear."""
        out: dict[str, SourceTotals] = {}
        for c in self.clips:
            t = out.get(c.source, SourceTotals(0, 0, 0.0))
            out[c.source] = SourceTotals(t.clips + 1, t.frames + c.length, t.hours + c.duration_s / 3600)
        return out

    def clip_info(self, clip: int | str) -> ClipInfo:
        """A clip by index, manifest key or metadata motion_key. A manifest key always names its own clip; a
        motion_key that several clips share (and that is no manifest key) is refused as ambiguous."""
        if isinstance(clip, str):
            if clip in self._index:
                return self.clips[self._index[clip]]
            found = self._aliases.get(clip, [])
            if len(found) > 1:
                keys = ", ".join(self.clips[i].motion_key for i in found[:3]) + (", ..." if len(found) > 3 else "")
                raise HoloError(self.path, f"{clip!r} is the motion_key of {len(found)} clips ({keys}); "
                                "name one by its manifest key")
            if not found:
                raise HoloError(self.path, f"no clip named {clip!r} (by manifest key or metadata motion_key)")
            return self.clips[found[0]]
        if not 0 <= clip < len(self.clips):
            raise HoloError(self.path, f"clip index {clip} out of range (database has {len(self.clips)})")
        return self.clips[clip]

    def weights_for(self, by_key: Mapping[str, float], default: float = 0.0) -> np.ndarray:
        """Per-clip weights (num_clips,) for `clip_weights` from a motion key → weight mapping (e.g. catalog
        scores by clip id); clips it does not name get `default`."""
        return np.array([float(by_key.get(c.motion_key, default)) for c in self.clips])

    # --- whole clips ------------------------------------------------------------------------------------
    def clip_arrays(self, clip: int | str) -> dict[str, np.ndarray]:
        """The stored float32 arrays of one clip, as on disk (quaternions x y z w)."""
        c = self.clip_info(clip)
        h = self._shard(c.shard)
        return {name: h[name][c.start:c.start + c.length] for name in self.array_names}

    def clip(self, clip: int | str) -> RobotMotion:
        """One clip as a `RobotMotion` (float64, w x y z); `bodies` filled when the database stores them."""
        c = self.clip_info(clip)
        a = self.clip_arrays(c.index)
        f64 = lambda x: np.asarray(x, dtype=np.float64)  # noqa: E731
        bodies = None
        if self.has_bodies:
            bodies = BodyStates(
                body_pos_w=f64(a["ref_global_translation"]),
                body_quat_w=rot.xyzw_to_wxyz(f64(a["ref_global_rotation_quat"])),
                body_lin_vel_w=f64(a["ref_global_velocity"]),
                body_ang_vel_w=f64(a["ref_global_angular_velocity"]),
                dof_vel=f64(a["ref_dof_vel"]),
                ang_vel_convention=self.ang_vel if self._ang_vel_stored[c.index] else None,
            ).with_ang_vel(self.ang_vel, c.fps)
        return RobotMotion(fps=c.fps, root_pos_w=f64(a["ref_root_pos"]),
                           root_quat_w=rot.xyzw_to_wxyz(f64(a["ref_root_rot"])),
                           dof_pos=f64(a["ref_dof_pos"]),
                           metadata=self.clip_metadata(c.index), bodies=bodies)

    def clip_metadata(self, clip: int | str) -> dict:
        """A clip's whole metadata: its shard's `clips/metadata_json` entry over what the manifest carries (a
        database holo packed keeps only `MANIFEST_METADATA_KEYS` there)."""
        c = self.clip_info(clip)
        self._shard(c.shard)
        h = self._handles[c.shard][0]
        try:
            stored = json.loads(h["clips/metadata_json"][c.clip_idx])
        except (KeyError, IndexError, ValueError):  # a shard that does not store it: the manifest's is all there is
            stored = {}
        return {**c.metadata, **(stored if isinstance(stored, dict) else {})}

    # --- windows for training ---------------------------------------------------------------------------
    def window_probabilities(self, length: int, source_weights: Mapping[str, float] | None = None,
                             clip_weights: Sequence[float] | np.ndarray | None = None) -> np.ndarray:
        """P(clip) (num_clips,) for drawing one window of `length` frames.

        Default: uniform over all windows (a clip weighs its number of window starts). `source_weights`
        fixes each source's share of the draws (the report's hybrid mix: a small curated source can be
        drawn as often as a huge video-derived one); sources it leaves out are not drawn. `clip_weights`
        (e.g. quality scores) replace the per-clip weights within each source. Clips shorter than `length`
        are never drawn.
        """
        if length < 1:
            raise HoloError(None, f"window length must be at least 1 frame, got {length}")
        starts = np.maximum(self._lengths - length + 1, 0).astype(np.float64)
        if clip_weights is not None:
            w = np.asarray(clip_weights, dtype=np.float64)
            if w.shape != starts.shape or not np.isfinite(w).all() or (w < 0).any():
                raise HoloError(None, f"clip_weights must be {len(starts)} finite non-negative numbers")
            w = np.where(starts > 0, w, 0.0)
        else:
            w = starts
        if source_weights is not None:
            src = np.array([c.source for c in self.clips])
            mixed = np.zeros_like(w)
            for name, share in source_weights.items():
                if not share >= 0:
                    raise HoloError(None, f"source weight for {name!r} must be non-negative, got {share}")
                sel = src == name
                total = w[sel].sum()
                if share > 0 and total <= 0:
                    raise HoloError(self.path, f"source {name!r} has no clip of at least {length} frames "
                                    f"(sources: {', '.join(sorted(self.sources()))})")
                if share > 0:
                    mixed[sel] = share * w[sel] / total
            w = mixed
        total = w.sum()
        if total <= 0:
            raise HoloError(self.path, f"no clip has {length} frames or more (longest: "
                            f"{int(self._lengths.max(initial=0))})")
        return w / total

    def sample_windows(self, num: int, length: int, rng: np.random.Generator, *, bodies: bool = True,
                       source_weights: Mapping[str, float] | None = None,
                       clip_weights: Sequence[float] | np.ndarray | None = None) -> dict:
        """Draw `num` random windows of `length` frames (see `window_probabilities` for the weighting).

        Returns float32 arrays (N = num, T = length, B bodies): `dof_pos` (N,T,29) rad, `root_pos_w`
        (N,T,3) m, `root_quat_w` (N,T,4) wxyz; with `bodies`, also `dof_vel` (N,T,29) rad/s,
        `body_pos_w` (N,T,B,3), `body_quat_w` (N,T,B,4) wxyz, `body_lin_vel_w`, `body_ang_vel_w`
        (N,T,B,3) world — read when stored, else by FK, and time differences (the database's `ang_vel`
        convention for angular velocities) over the window's neighbourhood in its clip, so they equal the
        full-clip values. Plus `clip_index` (N,), `start` (N,) (first frame within the clip) and `fps`.
        """
        p = self.window_probabilities(length, source_weights, clip_weights)
        clip_index = rng.choice(len(self.clips), size=num, p=p)
        span = self._lengths[clip_index] - length + 1
        start = np.minimum((rng.random(num) * span).astype(np.int64), span - 1)
        return self.windows(clip_index, start, length, bodies=bodies)

    def windows(self, clip_index: np.ndarray, start: np.ndarray, length: int, bodies: bool = True) -> dict:
        """Windows chosen by the caller: clip `clip_index[i]`, frames `start[i]` … `start[i] + length − 1`.

        Same output as `sample_windows`. With `frame_cache_bytes`, windows with bodies are cut from whole
        clips computed once and kept in memory (the same values: body states are per frame, time differences
        use the same neighbours)."""
        clip_index = np.asarray(clip_index, dtype=np.int64)
        start = np.asarray(start, dtype=np.int64)
        if clip_index.shape != start.shape or clip_index.ndim != 1:
            raise HoloError(None, "clip_index and start must be 1-D arrays of the same length")
        if ((start < 0) | (start + length > self._lengths[clip_index])).any():
            raise HoloError(self.path, "a window runs past the end of its clip")
        fps = {self.clips[i].fps for i in np.unique(clip_index)}
        if len(fps) > 1:
            raise HoloError(self.path, f"windows mix frame rates {sorted(fps)}; pack clips at one fps")
        if bodies and self._frame_cache_bytes > 0:
            return self._cached_windows(clip_index, start, length, float(fps.pop()))
        return self._read_windows(clip_index, start, length, bodies, fps)

    def _cached_windows(self, clip_index: np.ndarray, start: np.ndarray, length: int, fps: float) -> dict:
        """`windows` gathered from whole clips in the frame cache."""
        out: dict = {}
        for c in np.unique(clip_index):
            rows = np.flatnonzero(clip_index == c)
            frames = self._clip_frames(int(c))
            cut = start[rows, None] + np.arange(length)[None, :]
            for k, a in frames.items():
                if k not in out:
                    out[k] = np.empty((len(clip_index), length, *a.shape[1:]), a.dtype)
                out[k][rows] = a[cut]
        out.update(clip_index=clip_index, start=start, fps=fps)
        return out

    def _clip_frames(self, clip: int) -> dict[str, np.ndarray]:
        """Clip `clip`'s arrays (T, ...) as `windows` returns them, from the frame cache or computed into it;
        beyond `frame_cache_bytes` the least recently used clips are dropped."""
        if clip in self._frames:
            self._frames.move_to_end(clip)
            return self._frames[clip]
        w = self._read_windows(np.array([clip]), np.array([0]), int(self._lengths[clip]), True,
                               {self.clips[clip].fps})
        frames = {k: v[0] for k, v in w.items() if isinstance(v, np.ndarray) and v.ndim > 1}
        self._frames[clip] = frames
        size = lambda f: sum(a.nbytes for a in f.values())  # noqa: E731
        while len(self._frames) > 1 and sum(size(f) for f in self._frames.values()) > self._frame_cache_bytes:
            self._frames.popitem(last=False)
        return frames

    def _read_windows(self, clip_index: np.ndarray, start: np.ndarray, length: int, bodies: bool,
                      fps: set) -> dict:
        """`windows` read from the shards (body states by FK where the database does not store them)."""
        n = len(clip_index)
        out = {
            "dof_pos": np.empty((n, length, self._dim("ref_dof_pos")[0]), np.float32),
            "root_pos_w": np.empty((n, length, 3), np.float32),
            "root_quat_w": np.empty((n, length, 4), np.float32),
        }
        stored_bodies = bodies and self.has_bodies
        names = {"ref_dof_pos": "dof_pos", "ref_root_pos": "root_pos_w", "ref_root_rot": "root_quat_w"}
        if stored_bodies:
            names.update(ref_dof_vel="dof_vel", ref_global_translation="body_pos_w",
                         ref_global_rotation_quat="body_quat_w", ref_global_velocity="body_lin_vel_w",
                         ref_global_angular_velocity="body_ang_vel_w")
            for src, dst in names.items():
                out.setdefault(dst, np.empty((n, length, *self._dim(src)), np.float32))
        # Visit windows in storage order, so consecutive reads hit the same cached chunks.
        order = np.lexsort((start, clip_index))
        for i in order:
            c = self.clips[clip_index[i]]
            h = self._shard(c.shard)
            a = c.start + int(start[i])
            for src, dst in names.items():
                out[dst][i] = h[src][a:a + length]
        out["root_quat_w"] = np.ascontiguousarray(out["root_quat_w"][..., [3, 0, 1, 2]])
        if stored_bodies:
            out["body_quat_w"] = np.ascontiguousarray(out["body_quat_w"][..., [3, 0, 1, 2]])
            for i in np.flatnonzero(~self._ang_vel_stored[clip_index]):
                out["body_ang_vel_w"][i] = self._derived_ang_vel(int(clip_index[i]), int(start[i]), length)
        elif bodies:
            out.update(self._fk_windows(clip_index, start, length))
        out["clip_index"] = clip_index
        out["start"] = start
        out["fps"] = float(fps.pop()) if fps else 0.0
        return out

    def _fk_windows(self, clip_index: np.ndarray, start: np.ndarray, length: int) -> dict:
        """Body states of windows by FK, over each window's neighbourhood (`_span`)."""
        if self._kin is None:
            self._kin = Kinematics(self.spec)
        n, B = len(clip_index), self.spec.num_bodies
        out = {"dof_vel": np.empty((n, length, self._dim("ref_dof_pos")[0]), np.float32),
               "body_pos_w": np.empty((n, length, B, 3), np.float32),
               "body_quat_w": np.empty((n, length, B, 4), np.float32),
               "body_lin_vel_w": np.empty((n, length, B, 3), np.float32),
               "body_ang_vel_w": np.empty((n, length, B, 3), np.float32)}
        for i in range(n):
            c = self.clips[clip_index[i]]
            a, b, cut = self._span(c, int(start[i]), length)
            h = self._shard(c.shard)
            qpos = np.concatenate([h["ref_root_pos"][a:b], h["ref_root_rot"][a:b][:, [3, 0, 1, 2]],
                                   h["ref_dof_pos"][a:b]], axis=1).astype(np.float64)
            qpos[:, 3:7] = rot.quat_normalize(qpos[:, 3:7])
            pos, quat = self._kin.body_poses(qpos)
            dt = 1.0 / c.fps
            out["dof_vel"][i] = rot.central_diff(qpos[:, 7:], dt)[cut]
            out["body_pos_w"][i] = pos[cut]
            out["body_quat_w"][i] = quat[cut]
            out["body_lin_vel_w"][i] = rot.central_diff(pos, dt)[cut]
            out["body_ang_vel_w"][i] = rot.angular_velocity_world(quat, dt, self.ang_vel)[cut]
        return out

    def _derived_ang_vel(self, clip: int, start: int, length: int) -> np.ndarray:
        """A window's angular velocities (T, B, 3) from the stored body quaternions, in `self.ang_vel`."""
        c = self.clips[clip]
        a, b, cut = self._span(c, start, length)
        quat = rot.xyzw_to_wxyz(self._shard(c.shard)["ref_global_rotation_quat"][a:b].astype(np.float64))
        return rot.angular_velocity_world(quat, 1.0 / c.fps, self.ang_vel)[cut]

    @staticmethod
    def _span(c: ClipInfo, start: int, length: int) -> tuple[int, int, slice]:
        """Shard rows a:b of a window and one frame beyond each end where the clip has it (so time differences
        equal those of the whole clip), and the window's rows within them."""
        lo, hi = max(start - 1, 0), min(start + length + 1, c.length)
        return c.start + lo, c.start + hi, slice(start - lo, start - lo + length)

    # --- shard handles ----------------------------------------------------------------------------------
    def _dim(self, name: str) -> tuple[int, ...]:
        return tuple(self._shard(0)[name].shape[1:])

    def _shard(self, shard: int) -> dict[str, h5py.Dataset]:
        if os.getpid() != self._pid:
            # A forked worker inherited the parent's handles: HDF5 state is not fork-safe, so drop them
            # (without closing, which would act on the parent's file state) and open our own.
            self._handles = OrderedDict()
            self._kin = None
            self._pid = os.getpid()
        entry = self._handles.get(shard)
        if entry is not None:
            self._handles.move_to_end(shard)
            return entry[1]
        path = self.shard_files[shard]
        # Slots: a prime well above the number of chunks that fit in the cache (HDF5's advice).
        h = open_shard(path, rdcc_nbytes=self._cache_bytes, rdcc_nslots=10007, rdcc_w0=0.75)
        missing = [a for a in self.array_names if a not in h]
        if missing:
            h.close()
            raise HoloError(path, f"shard lacks datasets {', '.join(missing)}")
        datasets = {name: h[name] for name in self.array_names}
        self._handles[shard] = (h, datasets)
        while len(self._handles) > self._max_open:
            self._handles.popitem(last=False)[1][0].close()
        return datasets

    def __getstate__(self) -> dict:
        # Picklable (spawned data-loader workers get a copy): handles and the FK model are reopened there.
        state = dict(self.__dict__)
        state.update(_handles=OrderedDict(), _kin=None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._pid = os.getpid()

    def close(self) -> None:
        if os.getpid() == self._pid:
            for h, _ in self._handles.values():
                h.close()
        self._handles = OrderedDict()

    def __enter__(self) -> MotionDB:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return (f"MotionDB({str(self.path)!r}: {self.num_clips} clips, {self.duration_s / 3600:.2f} h, "
                f"{len(self.shard_files)} shards, bodies {'stored' if self.has_bodies else 'by FK'})")
