"""Frames per second of human-motion import on one core.

- amass: `import_file` (read, template-path FK, ground alignment) on an AMASS clip, end to end;
- amass FK only: `smpl_fk` on a long clip (100,000 frames), the vectorised kernel by itself;
- bvh: `import_file` on a BVH clip (text parsing included), end to end.

Uses the real files in ../shared/data when present, else synthetic clips of the same size.
Usage: python benchmarks/bench_import.py [--repeat N] [--json]
"""

from __future__ import annotations

import os

# One core: keep BLAS and friends from spreading the matmuls over threads.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from holodata.formats.smpl import read_amass, smpl_fk, template_rest_joints  # noqa: E402
from holodata.ingest.importer import import_file  # noqa: E402

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


def synthetic_amass(path: Path, T: int = 500) -> Path:
    rng = np.random.default_rng(0)
    poses = 0.3 * rng.normal(size=(T, 156))
    poses[:, :3] = [np.pi / 2, 0, 0]
    np.savez(path, poses=poses, trans=rng.normal(size=(T, 3)), betas=rng.normal(size=16),
             gender=np.array("female"), mocap_framerate=np.array(120.0))
    return path


def synthetic_bvh(path: Path, T: int = 2752) -> Path:
    # A 31-joint chain-of-limbs skeleton like CMU's: 6 root channels, 3 per other joint.
    lines = ["HIERARCHY", "ROOT Hips", "{", "OFFSET 0 0 0",
             "CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation"]
    for i in range(30):
        lines += [f"JOINT J{i}", "{", "OFFSET 0 1 0", "CHANNELS 3 Zrotation Yrotation Xrotation"]
    lines += ["End Site", "{", "OFFSET 0 1 0", "}"] + ["}"] * 31
    rng = np.random.default_rng(0)
    data = rng.uniform(-30, 30, size=(T, 96))
    lines += ["MOTION", f"Frames: {T}", "Frame Time: .0083333"]
    lines += [" ".join(f"{v:.4f}" for v in row) for row in data]
    path.write_text("\n".join(lines) + "\n")
    return path


def frames_per_s(fn, frames: int, repeat: int) -> float:
    fn()  # warm caches and imports
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return frames / statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--json", action="store_true", help="print one JSON object on the last line")
    args = ap.parse_args()
    warnings.simplefilter("ignore")  # the template warning, once per clip here

    with tempfile.TemporaryDirectory() as tmp:
        amass = SHARED / "amass" / "amass_smplh_female_500f.npz"
        bvh = SHARED / "bvh" / "cmu_01_01.bvh"
        source = "shared" if amass.is_file() and bvh.is_file() else "synthetic"
        if source == "synthetic":
            amass = synthetic_amass(Path(tmp) / "amass.npz")
            bvh = synthetic_bvh(Path(tmp) / "clip.bvh")

        clip = read_amass(amass)
        n_amass = len(clip.trans)
        amass_fps = frames_per_s(lambda: import_file(amass), n_amass, args.repeat)

        reps = -(-100_000 // n_amass)
        pose = np.tile(clip.body_pose, (reps, 1, 1))[:100_000]
        trans = np.tile(clip.trans, (reps, 1))[:100_000]
        rest = template_rest_joints(1.7)
        fk_fps = frames_per_s(lambda: smpl_fk(pose, trans, rest), len(trans), max(3, args.repeat // 5))

        n_bvh = import_file(bvh).num_frames
        bvh_fps = frames_per_s(lambda: import_file(bvh), n_bvh, max(3, args.repeat // 2))

    result = {
        "amass_frames_per_s": round(amass_fps),
        "amass_fk_frames_per_s": round(fk_fps),
        "bvh_frames_per_s": round(bvh_fps),
        "amass_clip_frames": n_amass,
        "bvh_clip_frames": n_bvh,
        "data": source,
    }
    print(f"AMASS import, template, end to end ({n_amass} frames): {amass_fps:>10,.0f} frames/s")
    print(f"AMASS template FK only (100,000 frames):{'':>10} {fk_fps:>10,.0f} frames/s")
    print(f"BVH import, end to end ({n_bvh} frames):{'':>12} {bvh_fps:>10,.0f} frames/s")
    if args.json:
        print(json.dumps(result))


if __name__ == "__main__":
    main()
