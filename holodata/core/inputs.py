"""Input expansion and output naming shared by every batch command and the pipeline."""

from __future__ import annotations

import glob
from collections.abc import Iterable, Sequence
from pathlib import Path

from holodata.core.errors import HoloError


def expand_inputs(items: Sequence[str], suffixes: Iterable[str]) -> list[Path]:
    """Files, globs and folders (walked recursively for `suffixes`) → a sorted, de-duplicated list.

    A name that matches nothing is kept, so the stage reports it as a failed input instead of
    silently doing less work than asked.
    """
    suffixes = tuple(s.lower() for s in suffixes)
    out: list[Path] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            out.extend(sorted(f for f in p.rglob("*") if f.is_file() and f.suffix.lower() in suffixes))
        elif any(c in item for c in "*?["):
            out.extend(sorted(Path(f) for f in glob.glob(item, recursive=True) if Path(f).is_file()))
        else:
            out.append(p)
    seen: set[Path] = set()
    unique = []
    for f in out:
        key = f.resolve()
        if key not in seen:
            seen.add(key)
            unique.append(f)
    return unique


def output_clashes(files: Sequence[Path], out_dir: Path, suffix: str = ".npz") -> dict[Path, HoloError]:
    """Inputs whose output `out_dir/<stem><suffix>` would overwrite an earlier input's or the input itself,
    each with the one-line error naming both files. Batch commands refuse these before writing anything."""
    first: dict[Path, Path] = {}
    clashes: dict[Path, HoloError] = {}
    for f in files:
        dst = out_dir / f"{f.stem}{suffix}"
        key = dst.resolve()
        if key in first:
            clashes[f] = HoloError(f, f"output {dst} would overwrite that of {first[key]}")
        elif f.exists() and key == f.resolve():
            clashes[f] = HoloError(f, "output would overwrite the input; choose another --out")
        else:
            first[key] = f
    return clashes
