"""The report's sections about a `holo run` folder (its `catalog.parquet`): clips and hours per source, the
score histograms, the worst clips with their reasons, and a strip of rendered frames of the worst of them."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from holodata.catalog.clips import ARTIFACT_PREFIX, SCORE_PREFIX, read_catalog, summarize
from holodata.core.errors import HoloError, error_line
from holodata.render.plots import image_png, png_bytes
from holodata.report.html import Mark, Section, esc, figure, grid, note, table
from holodata.score.scorer import ScoreConfig, reason_names
from holodata.score.tables import histograms

CATALOG = "catalog.parquet"
WORST = 10  # clips listed in the worst-clips table
_RANK = {"error": 0, "reject": 1, "warn": 2, "accept": 3}
THUMB_SIZE = (240, 180)  # pixels of each rendered frame
THUMB_WIDTH = 210  # CSS pixels it is shown at: four in a row on a 1000-pixel window
PLOT_WIDTH = 440  # CSS pixels of a histogram (drawn 495 wide): two side by side on a 1000-pixel window


def is_run(folder: Path) -> bool:
    return (folder / CATALOG).is_file()


def _clip_rows(folder: Path) -> list[dict]:
    rows = read_catalog(folder / CATALOG).to_pylist()
    if not rows:
        raise HoloError(folder / CATALOG, "the catalog holds no clips")
    return rows


def clip_decision(r: dict) -> str:
    """A catalog row's decision: accept, warn or reject, or error for a clip that failed a stage."""
    return "error" if r.get("ok") is False or r.get("decision") is None else r["decision"]


def clip_reasons(r: dict) -> str:
    """Why a catalog row got its decision: the error, the validation errors or the score's reasons."""
    return r.get("error") or r.get("validate_errors") or r.get("reasons") or ""


def robot_file(r: dict) -> str | None:
    """The clip's robot motion: retargeted from a human, or converted from a robot format."""
    return r.get(f"{ARTIFACT_PREFIX}retarget") or r.get(f"{ARTIFACT_PREFIX}convert")


def human_file(r: dict) -> str | None:
    """The clip's human motion (HumanMotion NPZ), for clips imported from a human format."""
    return r.get(f"{ARTIFACT_PREFIX}import")


def worst_key(r: dict) -> tuple:
    """A catalog row's place among the worst: failed first, then rejected, warned and accepted, each by
    ascending score."""
    score = r.get("score")
    return _RANK.get(clip_decision(r), 0), score if score is not None and math.isfinite(score) else -1.0, r["clip_id"]


def worst(rows: list[dict], n: int = WORST) -> list[dict]:
    """The `n` worst clips (`worst_key`)."""
    return sorted(rows, key=worst_key)[:n]


def sources_section(rows: list[dict]) -> Section:
    import pyarrow as pa

    summary = summarize(pa.Table.from_pylist(rows))
    body = table(["source", "clips", "hours", "accepted clips", "accepted hours", "accepted share"],
                 [[s.source_dataset, s.clips, round(s.hours, 4), s.accepted_clips, round(s.accepted_hours, 4),
                   f"{100 * s.accepted_share:.0f} %"] for s in summary], total_last=True)
    counts = {d: sum(clip_decision(r) == d for r in rows) for d in _RANK}
    total = summary[-1]
    headline = (f"{total.clips} clips ({total.hours:.3g} h) from {len(summary) - 1} source"
                f"{'s' if len(summary) != 2 else ''}: {total.accepted_clips} packed into the database "
                f"({total.accepted_hours:.3g} h); {counts['accept']} accepted, {counts['warn']} with warnings, "
                f"{counts['reject']} rejected, {counts['error']} failed.")
    return Section("Clips per source", note(headline) + body + note(
        "Accepted: packed into the database (decisions accept and warn that passed validation)."))


def histogram_section(rows: list[dict]) -> Section:
    """The composite score and each score that flagged a clip up front; the others folded away."""
    score_rows = [{"file": r["clip_id"], "score": r.get("score"),
                   **{k[len(SCORE_PREFIX):]: v for k, v in r.items() if k.startswith(SCORE_PREFIX)}} for r in rows]
    flagged = set().union(*(reason_names(r["reasons"].split("; ")) for r in rows if r.get("reasons")))
    config = ScoreConfig()
    figs = [(name, png_bytes(fig)) for name, fig in histograms(score_rows, config)]
    top = [figure(png, name, PLOT_WIDTH, shown=False) for name, png in figs if name == "score" or name in flagged]
    rest = [figure(png, name, PLOT_WIDTH, shown=False) for name, png in figs if name != "score" and name not in flagged]
    body = note("One point per clip (a histogram for more than a dozen); dashed lines: holo's default warn and "
                "reject thresholds.") + grid(top)
    if rest:
        body += f"<details><summary>The other {len(rest)} scores</summary>{grid(rest)}</details>"
    return Section("Scores", body)


def worst_section(rows: list[dict]) -> Section:
    bad = worst(rows)
    body = table(["clip", "source", "decision", "score", "frames", "reasons"],
                 [[r["clip_id"], r["source_dataset"], Mark(clip_decision(r), clip_decision(r)), r.get("score"),
                   r.get("num_frames"), clip_reasons(r) or "–"] for r in bad])
    return Section(f"Worst clips ({len(bad)} of {len(rows)})", body)


def thumbnail_frames(qpos: np.ndarray, frames: int, backend: str) -> tuple[np.ndarray, np.ndarray]:
    """(frame indices, RGB images) of `frames` frames spread evenly over the clip qpos (T, 36)."""
    from holodata.render.video import render_frames

    idx = np.unique(np.linspace(0, len(qpos) - 1, frames).round().astype(int))
    # One image per chosen frame: sampling at 1 fps a clip re-timed to 1 fps.
    return idx, render_frames(qpos[idx], 1.0, video_fps=1.0, width=THUMB_SIZE[0], height=THUMB_SIZE[1],
                              backend=backend)


def thumbnails_section(folder: Path, rows: list[dict], clips: int, frames: int) -> Section:
    """Frames of the `clips` worst clips that have a robot motion; a note instead where none can be drawn."""
    from holodata.formats.holonpz import read_holomotion_npz
    from holodata.render import offscreen

    title = "Frames of the worst clips"
    chosen = [r for r in worst(rows, len(rows)) if robot_file(r)][:clips]
    if not chosen:
        return Section(title, note("No clip has a robot motion to draw."))
    backend, why = offscreen.choose()
    if backend is None:
        return Section(title, note(f"Not rendered: {why}."))
    strips, problems = [], []
    for r in chosen:
        path = folder / robot_file(r)  # catalogs store paths relative to their folder (or absolute)
        try:
            motion = read_holomotion_npz(path)
            idx, images = thumbnail_frames(motion.qpos(), frames, backend)
        except (HoloError, OSError, ValueError) as e:
            problems.append(error_line(e))
            continue
        cells = [figure(image_png(img), f"frame {i} ({i / motion.fps:.1f} s)", THUMB_WIDTH)
                 for i, img in zip(idx, images, strict=True)]
        strips.append(f'<h3><span class="{esc(clip_decision(r))}">{esc(clip_decision(r))}</span> · {esc(r["clip_id"])} '
                      f"({len(motion.qpos())} frames at {motion.fps:g} fps)</h3>{grid(cells)}")
    body = "".join(strips) + "".join(note(f"Not drawn: {p}") for p in problems)
    return Section(title, body)


def run_sections(folder: str | os.PathLike, thumbnail_clips: int = 3, thumbnail_frames_per_clip: int = 4) \
        -> list[Section]:
    """Every section about the run in `folder`; no thumbnails when `thumbnail_clips` is 0."""
    folder = Path(folder)
    rows = _clip_rows(folder)
    sections = [sources_section(rows), histogram_section(rows), worst_section(rows)]
    if thumbnail_clips > 0:
        sections.append(thumbnails_section(folder, rows, thumbnail_clips, thumbnail_frames_per_clip))
    return sections
