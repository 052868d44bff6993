"""Checking a database's shards against the sha256 its manifest records, cheaply enough for every open.

A flipped byte changes neither a file's size nor, necessarily, its mtime, so only hashing finds it (about
1 GB/s). Each shard is hashed once per file state: the result is remembered in this process and in a small
cache file outside the database (`$HOLO_CACHE_DIR`, else `$XDG_CACHE_HOME/holo`, else `~/.cache/holo`),
keyed by the recorded sha256 and the file's device, inode, size, mtime and ctime. Every write to a file moves
its ctime, which, unlike the mtime, no user can set back (`os.utime` moves it too), so an edited shard is
always hashed again. Only an edit that also restores the ctime (root changing the clock, or writing to the
block device) goes unseen until `holo catalog verify`, which always rehashes.

A shard whose ctime is less than `RACY_NS` older than its hash is not remembered: file-system clocks tick
coarsely, and a write in the same tick would leave the ctime as it was (git's "racily clean" entries).

A database from HoloMotion's own packer records no hashes. `record_checksums` writes them, without touching the
database's files, to a sidecar `holo_checksums.json` beside its manifest (with the manifest's own sha256, so a
database packed again in place is not taken for the recorded one); shards the manifest gives no sha256 are
then checked against the sidecar.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from holodata.core.errors import HoloError
from holodata.core.files import sha256_file, write_text_atomic

CACHE_ENV = "HOLO_CACHE_DIR"
CACHE_FILE = "verified_shards.json"
CACHE_ENTRIES = 4096  # the oldest entries are dropped beyond this
RACY_NS = 2_000_000_000
SIDECAR = "holo_checksums.json"
SIDECAR_FORMAT = "holo-checksums/1"
MANIFEST = "manifest.json"  # a database's manifest (motiondb imports this module, so it is named here)

# (sha256, st_dev, st_ino, st_size, st_mtime_ns, st_ctime_ns) of every shard this process found intact
_verified: set[tuple] = set()


def cache_path() -> Path:
    root = os.environ.get(CACHE_ENV)
    if not root:
        root = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "holo"
    return Path(root) / CACHE_FILE


def _state(path: Path, sha256: str) -> tuple:
    st = path.stat()
    return (sha256, st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)


def _key(state: tuple) -> str:
    return f"{state[1]}:{state[2]}"


def _read_cache(path: Path) -> dict[str, list]:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return doc if isinstance(doc, dict) else {}


def _remember(states: list[tuple]) -> None:
    """Add intact shard states to the cache file; a cache that cannot be written is only a slower next open."""
    path = cache_path()
    cache = _read_cache(path)  # read again: another process may have added entries meanwhile
    for s in states:
        cache.pop(_key(s), None)
        cache[_key(s)] = list(s)
    while len(cache) > CACHE_ENTRIES:
        cache.pop(next(iter(cache)))
    try:
        write_text_atomic(path, json.dumps(cache))
    except OSError:
        pass


def recorded_shards(db_dir: str | os.PathLike, manifest: dict) -> tuple[dict[str, dict], list[tuple[Path, str]]]:
    """What each shard's bytes should be, file (as the manifest names it) → {"sha256", "size_bytes" (or None),
    "by"}: the manifest's record, else the checksum sidecar's. Also the sidecar's own problems: unreadable, or
    recorded for another manifest.json."""
    db_dir = Path(db_dir)
    out = {s["file"]: {"sha256": s["sha256"], "size_bytes": s.get("size_bytes"), "by": "the manifest"}
           for s in manifest["hdf5_shards"] if isinstance(s.get("sha256"), str)}
    path = db_dir / SIDECAR
    if len(out) == len(manifest["hdf5_shards"]) or not path.is_file():
        return out, []
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        recorded_manifest, shards = doc["manifest_sha256"], doc["shards"]
        if doc.get("format") != SIDECAR_FORMAT or not isinstance(shards, dict):
            raise ValueError
    except (OSError, ValueError, KeyError, TypeError):
        return out, [(path, f"is not a {SIDECAR_FORMAT} checksum file; delete it and record again with "
                            f"holo catalog verify --record {db_dir}")]
    if sha256_file(db_dir / MANIFEST) != recorded_manifest:
        return out, [(db_dir / MANIFEST, f"changed since its checksums were recorded in {SIDECAR}; if the "
                                         f"database was packed again, delete {SIDECAR} and record them again "
                                         f"with holo catalog verify --record {db_dir}")]
    for file, rec in shards.items():
        if file not in out and isinstance(rec, dict) and isinstance(rec.get("sha256"), str):
            out[file] = {"sha256": rec["sha256"], "size_bytes": rec.get("size_bytes"), "by": SIDECAR}
    return out, []


def record_checksums(db_dir: str | os.PathLike, progress=None) -> tuple[Path, int]:
    """Hash every shard whose sha256 the manifest lacks (a HoloMotion-packed database) into the sidecar; the
    database's own files are not touched. Returns (sidecar path, shards hashed)."""
    from holodata.pack.motiondb import read_manifest

    db_dir = Path(db_dir)
    manifest = read_manifest(db_dir)
    path = db_dir / SIDECAR
    if path.exists():
        raise HoloError(path, "already records this database's checksums; holo catalog verify checks against it "
                              "(delete it to record them again)")
    todo = [s["file"] for s in manifest["hdf5_shards"] if not isinstance(s.get("sha256"), str)]
    if not todo:
        raise HoloError(db_dir, "its manifest records every shard's sha256; there is nothing to record")
    shards = {}
    for n, file in enumerate(todo):
        f = db_dir / file
        if not f.is_file():
            raise HoloError(f, "shard listed in the manifest is missing; nothing recorded")
        shards[file] = {"size_bytes": f.stat().st_size, "sha256": sha256_file(f)}
        if progress:
            progress(n + 1, len(todo))
    doc = {"format": SIDECAR_FORMAT, "manifest_sha256": sha256_file(db_dir / MANIFEST), "shards": shards}
    write_text_atomic(path, json.dumps(doc, indent=2, sort_keys=True) + "\n")
    return path, len(shards)


def shard_problems(db_dir: str | os.PathLike, manifest: dict) -> list[tuple[Path, str]]:
    """(file, problem) for each shard missing, or whose size or sha256 differs from what the manifest (or the
    checksum sidecar) records, and for a sidecar that does not fit the manifest. Shards with no recorded
    sha256 anywhere (HoloMotion's own packer) are not checked."""
    db_dir = Path(db_dir)
    cached = None
    recorded, problems = recorded_shards(db_dir, manifest)
    learned: list[tuple] = []
    for s in manifest["hdf5_shards"]:
        rec = recorded.get(s["file"])
        if rec is None:
            continue
        expected = rec["sha256"]
        path = db_dir / s["file"]
        try:
            state = _state(path, expected)
        except OSError:
            problems.append((path, "shard listed in the manifest is missing"))
            continue
        size = rec["size_bytes"]
        if isinstance(size, int) and state[3] != size:
            problems.append((path, f"shard has {state[3]} bytes, {rec['by']} records {size}"))
            continue
        if state in _verified:
            continue
        if cached is None:
            cached = _read_cache(cache_path())
        if cached.get(_key(state)) == list(state):
            _verified.add(state)
            continue
        started = time.time_ns()
        actual = sha256_file(path)
        if actual != expected:
            problems.append((path, f"shard is corrupted: its sha256 is {actual[:12]}…, {rec['by']} records "
                                   f"{expected[:12]}…"))
        elif state[5] < started - RACY_NS and _state(path, expected) == state:
            _verified.add(state)
            learned.append(state)
    if learned:
        _remember(learned)
    return problems


def corruption_error(problems: list[tuple[Path, str]], advice: str) -> HoloError:
    """One line for the first damaged shard (and how many more there are), then what to do."""
    path, problem = problems[0]
    more = f" (and {len(problems) - 1} more damaged shards)" if len(problems) > 1 else ""
    return HoloError(path, f"{problem}{more}; {advice}")


def verify_shards(db_dir: str | os.PathLike, manifest: dict) -> None:
    """Raise a one-line `HoloError` naming the first shard whose bytes differ from the manifest's record."""
    problems = shard_problems(db_dir, manifest)
    if problems:
        raise corruption_error(problems, "the database is damaged: restore the shard, or pack the clips again "
                                         "(holo pack without --append rewrites it)")
