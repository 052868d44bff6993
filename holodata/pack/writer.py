"""`pack`: HoloMotion NPZ clips → a sharded HDF5 motion database (layout in `holodata.pack.motiondb`).

Interrupting a pack never damages the database that was there before, and rerunning finishes the job:

* a shard is written under a temporary name and renamed when complete, and carries a signature (hash of
  its clips' keys, ids, input sha256s and the pack options), so a rerun keeps every finished shard whose
  signature it would write again instead of rewriting it;
* new shards never take a file name that the current manifest still lists, so the old database stays whole
  until the new `manifest.json` replaces it, atomically and last; files no manifest lists are then removed;
* a shard is built in memory and written in one plain write, so a disk that fills is a clean error naming
  it (HDF5 writing to a file cannot recover from a failed write: releasing its handles then crashes);
* shards are independent files, so they are written by `workers` (processes or Ray tasks) in parallel: at
  corpus scale the pack reads and compresses terabytes, which one process would take days over;
* the output is a function of the inputs and options only (sorted clips, no timestamps, deterministic HDF5
  bytes), so a rerun over a complete database writes nothing and an interrupted-then-resumed pack ends with
  the same bytes as an uninterrupted one.

Clips that fail validation (or cannot be read) are not packed; they are returned with the reason, and
remembered in the manifest so that a rerun does not validate them again.
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import hashlib
import json
import os
import re
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from holodata.core import rotations as rot
from holodata.core.errors import HoloError, write_error
from holodata.core.files import atomic_write, make_dir, sha256_file, write_text_atomic
from holodata.core.npzio import load_npz, read_json_array
from holodata.core.robot import RobotSpec, g1
from holodata.core.workers import Executor, run_jobs
from holodata.formats.holonpz import read_holomotion_npz
from holodata.formats.motion import ANG_VEL_KEY, DEFAULT_ANG_VEL, checked_ang_vel
from holodata.pack.integrity import SIDECAR, corruption_error, shard_problems
from holodata.pack.motiondb import (
    BODY_ARRAYS,
    CHUNK_FRAMES,
    MANIFEST,
    MANIFEST_METADATA_KEYS,
    MANIFEST_VERSION,
    ROOT_ARRAYS,
    SHARD_DIR,
    SHARD_NAME,
    SOURCE_KEY,
    open_shard,
    read_manifest,
)

COMPRESSIONS = ("lzf", "gzip", "none")
DEFAULT_SHARD_BYTES = 1 << 30
# Bump when the bytes written for the same inputs and options change, so old shards are not reused.
PACK_FORMAT = "holo-pack/2"
_SHARD_RE = re.compile(r"^holomotion_(\d+)\.h5$")
_SIZE_RE = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*([kmgt]?)(?:i?b)?\s*$", re.IGNORECASE)
LOCK_FILE = ".pack.lock"

Progress = Callable[[str, int, int], None]  # (stage, done, total)


@dataclass(frozen=True)
class PackedClip:
    """A clip in the database: its input and where its frames are (`start` within `shard_file`)."""

    motion_key: str
    motion_key_id: int
    npz_sha256: str
    shard_file: str  # relative to the database folder
    clip_idx: int
    start: int
    length: int
    fps: float


@dataclass(frozen=True)
class Rejected:
    """An input that was not packed, and why (one line)."""

    file: str
    reason: str


@dataclass(frozen=True)
class PackResult:
    db_dir: Path
    clips: tuple[PackedClip, ...]  # every clip of the database after this run
    rejected: tuple[Rejected, ...]  # this run's inputs that are not in it
    shards: tuple[dict, ...]  # the manifest's shard entries: file, num_clips, num_frames, size_bytes, sha256
    written: tuple[str, ...]  # shard files this run wrote (the rest were kept)
    up_to_date: bool  # nothing needed doing

    @property
    def num_frames(self) -> int:
        return sum(c.length for c in self.clips)

    @property
    def duration_s(self) -> float:
        return sum(c.length / c.fps for c in self.clips)


@dataclass(frozen=True)
class KnownInput:
    """What a caller already knows of an input it has read through `read_holomotion_npz` (holo run's validate
    stage has): its sha256 and frame count, so that pack neither hashes it nor reads it for a schema check."""

    sha256: str
    frames: int


@dataclass(frozen=True)
class _Input:
    path: Path
    motion_key: str
    sha256: str


@dataclass(frozen=True)
class _Entry:
    """A clip planned into a shard."""

    motion_key_id: int
    motion_key: str
    sha256: str
    length: int
    path: Path


def parse_size(size: int | str) -> int:
    """Bytes from an int or a string such as '1GB', '512MiB', '64k' (powers of 1024)."""
    if isinstance(size, int):
        n = size
    else:
        m = _SIZE_RE.match(str(size))
        if not m:
            raise HoloError(None, f"cannot read size {size!r} (use e.g. 1GB, 256MB, 64KB)")
        n = int(float(m.group(1)) * 1024 ** "_kmgt".index(m.group(2).lower() or "_"))
    if n <= 0:
        raise HoloError(None, f"shard size must be positive, got {size!r}")
    return n


def array_names(with_bodies: bool) -> tuple[str, ...]:
    return ROOT_ARRAYS + (BODY_ARRAYS if with_bodies else ())


def pack(npz_paths: Sequence[str | os.PathLike], out_dir: str | os.PathLike,
         shard_size: int | str = DEFAULT_SHARD_BYTES, compression: str = "lzf", with_bodies: bool = False,
         append: bool = False, validate: bool = True, source: str | None = None,
         spec: RobotSpec | None = None, progress: Progress | None = None,
         ang_vel: str = DEFAULT_ANG_VEL, known: Mapping[str | os.PathLike, KnownInput] | None = None,
         workers: int | Executor = 1) -> PackResult:
    """Pack HoloMotion NPZ clips into the database folder `out_dir` (created if needed).

    Without `append` the database ends up holding exactly the accepted inputs; with it, the inputs not yet
    in the database are added in new shards and existing shards are left untouched. `validate` runs
    `holo validate`'s checks first (a pipeline that already validated passes False; the schema is checked
    either way). `source` sets each clip's `source_dataset` metadata. `progress(stage, done, total)` is
    called as clips are checked ("check") and written ("write"). Shard size counts the uncompressed bytes
    of the stored arrays, as HoloMotion's packer does. With bodies, the stored angular velocities follow
    convention `ang_vel` (a clip whose metadata names another, or none, gets them derived again from its
    body quaternions). `known` (without `validate`): inputs the caller has read and hashed already, taken
    as it says (a whole read and a hash of each clip less on the process that packs). `workers`: a count of
    processes, or an executor (`holodata.core.workers`), that write the shards in parallel.
    """
    if compression not in COMPRESSIONS:
        raise HoloError(None, f"compression must be one of {', '.join(COMPRESSIONS)}, got {compression!r}")
    checked_ang_vel(ang_vel)
    shard_bytes = parse_size(shard_size)
    db = Path(out_dir)
    if db.exists() and not db.is_dir():
        raise HoloError(db, "output exists and is not a folder")
    if not npz_paths:
        raise HoloError(None, "no input clips given")
    make_dir(db)
    with _lock(db):
        return _pack_locked([Path(p) for p in npz_paths], db, shard_bytes, compression, with_bodies, append,
                            validate, source, spec, progress or (lambda *a: None), ang_vel,
                            {Path(p): k for p, k in (known or {}).items()}, workers)


def _pack_locked(paths: list[Path], db: Path, shard_bytes: int, compression: str, with_bodies: bool,
                 append: bool, validate: bool, source: str | None, spec: RobotSpec | None,
                 progress: Progress, ang_vel: str, given: dict[Path, KnownInput],
                 workers: int | Executor) -> PackResult:
    params = {"format": PACK_FORMAT, "compression": compression, "chunks_t": CHUNK_FRAMES,
              "with_bodies": with_bodies}
    if with_bodies:
        params[ANG_VEL_KEY] = ang_vel
    old = read_manifest(db) if (db / MANIFEST).is_file() else None
    old_holo = (old or {}).get("holo")
    # Shards whose bytes differ from the manifest's record: an append must not build on them, a rebuild
    # writes them again instead of keeping them.
    damaged = shard_problems(db, old) if old is not None else []
    if append and old is not None:
        _check_appendable(db, old_holo, params, damaged)
    if not append:
        old_holo = old_holo if old_holo and old_holo["params"] == params else None

    rejected: dict[str, Rejected] = {}
    inputs = _hash_inputs(paths, rejected, progress, given)
    # motion key → (npz sha256, source) of every input the manifest accounts for, packed or rejected
    known = {k: (s, src) for k, s, src in (old_holo or {}).get("inputs", [])}
    old_clips = old["clips"] if old_holo else {}
    old_rejects = {r["motion_key"]: r for r in (old_holo or {}).get("rejected", [])}

    kept: dict[str, dict] = {}  # append: clips that stay where they are
    if append and old is not None:
        kept = dict(old["clips"])
        for key, inp in list(inputs.items()):
            if key in kept and kept[key].get("npz_sha256") != inp.sha256:
                rejected[str(inp.path)] = Rejected(
                    str(inp.path), f"clip {key!r} is already in the database with different content "
                    "(pack without --append to replace it)")
                del inputs[key]
    record = dict(known) if append else {}
    record.update({k: (i.sha256, source) for k, i in inputs.items() if k not in kept})
    record_rejects = {k: r for k, r in old_rejects.items() if append or k in inputs}
    # Clips packed without validation are not trusted by a validating rebuild (an append leaves them be).
    trusted = not validate or append or bool((old_holo or {}).get("validated"))
    if old is not None and old_holo and record == known and trusted and not damaged and _shards_present(db, old):
        for key, inp in inputs.items():
            if key in old_rejects:
                rejected[str(inp.path)] = Rejected(str(inp.path), old_rejects[key]["reason"])
        _remove_unlisted(db, old)
        return _result(db, old, rejected, written=(), up_to_date=True)

    # Only now: loading the robot model (a second or so) is not what a database already up to date should cost.
    spec = spec or g1()
    lengths = _checked_lengths(inputs, old_clips, old_rejects, trusted, validate, spec, rejected, record_rejects,
                               progress, {} if validate else given)

    new_keys = sorted(k for k in lengths if k not in kept)
    if not new_keys and not kept:
        return PackResult(db, (), tuple(rejected.values()), (), (), up_to_date=False)
    first_id = 1 + max((int(c.get("motion_key_id", -1)) for c in kept.values()), default=-1)
    entries = [_Entry(first_id + i, k, inputs[k].sha256, lengths[k], inputs[k].path)
               for i, k in enumerate(new_keys)]
    bytes_per_frame = 4 * sum(int(np.prod(_tail(a, spec))) for a in array_names(with_bodies))
    groups = _group(entries, shard_bytes, bytes_per_frame)

    shard_dir = db / SHARD_DIR
    make_dir(shard_dir)
    # A group whose shard is already on disk (same signature: same clips, bytes and options) keeps it.
    existing = _existing_signatures(shard_dir, skip={p.name for p, _ in damaged})
    signatures = [_signature(params, source, g) for g in groups]
    names = _shard_names([existing.get(sig) for sig in signatures], old)
    written, new_shards = _write_shards(shard_dir, groups, signatures, names, existing, old, params, spec, source,
                                        progress, workers)

    validated = validate and (not kept or bool((old_holo or {}).get("validated")))
    manifest = _manifest(old if append else None, new_shards, params, shard_bytes, spec, record,
                         record_rejects, {k: inputs[k] for k in new_keys}, validated)
    _write_manifest(db, manifest)
    _remove_unlisted(db, manifest)
    return _result(db, manifest, rejected, written=tuple(written), up_to_date=False)


def _check_appendable(db: Path, old_holo: dict | None, params: dict, damaged: list[tuple[Path, str]]) -> None:
    """Refuse to append to a database holo did not write, wrote in another format or with other options, or
    whose shards are damaged."""
    if not old_holo:
        raise HoloError(db, "was not written by holo pack, so --append cannot extend it; "
                        "pack its clips again without --append")
    if old_holo["params"].get("format") != PACK_FORMAT:
        raise HoloError(db, f"was packed in format {old_holo['params'].get('format')}, this holo writes "
                        f"{PACK_FORMAT}; pack its clips again without --append")
    if old_holo["params"] != params:
        raise HoloError(db, f"was packed with {_options_text(old_holo['params'])}; "
                        f"--append needs the same options")
    if damaged:
        raise corruption_error(damaged, "--append does not build on a damaged database: restore the shard, "
                                        "or pack all its clips again without --append")


def _checked_lengths(inputs: dict[str, _Input], old_clips: dict, old_rejects: dict, trusted: bool, validate: bool,
                     spec: RobotSpec, rejected: dict[str, Rejected], record_rejects: dict,
                     progress: Progress, given: dict[Path, KnownInput]) -> dict[str, int]:
    """Frames per accepted clip. A clip packed (`trusted`) or rejected before with the same bytes keeps that
    verdict, one in `given` is taken as its caller says; the others are checked now, and their rejections are
    added to `rejected` and `record_rejects`."""
    lengths: dict[str, int] = {}
    todo = []
    for key, inp in inputs.items():
        if key in old_clips and old_clips[key].get("npz_sha256") == inp.sha256 and trusted:
            lengths[key] = int(old_clips[key]["length"])
        elif inp.path in given:
            lengths[key] = given[inp.path].frames
        elif key in old_rejects and old_rejects[key]["sha256"] == inp.sha256 \
                and old_rejects[key].get("validated") == validate:
            rejected[str(inp.path)] = Rejected(str(inp.path), old_rejects[key]["reason"])
        else:
            todo.append(inp)
    validator = None
    if validate and todo:
        from holodata.validate import Validator

        validator = Validator(spec)
    for n, inp in enumerate(todo):
        reason = _check(inp.path, validator, spec)
        if reason is None:
            lengths[inp.motion_key] = _num_frames(inp.path)
            record_rejects.pop(inp.motion_key, None)
        else:
            rejected[str(inp.path)] = Rejected(str(inp.path), reason)
            record_rejects[inp.motion_key] = {"motion_key": inp.motion_key, "file": str(inp.path),
                                              "sha256": inp.sha256, "reason": reason, "validated": validate}
        progress("check", n + 1, len(todo))
    return lengths


def _shard_names(names: list[str | None], old: dict | None) -> list[str]:
    """`names` with each None (a group with no shard on disk yet) given the lowest free shard number: never
    one the old manifest lists or another group keeps."""
    taken = {Path(s["file"]).name for s in (old or {}).get("hdf5_shards", [])} | {n for n in names if n}
    out = list(names)
    number = 0
    for i, name in enumerate(out):
        if name is None:
            while SHARD_NAME.format(number) in taken:
                number += 1
            out[i] = SHARD_NAME.format(number)
            taken.add(out[i])
    return out


@dataclass(frozen=True)
class _Shard:
    """A shard file as the manifest records it; `metadata`: what the manifest carries of its clips' metadata
    (`MANIFEST_METADATA_KEYS`), in clip order."""

    size: int
    sha256: str
    metadata: tuple[dict, ...]


_Written = tuple[dict, list[_Entry], tuple[dict, ...]]  # a shard's manifest entry, its clips, their metadata


def _write_shards(shard_dir: Path, groups: list[list[_Entry]], signatures: list[str], names: list[str],
                  existing: dict[str, str], old: dict | None, params: dict, spec: RobotSpec, source: str | None,
                  progress: Progress, workers: int | Executor) -> tuple[list[str], list[_Written]]:
    """Write each group's shard unless it is on disk already, the writes spread over `workers`; (shard files
    written, (manifest entry, group, clips' manifest metadata) per group)."""
    old_sha = {Path(s["file"]).name: s for s in (old or {}).get("hdf5_shards", []) if "sha256" in s}
    todo = [i for i, (sig, name) in enumerate(zip(signatures, names, strict=True)) if existing.get(sig) != name]
    total, done = sum(len(groups[i]) for i in todo), 0

    def written_one(n: int, shard: _Shard | None, error: str | None) -> None:
        nonlocal done
        done += len(groups[todo[n]])
        progress("write", done, total)

    write = functools.partial(_write_shard, params=params, spec=spec, source=source)
    results = run_jobs(write, [(shard_dir / names[i], groups[i], signatures[i]) for i in todo], workers,
                       on_done=written_one)
    shards: dict[int, _Shard] = {}
    for i, (shard, error) in zip(todo, results, strict=True):
        if error is not None:
            raise HoloError(None, error)  # already "path: problem"
        shards[i] = shard
    new_shards = []
    for i, (group, sig, name) in enumerate(zip(groups, signatures, names, strict=True)):
        shard = shards.get(i) or _kept_shard(shard_dir / name, sig, old_sha.get(name))
        new_shards.append(({"file": f"{SHARD_DIR}/{name}", "num_clips": len(group),
                            "num_frames": sum(e.length for e in group), "size_bytes": shard.size,
                            "sha256": shard.sha256, "holo_signature": sig}, group, shard.metadata))
    return [f"{SHARD_DIR}/{names[i]}" for i in todo], new_shards


def _kept_shard(path: Path, signature: str, recorded: dict | None) -> _Shard:
    """A shard on disk that this pack would write again byte for byte: its metadata read from it, its sha256
    the manifest's record where size and signature match, else hashed."""
    size = path.stat().st_size
    same = recorded is not None and recorded.get("size_bytes") == size and recorded.get("holo_signature") == signature
    with open_shard(path) as h:
        metadata = tuple(_manifest_metadata(json.loads(m)) for m in h["clips/metadata_json"][()])
    return _Shard(size, recorded["sha256"] if same else sha256_file(path), metadata)


def _write_manifest(db: Path, manifest: dict) -> None:
    """The manifest, written (atomically) only when its text changes."""
    text = json.dumps(manifest, indent=2, ensure_ascii=False) + "\n"
    path = db / MANIFEST
    if not (path.is_file() and path.read_text(encoding="utf-8") == text):
        write_text_atomic(path, text)
        _readable(path)


def _hash_inputs(paths: list[Path], rejected: dict[str, Rejected], progress: Progress,
                 given: dict[Path, KnownInput]) -> dict[str, _Input]:
    """Inputs by motion key (the file stem, as in HoloMotion); unreadable files and key clashes rejected."""
    inputs: dict[str, _Input] = {}
    for n, p in enumerate(paths):
        if not p.is_file():
            rejected[str(p)] = Rejected(str(p), "file not found")
        elif p.stem in inputs:
            rejected[str(p)] = Rejected(str(p), f"motion key {p.stem!r} is also the name of "
                                        f"{inputs[p.stem].path}; clip names must be unique")
        else:
            inputs[p.stem] = _Input(p, p.stem, given[p].sha256 if p in given else sha256_file(p))
        progress("hash", n + 1, len(paths))
    return inputs


def _check(path: Path, validator, spec: RobotSpec) -> str | None:
    """None when the clip may be packed, else the reason (one line)."""
    if validator is not None:
        report = validator.validate_file(path)
        return None if report.ok else "; ".join(report.errors)
    try:
        read_holomotion_npz(path, spec)
    except HoloError as e:
        return e.problem
    return None


def _manifest_metadata(meta: dict) -> dict:
    """What the manifest carries of a clip's stored metadata (the rest is in its shard)."""
    return {k: meta[k] for k in MANIFEST_METADATA_KEYS if k in meta}


def _stored_metadata(meta: dict, source: str | None, params: dict) -> dict:
    """`meta` with `source_dataset` set if given, naming the convention of the stored angular velocities
    (none without bodies)."""
    meta = dict(meta)
    if source is not None:
        meta[SOURCE_KEY] = source
    meta.pop(ANG_VEL_KEY, None)
    if ANG_VEL_KEY in params:
        meta[ANG_VEL_KEY] = params[ANG_VEL_KEY]
    return meta


def _num_frames(path: Path) -> int:
    with np.load(path, allow_pickle=False) as z:
        return int(z["ref_dof_pos"].shape[0])


def _tail(name: str, spec: RobotSpec) -> tuple[int, ...]:
    """Per-frame shape of a stored array."""
    J, B = spec.num_dofs, spec.num_bodies
    return {"ref_dof_pos": (J,), "ref_root_pos": (3,), "ref_root_rot": (4,), "ref_dof_vel": (J,),
            "ref_global_translation": (B, 3), "ref_global_rotation_quat": (B, 4),
            "ref_global_velocity": (B, 3), "ref_global_angular_velocity": (B, 3)}[name]


def _group(entries: list[_Entry], shard_bytes: int, bytes_per_frame: int) -> list[list[_Entry]]:
    """Consecutive clips into shards of at most `shard_bytes` (a longer clip gets a shard of its own)."""
    groups: list[list[_Entry]] = []
    size = 0
    for e in entries:
        b = e.length * bytes_per_frame
        if not groups or size + b > shard_bytes:
            groups.append([])
            size = 0
        groups[-1].append(e)
        size += b
    return groups


def _signature(params: dict, source: str | None, group: list[_Entry]) -> str:
    doc = {"params": params, "source": source,
           "clips": [[e.motion_key_id, e.motion_key, e.sha256, e.length] for e in group]}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def _existing_signatures(shard_dir: Path, skip: set[str]) -> dict[str, str]:
    """signature → file name of every complete shard in the folder but those in `skip` (unreadable ones are
    ignored)."""
    out = {}
    for f in sorted(shard_dir.iterdir()):
        if not _SHARD_RE.match(f.name) or f.name in skip:
            continue
        try:
            with open_shard(f) as h:
                sig = h.attrs.get("holo_signature")
        except HoloError:
            continue
        if isinstance(sig, str):
            out.setdefault(sig, f.name)
    return out


def _write_shard(job: tuple[Path, list[_Entry], str], params: dict, spec: RobotSpec, source: str | None) -> _Shard:
    """Write one shard (`job`: its path, clips and signature), wherever a worker runs it."""
    path, group, signature = job
    names = array_names(params["with_bodies"])
    comp = params["compression"]
    total = sum(e.length for e in group)
    with atomic_write(path) as tmp:
        # Built in memory, then written in one go: HDF5 cannot recover from a write that fails part-way (on a
        # full disk its handles crash the process when released), while a plain write fails cleanly.
        with h5py.File(tmp, "w", driver="core", backing_store=False) as f:
            f.attrs["holo_signature"] = signature
            f.attrs["holo_format"] = PACK_FORMAT
            ds = {}
            for name in names:
                tail = _tail(name, spec)
                ds[name] = f.create_dataset(
                    name, shape=(total, *tail), maxshape=(None, *tail), chunks=(CHUNK_FRAMES, *tail),
                    dtype=np.float32, compression=None if comp == "none" else comp, shuffle=comp != "none")
            starts, metas, cursor = [], [], 0
            for e in group:
                z = load_npz(e.path)
                if z["ref_dof_pos"].shape[0] != e.length:
                    raise HoloError(e.path, "changed while being packed")
                arrays = {name: z[name] for name in names if name in z}
                # HoloMotion's v2 packer takes the root from body 0 (the pelvis) of the body arrays.
                arrays["ref_root_pos"] = z["ref_global_translation"][:, 0]
                arrays["ref_root_rot"] = z["ref_global_rotation_quat"][:, 0]
                meta = read_json_array(e.path, z["metadata"])
                if ANG_VEL_KEY in params and meta.get(ANG_VEL_KEY) != params[ANG_VEL_KEY]:
                    # Stored in another convention, or one the file does not name: derive them again.
                    quat = rot.xyzw_to_wxyz(z["ref_global_rotation_quat"].astype(np.float64))
                    omega = rot.angular_velocity_world(quat, 1.0 / float(meta["motion_fps"]), params[ANG_VEL_KEY])
                    arrays["ref_global_angular_velocity"] = omega.astype(np.float32)
                for name in names:
                    ds[name][cursor:cursor + e.length] = arrays[name]
                metas.append(json.dumps(_stored_metadata(meta, source, params), sort_keys=True,
                                        ensure_ascii=False))
                starts.append(cursor)
                cursor += e.length
            g = f.create_group("clips")
            g.create_dataset("start", data=np.asarray(starts, dtype=np.int64))
            g.create_dataset("length", data=np.asarray([e.length for e in group], dtype=np.int64))
            ids = np.asarray([e.motion_key_id for e in group], dtype=np.int64)
            g.create_dataset("motion_key_id", data=ids)
            g.create_dataset("metadata_json", data=np.asarray(metas, dtype=h5py.string_dtype("utf-8")))
            f.flush()
            image = f.id.get_file_image()
        tmp.write_bytes(image)
        _readable(tmp)
    kept = tuple(_manifest_metadata(json.loads(m)) for m in metas)
    return _Shard(len(image), hashlib.sha256(image).hexdigest(), kept)


def _manifest(base: dict | None, new_shards: list[_Written], params: dict, shard_bytes: int, spec: RobotSpec,
              record: dict, rejects: dict, new_inputs: dict[str, _Input], validated: bool) -> dict:
    """HoloMotion's manifest fields (`hdf5_shards`, `clips`, `motion_keys`, ...) plus holo's under "holo"."""
    shards = list(base["hdf5_shards"]) if base else []
    clips = dict(base["clips"]) if base else {}
    for shard_entry, group, metadata in new_shards:
        index = len(shards)
        shards.append(shard_entry)
        cursor = 0
        for clip_idx, e in enumerate(group):
            clips[e.motion_key] = {
                "motion_key": e.motion_key, "motion_key_id": e.motion_key_id, "shard": index,
                "clip_idx": clip_idx, "start": cursor, "length": e.length,
                "available_arrays": list(array_names(params["with_bodies"])),
                "metadata": metadata[clip_idx],
                "npz_sha256": new_inputs[e.motion_key].sha256,
            }
            cursor += e.length
    names = list(array_names(params["with_bodies"]))
    # One source for the whole database: say so where HoloMotion's loader looks for its dataset id.
    sources = {c["metadata"].get(SOURCE_KEY) for c in clips.values()}
    dataset = {"dataset_id": sources.pop()} if len(sources) == 1 and None not in sources else {}
    return {
        "version": MANIFEST_VERSION,
        **dataset,
        "hdf5_shards": shards,
        "clips": clips,
        "motion_keys": sorted(clips, key=lambda k: clips[k]["motion_key_id"]),
        "dof_names": list(spec.joint_names),
        "body_names": list(spec.body_names),
        "extended_body_names": list(spec.body_names),
        "array_names": names,
        "chunks_t": CHUNK_FRAMES,
        "compression": params["compression"],
        "shard_target_mode": "uncompressed_nbytes",
        "shard_target_bytes": shard_bytes,
        "holo": {
            "params": params,
            "validated": validated,  # every clip passed holo validate's checks
            "quat_order": "xyzw",
            "inputs": sorted([k, s, src] for k, (s, src) in record.items()),
            "rejected": [rejects[k] for k in sorted(rejects)],
        },
    }


def _result(db: Path, manifest: dict, rejected: dict[str, Rejected], written: tuple[str, ...],
            up_to_date: bool) -> PackResult:
    shards = manifest["hdf5_shards"]
    clips = tuple(PackedClip(k, int(c["motion_key_id"]), c["npz_sha256"], shards[c["shard"]]["file"],
                             int(c["clip_idx"]), int(c["start"]), int(c["length"]),
                             float(c["metadata"]["motion_fps"]))
                  for k, c in manifest["clips"].items())
    return PackResult(db, clips, tuple(rejected.values()), tuple(shards), written, up_to_date)


def _shards_present(db: Path, manifest: dict) -> bool:
    return all((db / s["file"]).is_file() and (db / s["file"]).stat().st_size == s.get("size_bytes", -1)
               for s in manifest["hdf5_shards"])


def _remove_unlisted(db: Path, manifest: dict) -> None:
    """Delete shards no manifest lists, temporaries of killed runs (only names pack itself writes) and the
    checksum sidecar of a foreign database packed over (holo's manifest records the hashes itself)."""
    for f in db.glob(f".{MANIFEST}.*.tmp"):
        f.unlink()
    (db / SIDECAR).unlink(missing_ok=True)
    shard_dir = db / SHARD_DIR
    if not shard_dir.is_dir():
        return
    listed = {Path(s["file"]).name for s in manifest["hdf5_shards"]}
    for f in shard_dir.iterdir():
        ours = _SHARD_RE.match(f.name) or (f.name.startswith(".holomotion_") and f.name.endswith(".tmp"))
        if ours and f.name not in listed:
            f.unlink()


def _readable(path: Path) -> None:
    """Temporary files are created owner-only; a database is meant to be shared like any other file."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, 0o666 & ~umask)


def _options_text(params: dict) -> str:
    bodies = "stored" if params["with_bodies"] else "not stored"
    if params["with_bodies"]:
        bodies += f" (angular velocity {params[ANG_VEL_KEY]})"
    return f"compression {params['compression']}, bodies {bodies}"


@contextlib.contextmanager
def _lock(db: Path) -> Iterator[None]:
    """One writer per database: a second concurrent pack would delete the first one's temporaries."""
    try:
        f = open(db / LOCK_FILE, "w")
    except OSError as e:
        raise write_error(db, e) from None
    with f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise HoloError(db, "another holo pack is writing this database") from None
        yield
