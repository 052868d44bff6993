"""`holo run` over many short generated clips: the local pool and Ray against one process doing it all.

The corpus is `--clips` short procedural AMASS walks (holodata.demo; each a different length and cadence),
so the per-clip cost beyond the stages themselves (processes, model start-up, files, scheduling) dominates.
Each executor runs the whole pipeline (stages, pack, catalog) into a fresh folder, side by side:

- `inprocess`: every clip in this process, one after the other (what a user's own loop does); its wall time
  per clip is the compute a clip needs (`compute_ms_per_clip`).
- `local`: `--workers` spawned processes; `ray`: a local Ray instance of `--workers` CPUs on 127.0.0.1
  (its start-up included, and reported alone as `ray_start_s`).

overhead_ms_per_clip (Ray) and local_overhead_ms_per_clip: the worker-seconds per clip beyond the
in-process compute, (wall × workers − in-process wall) / clips; on a machine shared with other work, the
workers do not get whole cores, which inflates it (the load average is reported). rerun_ms_per_clip: the
same command again with nothing to do (local pool). files_per_clip: files under the run folder outside the
database and the catalog, per clip.

Usage: python benchmarks/bench_pipeline.py [--clips N] [--workers N] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
import warnings
from dataclasses import replace
from pathlib import Path

import pyarrow.parquet as pq

from holodata.demo import write_demo_amass
from holodata.pipeline import PipelineConfig, Source, run_pipeline


def corpus(folder: Path, clips: int) -> Source:
    for i in range(clips):
        write_demo_amass(folder / f"walk{i:05d}.npz", seconds=0.6 + 0.01 * (i % 40), stand_seconds=0.2,
                         cadence_hz=0.8 + 0.005 * (i % 50))
    return Source("walk", (str(folder),), dataset="Procedural", licence="generated (public domain)")


def timed_run(config: PipelineConfig) -> float:
    start = time.perf_counter()
    summary = run_pipeline(config)
    wall = time.perf_counter() - start
    if summary.failed:
        raise SystemExit(f"bench_pipeline: {len(summary.failed)} clips failed, e.g. {summary.failed[0].error}")
    return wall


def ray_start_s(workers: int) -> float:
    import ray

    from holodata.core.raypool import connect

    start = time.perf_counter()
    connect(None, workers)
    ray.get(ray.remote(lambda: None).remote())  # a worker process is up
    seconds = time.perf_counter() - start
    ray.shutdown()
    return seconds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", type=int, default=200)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    warnings.simplefilter("ignore")  # the template-skeleton notice, once per clip
    root = Path(tempfile.mkdtemp(prefix="holo-bench-pipeline-"))
    try:
        base = PipelineConfig(out=root / "inprocess", sources=(corpus(root / "in", args.clips),))
        wall = {"inprocess": timed_run(base)}
        local = replace(base, out=root / "local", workers=args.workers)
        wall["local"] = timed_run(local)
        wall["ray"] = timed_run(replace(base, out=root / "ray", workers=args.workers, executor="ray"))
        rerun = timed_run(local)
        frames = sum(pq.read_table(base.out / "catalog.parquet", columns=["num_frames"])["num_frames"].to_pylist())
        files = sum(1 for p in local.out.rglob("*") if p.is_file() and "db" not in p.relative_to(local.out).parts
                    and p.name != "catalog.parquet")
        n = args.clips

        def overhead(name: str) -> float:
            return 1e3 * (wall[name] * args.workers - wall["inprocess"]) / n

        result = {
            "clips": n,
            "frames": frames,
            "workers": args.workers,
            "inprocess_clips_per_s": n / wall["inprocess"],
            "local_clips_per_s": n / wall["local"],
            "ray_clips_per_s": n / wall["ray"],
            "local_frames_per_s": frames / wall["local"],
            "ray_frames_per_s": frames / wall["ray"],
            "ray_over_local": wall["local"] / wall["ray"],
            "compute_ms_per_clip": 1e3 * wall["inprocess"] / n,
            "overhead_ms_per_clip": overhead("ray"),
            "local_overhead_ms_per_clip": overhead("local"),
            "ray_start_s": ray_start_s(args.workers),
            "rerun_ms_per_clip": 1e3 * rerun / n,
            "files_per_clip": files / n,
            "wall_s": wall,
            "load_average": os.getloadavg()[0],
        }
    finally:
        shutil.rmtree(root, ignore_errors=True)
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:28s} {value}")


if __name__ == "__main__":
    main()
