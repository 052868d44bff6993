"""The scores of a set of clips as files: one Parquet table (a row per clip, a column per score) and one
histogram per score (`holo score --out`, `--plots`)."""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from pathlib import Path

from holodata.core.files import atomic_write
from holodata.render.plots import histogram, save_png
from holodata.score.scorer import UNITS, ScoreConfig


def error_row(file: str | os.PathLike, error: str) -> dict:
    """The row of a clip that could not be scored: decision `error`, the error as its reason, no score."""
    return {"file": str(file), "decision": "error", "reasons": [error], "score": math.nan}


def write_parquet(rows: list[dict], path: Path) -> Path:
    """One row per clip: file, decision, reasons (list of str), score, then every named score (float64,
    null where a clip lacks it)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    names = score_columns(rows)
    columns = {
        "file": pa.array([r["file"] for r in rows], pa.string()),
        "decision": pa.array([r["decision"] for r in rows], pa.string()),
        "reasons": pa.array([list(r["reasons"]) for r in rows], pa.list_(pa.string())),
        "score": pa.array([r["score"] for r in rows], pa.float64()),
    }
    for name in names:
        columns[name] = pa.array([r.get(name) for r in rows], pa.float64())
    with atomic_write(path) as tmp:
        pq.write_table(pa.table(columns), tmp)
    return path


def write_histograms(rows: list[dict], config: ScoreConfig, folder: Path) -> list[Path]:
    """One PNG per score across the set (`holodata.render.plots.histogram`), warn and reject thresholds drawn."""
    return [save_png(fig, folder / f"{name}.png") for name, fig in histograms(rows, config)]


def histograms(rows: list[dict], config: ScoreConfig, names: list[str] | None = None) -> Iterator[tuple[str, object]]:
    """(score name, figure) for the composite score and each named score (or those of `names`) that some clip
    has, warn and reject thresholds drawn."""
    thresholds = config.thresholds()
    clips = [Path(r["file"]).stem for r in rows]
    for name in names if names is not None else ["score", *score_columns(rows)]:
        values = [r[name] if isinstance(r.get(name), float) else math.nan for r in rows]
        if any(math.isfinite(v) for v in values):
            lines = list(zip(("warn", "reject"), thresholds.get(name, ()), strict=False))
            yield name, histogram(values, clips, name, UNITS.get(name, ""), lines)


def score_columns(rows: list[dict]) -> list[str]:
    """The named scores of `rows`, in the order they first appear."""
    fixed = {"file", "decision", "reasons", "score"}
    names: dict[str, None] = {}
    for r in rows:
        names.update((k, None) for k in r if k not in fixed)
    return list(names)
