"""One entry point from any supported human-motion file to a processed `HumanMotion`.

Used by `holo import` and by retargeting, which imports raw AMASS / BVH on the fly.
"""

from __future__ import annotations

import os
from pathlib import Path

from holodata.core.errors import HoloError
from holodata.formats.bvh import load_bvh
from holodata.formats.human import (
    HumanMotion,
    align_ground,
    is_human_npz,
    load_human,
    normalize_heading,
    resample,
    trim,
)
from holodata.formats.smpl import load_amass

FORMATS = ("auto", "amass", "bvh", "human")
SUFFIXES = (".npz", ".bvh")


def detect_format(path: str | os.PathLike) -> str:
    """'bvh' by suffix; an .npz is 'human' when it holds HumanMotion arrays, else 'amass'."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".bvh":
        return "bvh"
    if suffix == ".npz":
        return "human" if is_human_npz(path) else "amass"
    raise HoloError(path, f"unknown format {suffix or '(no suffix)'!r}: expected an AMASS .npz or a .bvh")


def import_file(
    path: str | os.PathLike,
    fmt: str = "auto",
    body_model: str | os.PathLike | None = None,
    fps: float | None = None,
    start: float | None = None,
    end: float | None = None,
    up_axis: str | None = None,
    unit_scale: float | None = None,
    ground: bool = True,
    heading: bool = False,
    trust_pickle: bool = False,
    source_fps: float | None = None,
) -> HumanMotion:
    """Read `path` and apply, in order: trim to [start, end) s, resample to `fps`, ground alignment
    (`ground`), heading normalisation (`heading`). Every step is recorded in the metadata.

    body_model: folder of licensed SMPL-family model files (AMASS only; None uses the template skeleton).
    up_axis / unit_scale: BVH overrides ('y', 'z', '-y', ...; metres per file unit).
    source_fps: frame rate for an AMASS file that lacks one (or overrides it).
    """
    if fmt not in FORMATS:
        raise HoloError(path, f"unknown format {fmt!r} (choose from {', '.join(FORMATS)})")
    path = Path(path)
    if not path.is_file():
        raise HoloError(path, "file not found")
    kind = detect_format(path) if fmt == "auto" else fmt
    if kind == "amass":
        motion = load_amass(path, body_model, trust_pickle=trust_pickle, source_fps=source_fps)
    elif kind == "bvh":
        motion = load_bvh(path, up_axis=up_axis, unit_scale=unit_scale)
    else:
        motion = load_human(path)
    motion = trim(motion, start, end)
    if fps is not None:
        motion = resample(motion, fps)
    if ground:
        motion = align_ground(motion)
    if heading:
        motion = normalize_heading(motion)
    return motion
