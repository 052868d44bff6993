"""Any supported robot-motion file → a `RobotMotion` at 50 fps with its provenance (`holo convert`).

The formats themselves are read in `holodata.formats.peers` (Unitree CSV, mjlab NPZ, GMR pickle) and
`holodata.formats.holonpz` (HoloMotion NPZ).
"""

from __future__ import annotations

import os
from pathlib import Path

from holodata.core.errors import HoloError
from holodata.core.files import sha256_file
from holodata.core.npzio import npz_keys
from holodata.core.robot import RobotSpec, g1
from holodata.formats.holonpz import read_holomotion_npz
from holodata.formats.motion import DEFAULT_FPS, RobotMotion, resample
from holodata.formats.peers import read_gmr_pickle, read_mjlab_npz, read_unitree_csv

FORMATS = ("auto", "unitree-csv", "mjlab-npz", "gmr-pkl", "holomotion-npz")


def detect_format(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix == ".csv":
        return "unitree-csv"
    if suffix == ".pkl":
        return "gmr-pkl"
    if suffix == ".npz":
        keys = set(npz_keys(path))
        if "ref_dof_pos" in keys:
            return "holomotion-npz"
        if "joint_pos" in keys:
            return "mjlab-npz"
        raise HoloError(path, "NPZ is neither mjlab/BeyondMimic (joint_pos) nor HoloMotion (ref_dof_pos)")
    raise HoloError(path, f"unknown robot-motion format '{suffix}' (expected .csv, .npz or .pkl)")


def convert_file(path: str | os.PathLike, fmt: str = "auto", fps: float = DEFAULT_FPS,
                 spec: RobotSpec | None = None, trust_pickle: bool = False) -> RobotMotion:
    """Read any supported robot-motion file and resample it to `fps`, with provenance metadata."""
    spec = spec or g1()
    path = Path(path)
    if not path.is_file():
        raise HoloError(path, "file not found")
    if fps <= 0:
        raise HoloError(None, f"--fps must be positive, got {fps}")
    fmt = detect_format(path) if fmt == "auto" else fmt
    if fmt == "unitree-csv":
        motion = read_unitree_csv(path, spec)
    elif fmt == "mjlab-npz":
        motion = read_mjlab_npz(path, spec)
    elif fmt == "gmr-pkl":
        motion = read_gmr_pickle(path, spec, trust_pickle)
    elif fmt == "holomotion-npz":
        motion = read_holomotion_npz(path, spec).replace(bodies=None)
    else:
        raise HoloError(path, f"unknown format '{fmt}' (choose from {', '.join(FORMATS)})")
    fps_source = motion.fps
    motion = resample(motion, fps)
    meta = {
        **motion.metadata,
        "source_format": fmt,
        "source_file": path.name,
        "source_sha256": sha256_file(path),
        "fps_source": fps_source,
        "raw_motion_key": path.stem,
    }
    meta.pop("resampled_from_fps", None)
    return motion.replace(metadata=meta)
