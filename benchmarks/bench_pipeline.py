"""`holo run` over many short generated clips: what it costs beyond the stages' own work, local pool and Ray.

The corpus is `--clips` short procedural AMASS walks (holodata.demo; each a different length and cadence),
so the per-clip cost beyond the stages themselves (processes, model start-up, files, stamps, scheduling, pack
and catalog) shows. Every measured run is a fresh child process (its peak memory is its own):

- `compute`: the four stage functions (import, retarget, validate, score) called directly on every clip, in
  `--workers` processes side by side (each a share of the clips; models built and one clip done first,
  untimed): the compute a clip needs at the stages' own rates, on as many busy cores as a run has
  (`compute_ms_per_clip`, the processes' seconds summed; CPU: `compute_cpu_ms_per_clip`).
- `local`: `holo run`'s pipeline with `--workers` spawned processes; `ray`: on a local Ray instance of
  `--workers` CPUs on 127.0.0.1 (its start-up included in the wall time, and reported alone as
  `ray_start_s`). Then each again with nothing to do (`rerun_ms_per_clip` for the local pool,
  `ray_rerun_ms_per_clip`, Ray's start-up included; `*_rerun_cpu_ms_per_clip`, the CPU they took).

Per clip: overhead_ms_per_clip (Ray) and local_overhead_ms_per_clip = (wall × workers − compute) / clips, the
worker-seconds a clip costs beyond its compute; on a machine shared with other work the workers do not get
whole cores, which inflates it (the load average is reported), so the CPU form is given too:
*_cpu_overhead_ms_per_clip = (CPU seconds of the driver and every process it started − compute CPU) / clips.
assembly_ms_per_clip: the time after the last clip finished (pack and catalog), per clip: the shards are written by
the workers in parallel, the rest (manifest, catalog) by the driver alone. driver_peak_mb: the driver process's peak
resident memory (ru_maxrss), driver_base_mb: its resident memory before the run (imports done). files_per_clip:
files under the run folder outside the database and the catalog, per clip; manifest_bytes_per_clip: the database
manifest's size per clip; shards: the database's shard files (`--shard-size`, 16 MB by default, so that the corpus
has a dozen).

`--rounds N` measures each of these N times, alternating (compute, runs, compute, runs, ...), and keeps the fastest
of each: on a machine shared with other virtual machines the speed of the same work drifts by 20 % over minutes,
which a single difference of two long runs (the overhead) cannot absorb.

Usage: python benchmarks/bench_pipeline.py [--clips N] [--workers N] [--rounds N] [--shard-size SIZE] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from dataclasses import replace
from pathlib import Path

CHILD_FLAG = "--child"
# A corpus at scale fills thousands of 1 GB shards, which the workers write in parallel; 2,000 short clips fill
# one, which would hide that. Shards of 16 MB give the benchmark's corpus a dozen.
BENCH_SHARD_SIZE = "16MB"


def corpus(folder: Path, clips: int):
    from holodata.demo import write_demo_amass
    from holodata.pipeline import Source

    for i in range(clips):
        write_demo_amass(folder / f"walk{i:05d}.npz", seconds=0.6 + 0.01 * (i % 40), stand_seconds=0.2,
                         cadence_hz=0.8 + 0.005 * (i % 50))
    return Source("walk", (str(folder),), dataset="Procedural", licence="generated (public domain)")


def _rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _descendants_cpu_s() -> float:
    """CPU seconds (own and reaped children's) of every live descendant of this process (Linux /proc): Ray's
    processes, which this process does not reap itself."""
    parent, cpu = {}, {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rpartition(")")[2].split()
        except OSError:
            continue
        parent[int(entry.name)] = int(fields[1])
        cpu[int(entry.name)] = sum(int(f) for f in fields[11:15])
    me, total = os.getpid(), 0
    for pid in cpu:
        p = parent.get(pid)
        while p is not None and p not in (0, 1, me):
            p = parent.get(p)
        if p == me:
            total += cpu[pid]
    return total / os.sysconf("SC_CLK_TCK")


def _cpu_s() -> float:
    """CPU seconds of this process, its reaped children and its live descendants."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime + _descendants_cpu_s()


def child_compute(spec: dict) -> dict:
    """The stage functions alone on this child's share of the clips (no stamps, hashes, processes, pack or
    catalog), timed once every sibling is warm too, so that the shares run side by side as a run's workers do."""
    from holodata.pipeline import ClipJob, PipelineConfig, Source, _import, _retarget, _score, _validate

    src = Source(**{**spec["source"], "paths": tuple(spec["source"]["paths"])})
    config = PipelineConfig(out=Path(spec["out"]), sources=(src,))
    files = sorted(Path(src.paths[0]).glob("*.npz"))

    def one(path: Path, out: Path) -> None:
        job = ClipJob(f"{src.name}__{path.stem}", src, path)
        human, robot = out / "human.npz", out / "robot.npz"
        _import(job, config, human)
        _retarget(job, human, config, robot)
        _validate(robot, config, out / "validate.json")
        _score(robot, config, out / "score.json")

    one(files[0], config.out / "warm")  # imports and models built, as a long-running worker has them
    print("ready", flush=True)
    sys.stdin.readline()  # every sibling is warm
    wall0, cpu0 = time.perf_counter(), time.process_time()
    for i, path in enumerate(files[spec["share"]::spec["shares"]]):
        one(path, config.out / f"{i % 2}")
    return {"wall_s": time.perf_counter() - wall0, "cpu_s": time.process_time() - cpu0}


def compute_side_by_side(workers: int, source, out: Path) -> dict:
    """`child_compute` in `workers` processes at once; their wall and CPU seconds summed."""
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    procs = []
    for share in range(workers):
        spec = {"kind": "compute", "source": {"name": source.name, "paths": list(source.paths),
                                              "dataset": source.dataset, "licence": source.licence},
                "out": str(out / str(share)), "share": share, "shares": workers}
        procs.append(subprocess.Popen([sys.executable, __file__, CHILD_FLAG, json.dumps(spec)], env=env, text=True,
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE))
    for proc in procs:
        if proc.stdout.readline().strip() != "ready":
            raise SystemExit("bench_pipeline: a compute process failed while warming up")
    for proc in procs:
        proc.stdin.write("go\n")
        proc.stdin.flush()
    results = []
    for proc in procs:
        out_text, _ = proc.communicate()
        if proc.returncode != 0:
            raise SystemExit("bench_pipeline: a compute process failed")
        results.append(json.loads(out_text.strip().splitlines()[-1]))
    return {k: sum(r[k] for r in results) for k in ("wall_s", "cpu_s")}


def child_run(spec: dict) -> dict:
    """One pipeline run as `holo run` does it: wall, CPU, the driver's memory, and when the last clip came."""
    from holodata.pipeline import load_pipeline, run_pipeline

    config = replace(load_pipeline(spec["toml"]), workers=spec["workers"], executor=spec["executor"])
    if config.executor == "ray":
        import ray  # before the baseline, as the pipeline's own modules are

        from holodata.core.raypool import connect
    base_mb = _rss_mb()
    cpu0, wall0 = _cpu_s(), time.perf_counter()
    if config.executor == "ray":
        # Started here rather than by the pool, so that its processes are still there to be counted at the end.
        connect(None, config.workers)
    last = [wall0]
    summary = run_pipeline(config, on_clip=lambda outcome: last.__setitem__(0, time.perf_counter()))
    end = time.perf_counter()
    cpu = _cpu_s() - cpu0
    driver_cpu = sum(getattr(resource.getrusage(resource.RUSAGE_SELF), f) for f in ("ru_utime", "ru_stime"))
    if config.executor == "ray":
        ray.shutdown()
    if summary.failed:
        raise SystemExit(f"bench_pipeline: {len(summary.failed)} clips failed, e.g. {summary.failed[0].error}")
    return {"wall_s": end - wall0, "cpu_s": cpu, "assembly_s": end - last[0],
            "driver_cpu_s": driver_cpu, "driver_base_mb": base_mb,
            "driver_peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "ran": sum(1 for o in summary.outcomes if o.stages_run)}


def child_ray_start(spec: dict) -> dict:
    import ray

    from holodata.core.raypool import connect

    start = time.perf_counter()
    connect(None, spec["workers"])
    ray.get(ray.remote(lambda: None).remote())  # a worker process is up
    seconds = time.perf_counter() - start
    ray.shutdown()
    return {"seconds": seconds}


CHILDREN = {"compute": child_compute, "run": child_run, "ray_start": child_ray_start}  # what a child can be


# Ray gives a node 30 s to start; on a machine busy with other work it may need longer. Such a run failed
# before any clip, so it is simply started again.
RAY_START_TIMEOUT = "timed out during startup"


def in_child(kind: str, tries: int = 3, **spec) -> dict:
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    for _ in range(tries):
        proc = subprocess.run([sys.executable, __file__, CHILD_FLAG, json.dumps({"kind": kind, **spec})], env=env,
                              capture_output=True, text=True)
        if proc.returncode == 0 or RAY_START_TIMEOUT not in proc.stderr:
            break
    if proc.returncode != 0:
        raise SystemExit(f"bench_pipeline: the {kind} run failed:\n{proc.stderr[-3000:]}")
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    print(f"bench_pipeline: {kind} {json.dumps(spec)[:120]}: {json.dumps(result)}", file=sys.stderr, flush=True)
    return result


def pipeline_toml(path: Path, out: Path, inputs: Path, shard_size: str) -> Path:
    path.write_text(f'out = "{out}"\nshard_size = "{shard_size}"\n[[sources]]\nname = "walk"\n'
                    f'dataset = "Procedural"\nlicence = "generated (public domain)"\npaths = ["{inputs}"]\n')
    return path


def main() -> None:
    if len(sys.argv) == 3 and sys.argv[1] == CHILD_FLAG:
        warnings.simplefilter("ignore")  # the template-skeleton notice, once per clip
        spec = json.loads(sys.argv[2])
        print(json.dumps(CHILDREN[spec.pop("kind")](spec)))
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", type=int, default=200)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=1, help="measure everything this many times, alternating, and "
                    "keep the fastest of each (default: %(default)s)")
    ap.add_argument("--shard-size", default=BENCH_SHARD_SIZE, help="the database's shard size (default: %(default)s)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    root = Path(tempfile.mkdtemp(prefix="holo-bench-pipeline-"))
    n, w = args.clips, args.workers
    try:
        src = corpus(root / "in", n)
        rounds = []
        for _ in range(args.rounds):
            round_runs = {"compute": compute_side_by_side(w, src, root / "compute")}
            for executor in ("local", "ray"):
                shutil.rmtree(root / executor, ignore_errors=True)
                toml = pipeline_toml(root / f"{executor}.toml", root / executor, root / "in", args.shard_size)
                round_runs[executor] = in_child("run", toml=str(toml), executor=executor, workers=w)
                rerun = round_runs[f"{executor}_rerun"] = in_child("run", toml=str(toml), executor=executor, workers=w)
                if rerun["ran"]:
                    raise SystemExit(f"bench_pipeline: the {executor} rerun redid {rerun['ran']} clips")
            rounds.append(round_runs)
        # The fastest of each: on a shared machine a run is only ever slowed by the others.
        runs = {name: min((r[name] for r in rounds), key=lambda m: m["wall_s"]) for name in rounds[0]}
        compute = runs.pop("compute")
        import pyarrow.parquet as pq

        run = root / "local"
        frames = sum(pq.read_table(run / "catalog.parquet", columns=["num_frames"])["num_frames"].to_pylist())
        files = sum(1 for p in run.rglob("*") if p.is_file() and "db" not in p.relative_to(run).parts
                    and p.name != "catalog.parquet")

        def overhead(name: str) -> float:
            return 1e3 * (runs[name]["wall_s"] * w - compute["wall_s"]) / n

        def cpu_overhead(name: str) -> float:
            return 1e3 * (runs[name]["cpu_s"] - compute["cpu_s"]) / n

        result = {
            "clips": n,
            "rounds": args.rounds,
            "frames": frames,
            "workers": w,
            "local_clips_per_s": n / runs["local"]["wall_s"],
            "ray_clips_per_s": n / runs["ray"]["wall_s"],
            "local_frames_per_s": frames / runs["local"]["wall_s"],
            "ray_frames_per_s": frames / runs["ray"]["wall_s"],
            "ray_over_local": runs["local"]["wall_s"] / runs["ray"]["wall_s"],
            "compute_ms_per_clip": 1e3 * compute["wall_s"] / n,
            "compute_cpu_ms_per_clip": 1e3 * compute["cpu_s"] / n,
            "overhead_ms_per_clip": overhead("ray"),
            "local_overhead_ms_per_clip": overhead("local"),
            "ray_cpu_overhead_ms_per_clip": cpu_overhead("ray"),
            "local_cpu_overhead_ms_per_clip": cpu_overhead("local"),
            "local_assembly_ms_per_clip": 1e3 * runs["local"]["assembly_s"] / n,
            "ray_assembly_ms_per_clip": 1e3 * runs["ray"]["assembly_s"] / n,
            "local_driver_cpu_ms_per_clip": 1e3 * runs["local"]["driver_cpu_s"] / n,
            "ray_driver_cpu_ms_per_clip": 1e3 * runs["ray"]["driver_cpu_s"] / n,
            "ray_start_s": in_child("ray_start", workers=w)["seconds"],
            "rerun_ms_per_clip": 1e3 * runs["local_rerun"]["wall_s"] / n,
            "ray_rerun_ms_per_clip": 1e3 * runs["ray_rerun"]["wall_s"] / n,
            "rerun_cpu_ms_per_clip": 1e3 * runs["local_rerun"]["cpu_s"] / n,
            "ray_rerun_cpu_ms_per_clip": 1e3 * runs["ray_rerun"]["cpu_s"] / n,
            "local_driver_base_mb": runs["local"]["driver_base_mb"],
            "local_driver_peak_mb": runs["local"]["driver_peak_mb"],
            "ray_driver_base_mb": runs["ray"]["driver_base_mb"],
            "ray_driver_peak_mb": runs["ray"]["driver_peak_mb"],
            "local_rerun_driver_peak_mb": runs["local_rerun"]["driver_peak_mb"],
            "files_per_clip": files / n,
            "shards": len(list((run / "db" / "shards").glob("*.h5"))),
            "manifest_bytes_per_clip": (run / "db" / "manifest.json").stat().st_size / n,
            "catalog_bytes_per_clip": (run / "catalog.parquet").stat().st_size / n,
            "wall_s": {"compute": compute["wall_s"], **{k: v["wall_s"] for k, v in runs.items()}},
            "load_average": os.getloadavg()[0],
        }
    finally:
        shutil.rmtree(root, ignore_errors=True)
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:32s} {value}")


if __name__ == "__main__":
    main()
