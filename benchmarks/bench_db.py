"""Sampler throughput: random training windows from a packed database vs the same windows from NPZ files.

Builds, in a temporary folder, a database of at least `--hours` of motion from the real Unitree LAFAN1
clips (converted to HoloMotion NPZ at 50 fps and repeated under new names), then times on one CPU core:

* `MotionDB.sample_windows(B, T, bodies=False)`: joint and root arrays of B random windows of T frames;
* the baseline, what a user without a database writes: every clip loaded once and held in memory as arrays,
  each batch of windows (drawn the same way) sliced into (B, T, ·) arrays;
* a second baseline: each window read from its clip's NPZ file (`np.load` per window);
* for reference: the sampler with HDF5's chunk cache off (what a corpus much larger than the cache sees:
  every window decompresses its chunks), the same for an uncompressed database (`--compression none`), and
  the sampler with body states by FK.

The inputs are packed without re-validation (the same clips pass `holo validate` in the tests).

    python benchmarks/bench_db.py [--hours 1] [--window 300] [--batch 256] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from holodata.core.robot import g1
from holodata.formats.holonpz import write_holomotion_npz
from holodata.ingest.convert import convert_file
from holodata.pack.motiondb import MotionDB
from holodata.pack.writer import pack

REPO = Path(__file__).resolve().parents[1]


def build(data: Path, work: Path, hours: float) -> tuple[Path, Path, dict[str, Path]]:
    """NPZ copies of the real clips adding up to ≥ `hours`, and their databases (lzf and uncompressed).

    Returns (lzf db, uncompressed db, motion key → npz)."""
    spec = g1()
    csvs = sorted(data.glob("*.csv"))
    if not csvs:
        raise SystemExit(f"no Unitree CSV clips in {data}")
    base = {f.stem: write_holomotion_npz(work / "base" / f"{f.stem}.npz", convert_file(f, spec=spec), spec)
            for f in csvs}
    frames = {k: int(np.load(p)["ref_dof_pos"].shape[0]) for k, p in base.items()}
    copies = int(np.ceil(hours * 3600 * 50 / sum(frames.values())))
    clips = {}
    (work / "npz").mkdir()
    for r in range(copies):
        for k, p in base.items():
            dst = work / "npz" / f"r{r:03d}_{k}.npz"
            shutil.copyfile(p, dst)
            clips[dst.stem] = dst
    pack(list(clips.values()), work / "db", validate=False, spec=spec)
    pack(list(clips.values()), work / "db_none", validate=False, spec=spec, compression="none")
    return work / "db", work / "db_none", clips


def time_sampler(db: MotionDB, batch: int, window: int, seconds: float, bodies: bool = False) -> float:
    rng = np.random.default_rng(0)
    db.sample_windows(batch, window, rng, bodies=bodies)  # warm-up: open shards, fill the chunk cache
    frames, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        db.sample_windows(batch, window, rng, bodies=bodies)
        frames += batch * window
    return frames / (time.perf_counter() - t0)


def draw(db: MotionDB, p: np.ndarray, batch: int, window: int, rng: np.random.Generator):
    """Random windows as the sampler draws them: clip indices by `p`, uniform starts."""
    clip_index = rng.choice(len(db.clips), size=batch, p=p)
    span = np.array([db.clips[c].length for c in clip_index]) - window + 1
    return clip_index, (rng.random(batch) * span).astype(np.int64)


def load_in_memory(clips: dict[str, Path]) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """What a user without a database writes first: every clip's joints and root, loaded once and held in
    memory (root quaternion turned to w x y z at load)."""
    held = {}
    for key, path in clips.items():
        with np.load(path) as z:
            held[key] = (z["ref_dof_pos"], z["ref_global_translation"][:, 0].copy(),
                         np.ascontiguousarray(z["ref_global_rotation_quat"][:, 0][:, [3, 0, 1, 2]]))
    return held


def time_memory(db: MotionDB, held: dict, batch: int, window: int, seconds: float) -> float:
    """Batches of windows sliced from the in-memory clips into (B, T, ·) arrays, as the sampler returns them."""
    rng, p = np.random.default_rng(0), db.window_probabilities(window)
    keys = [c.motion_key for c in db.clips]
    frames, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        clip_index, start = draw(db, p, batch, window, rng)
        dof = np.empty((batch, window, 29), np.float32)
        root_pos = np.empty((batch, window, 3), np.float32)
        root_quat = np.empty((batch, window, 4), np.float32)
        for i, (c, s) in enumerate(zip(clip_index, start, strict=True)):
            d, rp, rq = held[keys[c]]
            dof[i], root_pos[i], root_quat[i] = d[s:s + window], rp[s:s + window], rq[s:s + window]
        frames += batch * window
    return frames / (time.perf_counter() - t0)


def time_npz(db: MotionDB, clips: dict[str, Path], batch: int, window: int, seconds: float) -> float:
    """The same kind of draw, each window read from its clip's NPZ file (root from body 0)."""
    rng, p = np.random.default_rng(0), db.window_probabilities(window)
    frames, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        clip_index, start = draw(db, p, batch, window, rng)
        for c, s in zip(clip_index, start, strict=True):
            with np.load(clips[db.clips[c].motion_key]) as z:
                sl = slice(int(s), int(s) + window)
                dof = z["ref_dof_pos"][sl]
                root_pos = z["ref_global_translation"][sl, 0]
                root_quat = z["ref_global_rotation_quat"][sl, 0][:, [3, 0, 1, 2]]
            assert dof.shape[0] == root_pos.shape[0] == root_quat.shape[0] == window
        frames += batch * window
    return frames / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "g1_csv")
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--window", type=int, default=300)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--seconds", type=float, default=3.0, help="Time each measurement for about this long.")
    ap.add_argument("--json", action="store_true", help="Print the results as one JSON line (last).")
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})  # one core, as the target is stated

    with tempfile.TemporaryDirectory(prefix="bench_db_") as tmp:
        t = time.perf_counter()
        db_dir, db_none, clips = build(args.data, Path(tmp), args.hours)
        build_s = time.perf_counter() - t
        with MotionDB(db_dir) as db:
            hours = db.duration_s / 3600
            fps = time_sampler(db, args.batch, args.window, args.seconds)
        with MotionDB(db_dir, cache_bytes=0) as db:
            fps_cold = time_sampler(db, args.batch, args.window, args.seconds)
        with MotionDB(db_none, cache_bytes=0) as db:
            fps_none = time_sampler(db, args.batch, args.window, args.seconds)
        with MotionDB(db_dir) as db:
            fps_fk = time_sampler(db, 16, args.window, args.seconds, bodies=True)
            t = time.perf_counter()
            held = load_in_memory(clips)
            load_s = time.perf_counter() - t
            held_mb = sum(a.nbytes for arrays in held.values() for a in arrays) / 1e6
            fps_mem = time_memory(db, held, args.batch, args.window, args.seconds)
            fps_npz = time_npz(db, clips, 16, args.window, args.seconds)
        db_mb = sum(f.stat().st_size for f in (db_dir / "shards").iterdir()) / 1e6
        none_mb = sum(f.stat().st_size for f in (db_none / "shards").iterdir()) / 1e6
        npz_mb = sum(p.stat().st_size for p in clips.values()) / 1e6

    result = {"frames_per_s": round(fps), "memory_frames_per_s": round(fps_mem), "ratio": round(fps / fps_mem, 2),
              "npz_frames_per_s": round(fps_npz), "ratio_npz": round(fps / fps_npz, 1),
              "memory_mb": round(held_mb, 1), "memory_load_s": round(load_s, 1),
              "lzf_no_cache_frames_per_s": round(fps_cold), "none_no_cache_frames_per_s": round(fps_none),
              "fk_bodies_frames_per_s": round(fps_fk),
              "hours": round(hours, 3), "clips": len(clips), "window": args.window, "batch": args.batch,
              "db_mb": round(db_mb, 1), "db_none_mb": round(none_mb, 1), "npz_mb": round(npz_mb, 1),
              "build_s": round(build_s, 1)}
    print(f"database: {result['clips']} clips, {hours:.2f} h, {db_mb:.1f} MB of lzf shards ({none_mb:.1f} MB "
          f"uncompressed, NPZ: {npz_mb:.0f} MB), built in {build_s:.0f} s")
    print(f"sampler, joint + root arrays, {args.batch} x {args.window}-frame windows: {fps:,.0f} frames/s")
    print(f"  chunk cache off (every window decompresses): {fps_cold:,.0f} frames/s; uncompressed database, "
          f"cache off: {fps_none:,.0f} frames/s")
    print(f"  with body states by FK: {fps_fk:,.0f} frames/s")
    print(f"baseline, clips held in memory ({held_mb:.0f} MB, loaded in {load_s:.1f} s): {fps_mem:,.0f} frames/s  "
          f"->  ratio {fps / fps_mem:.2f}x")
    print(f"windows from per-clip NPZ files: {fps_npz:,.0f} frames/s  ->  ratio {fps / fps_npz:.1f}x")
    if args.json:
        print(json.dumps(result))


if __name__ == "__main__":
    main()
