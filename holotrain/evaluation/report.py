"""Evaluation outputs: the per-clip table, per-dataset aggregates with the macro-average, and bar charts.

Per dataset, each error is the mean over all evaluated frames of its clips (each clip's mean weighted by its
frames: HoloMotion's public evaluation pools frames, the report does not say), success rate is the share of
successful clips in %; the macro-average (the report's headline numbers) is the unweighted mean over
datasets, so a large dataset does not drown a small one.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from holodata.core.files import atomic_write

MACRO = "macro"
# Per-clip columns, in order; failure_frame is null for a successful clip.
CLIP_SCHEMA = pa.schema([
    ("clip", pa.string()),
    ("dataset", pa.string()),
    ("clip_frames", pa.int64()),
    ("frames", pa.int64()),
    ("mpkpe_mm", pa.float64()),
    ("mpjpe_rad", pa.float64()),
    ("root_vel_err_mm_per_frame", pa.float64()),
    ("success", pa.bool_()),
    ("failure_frame", pa.int64()),
    ("mpkpe_local_mm", pa.float64()),
    ("mpkpe_pa_mm", pa.float64()),
    ("rollout", pa.string()),
    ("video", pa.string()),
])
# Metrics aggregated per dataset: (column, label) in the report's order and units.
METRICS = (
    ("mpkpe_mm", "MPKPE (mm)"),
    ("mpjpe_rad", "MPJPE (rad)"),
    ("root_vel_err_mm_per_frame", "root vel. err. (mm/frame)"),
    ("success_rate_pct", "success rate (%)"),
    ("mpkpe_local_mm", "root-rel. MPKPE (mm)"),
    ("mpkpe_pa_mm", "PA-MPKPE (mm)"),
)
DATASET_SCHEMA = pa.schema([("dataset", pa.string()), ("clips", pa.int64()), ("frames", pa.int64())]
                           + [(name, pa.float64()) for name, _ in METRICS])


def clip_table(rows: list[dict]) -> pa.Table:
    return pa.Table.from_pylist([{f.name: r.get(f.name) for f in CLIP_SCHEMA} for r in rows], schema=CLIP_SCHEMA)


def dataset_table(datasets: list[dict]) -> pa.Table:
    return pa.Table.from_pylist(datasets, schema=DATASET_SCHEMA)


def _nanmean(values: list[float], weights: list[float] | None = None) -> float:
    """Weighted mean of the finite values (NaN: there are none, or their weights sum to zero)."""
    weights = weights or [1.0] * len(values)
    pairs = [(v, w) for v, w in zip(values, weights, strict=True) if v is not None and not math.isnan(v)]
    total = sum(w for _, w in pairs)
    return sum(v * w for v, w in pairs) / total if total > 0 else math.nan


def _frames_of(key: str, row: dict) -> int:
    """Frames a clip's mean of `key` averages over: velocities are per pair of consecutive frames."""
    return row["frames"] - 1 if key == "root_vel_err_mm_per_frame" else row["frames"]


def dataset_rows(rows: list[dict]) -> list[dict]:
    """One row per dataset (sorted by name), then the macro-average row (dataset `macro`)."""
    by: dict[str, list[dict]] = {}
    for r in rows:
        by.setdefault(r["dataset"], []).append(r)
    out = []
    for name in sorted(by):
        clips = by[name]
        agg = {"dataset": name, "clips": len(clips), "frames": sum(r["frames"] for r in clips),
               "success_rate_pct": 100.0 * sum(bool(r["success"]) for r in clips) / len(clips)}
        for key, _ in METRICS:
            if key != "success_rate_pct":
                agg[key] = _nanmean([r[key] for r in clips], [_frames_of(key, r) for r in clips])
        out.append(agg)
    if out:
        macro = {"dataset": MACRO, "clips": sum(a["clips"] for a in out), "frames": sum(a["frames"] for a in out)}
        macro.update({key: _nanmean([a[key] for a in out]) for key, _ in METRICS})
        out.append(macro)
    return out


def write_table(table: pa.Table, out_dir: str | os.PathLike, stem: str) -> tuple[Path, Path]:
    """`<stem>.parquet` and `<stem>.csv` in `out_dir`, each written atomically."""
    out_dir = Path(out_dir)
    paths = out_dir / f"{stem}.parquet", out_dir / f"{stem}.csv"
    with atomic_write(paths[0]) as tmp:
        pq.write_table(table, tmp)
    with atomic_write(paths[1]) as tmp:
        pacsv.write_csv(table, tmp)
    return paths


def plot_metrics(datasets: list[dict], out_dir: str | os.PathLike, title: str) -> list[Path]:
    """One bar chart PNG per metric: a bar per dataset and the macro-average in its own colour."""
    from holodata.render.plots import bar_chart, save_png

    names = [d["dataset"] for d in datasets]
    colours = ["tab:orange" if n == MACRO else "tab:blue" for n in names]
    return [save_png(bar_chart(names, [d[key] for d in datasets], colours, f"{title}: {label}", label),
                     Path(out_dir) / f"{key}.png") for key, label in METRICS]
