"""The report's sections about `holo eval` folders: per dataset, the report's four metrics of each policy side
by side (the kinematic and pd-replay baselines beside the policy), the clips that failed, and their videos."""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from holodata.core.errors import HoloError
from holodata.render.plots import image_png
from holodata.render.video import first_frame
from holodata.report.html import Section, esc, grid, note, table, video
from holotrain.evaluation.report import MACRO, METRICS

SUMMARY, DATASETS, CLIPS = "summary.json", "datasets.parquet", "clips.parquet"
HEADLINE = METRICS[:4]  # the report's four metrics: MPKPE, MPJPE, root velocity error, success rate
BASELINES = ("kinematic", "pd-replay")
WORST = 10
VIDEOS_MAX = 4
VIDEO_MAX_BYTES = 3_000_000  # larger videos are named, not embedded, to keep the page a reasonable size


@dataclass(frozen=True)
class EvalFolder:
    """One `holo eval` output: policy (a checkpoint path or a baseline's name), datasets (rows of
    datasets.parquet, the macro-average last) and clips (rows of clips.parquet)."""

    folder: Path
    policy: str
    datasets: list[dict]
    clips: list[dict]

    @property
    def label(self) -> str:
        return self.policy if self.policy in BASELINES else f"{Path(self.policy).name} ({self.folder.name})"


def is_eval(folder: Path) -> bool:
    return (folder / SUMMARY).is_file() and (folder / DATASETS).is_file()


def _parquet(path: Path) -> list[dict]:
    try:
        return pq.read_table(path).to_pylist()
    except (pa.ArrowInvalid, OSError) as e:
        raise HoloError(path, f"not a readable Parquet file ({' '.join(str(e).split())})") from None


def read_eval(folder: str | os.PathLike) -> EvalFolder:
    folder = Path(folder)
    try:
        summary = json.loads((folder / SUMMARY).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise HoloError(folder / SUMMARY, f"not a readable JSON file ({e})") from None
    if not isinstance(summary, dict) or not isinstance(summary.get("policy"), str):
        raise HoloError(folder / SUMMARY, "not a holo eval summary (no policy)")
    datasets = _parquet(folder / DATASETS)
    missing = [k for k, _ in HEADLINE if datasets and k not in datasets[0]]
    if missing or not datasets:
        raise HoloError(folder / DATASETS, f"not a holo eval table (no {', '.join(missing) or 'rows'})")
    clips = _parquet(folder / CLIPS) if (folder / CLIPS).is_file() else []
    return EvalFolder(folder, summary["policy"], datasets, clips)


def _order(evals: list[EvalFolder]) -> list[EvalFolder]:
    """Policies first, then the baselines in BASELINES order."""
    return sorted(evals, key=lambda e: (e.policy in BASELINES, BASELINES.index(e.policy)
                                        if e.policy in BASELINES else 0, str(e.folder)))


def metrics_section(evals: list[EvalFolder]) -> Section:
    """A table per dataset (the macro-average first, when there are several): a row per policy, the four
    metrics."""
    evals = _order(evals)
    names = sorted({d["dataset"] for e in evals for d in e.datasets}, key=lambda n: (n != MACRO, n))
    if len(names) == 2 and MACRO in names:  # one dataset: its macro-average is itself
        names.remove(MACRO)
    headers = ["policy", "clips", *(label for _, label in HEADLINE)]
    body = note("Lower is better, but for success rate. Macro: the unweighted mean over datasets (the report's "
                "headline numbers). Kinematic: the reference itself (the metrics' floor); pd-replay: PD "
                "control towards the reference joints, with no policy.")
    for name in names:
        rows = []
        for e in evals:
            d = next((d for d in e.datasets if d["dataset"] == name), None)
            rows.append([e.label, *(["–"] * (1 + len(HEADLINE)) if d is None else
                                    [d["clips"], *(d[k] for k, _ in HEADLINE)])])
        title = "macro-average over datasets" if name == MACRO else f"dataset {name}"
        body += f"<h3>{esc(title)}</h3>" + table(headers, rows)
    return Section("Tracking evaluation", body)


def _worst_first(clip: dict) -> tuple:
    """Sort key: failed clips first, each group by descending MPKPE (unknown MPKPE first)."""
    mpkpe = clip["mpkpe_mm"]
    return bool(clip["success"]), -(mpkpe if mpkpe is not None and math.isfinite(mpkpe) else math.inf), clip["clip"]


def failures_section(evals: list[EvalFolder]) -> Section:
    """Per policy, its failed clips (highest MPKPE first), and the videos its folder holds."""
    body = ""
    for e in _order(evals):
        failed = sorted((c for c in e.clips if not c["success"]), key=_worst_first)
        body += f"<h3>{esc(e.label)}: {len(failed)} of {len(e.clips)} clips failed</h3>"
        if failed:
            shown = failed[:WORST]
            body += table(["clip", "dataset", "frames run / clip frames", "fell at frame", "MPKPE (mm)"],
                          [[c["clip"], c["dataset"], f"{c['frames']} / {c['clip_frames']}", c["failure_frame"],
                            c["mpkpe_mm"]] for c in shown])
        body += _videos(e)
    return Section("Failed clips and videos", body)


def _videos(e: EvalFolder) -> str:
    with_video = sorted((c for c in e.clips if c.get("video")), key=_worst_first)
    items, skipped = [], []
    for c in with_video[:VIDEOS_MAX]:
        path = e.folder / c["video"]
        size = path.stat().st_size if path.is_file() else None
        if size is None or size > VIDEO_MAX_BYTES:
            skipped.append(f"{c['video']} ({'missing' if size is None else f'{size / 1e6:.1f} MB'})")
            continue
        try:
            poster = image_png(first_frame(path))
        except HoloError as err:
            skipped.append(f"{c['video']} ({err.problem})")
            continue
        items.append(video(path.read_bytes(), f"{c['clip']} ({'success' if c['success'] else 'failed'}): robot, "
                                              "reference as a blue ghost", poster))
    out = grid(items) if items else ""
    if len(with_video) > VIDEOS_MAX:
        skipped.append(f"{len(with_video) - VIDEOS_MAX} more in {e.folder / 'videos'}")
    if skipped:
        out += note("Not embedded: " + "; ".join(skipped) + ".")
    return out


def eval_sections(folders: list[str | os.PathLike]) -> list[Section]:
    evals = [read_eval(f) for f in folders]
    return [metrics_section(evals), failures_section(evals)] if evals else []
