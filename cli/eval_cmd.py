"""`holo eval`: a policy (or a baseline) in MuJoCo on reference clips, with the report's metrics."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from holodata.core.errors import HoloError
from holodata.core.files import writable_dir

from .common import console, counted, fail, print_json, stdout


def _fmt(value, digits: int) -> str:
    return "n/a" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.{digits}f}"


def _table(datasets: list[dict], title: str) -> Table:
    t = Table(title=title, title_justify="left")
    # Short headers so the table fits 80 columns; units as in the report.
    for name in ("dataset", "clips", "MPKPE mm", "MPJPE rad", "vel mm/f", "SR %", "rel mm", "PA mm"):
        t.add_column(name, justify="left" if name == "dataset" else "right")
    for d in datasets:
        t.add_row(d["dataset"], str(d["clips"]), _fmt(d["mpkpe_mm"], 1), _fmt(d["mpjpe_rad"], 4),
                  _fmt(d["root_vel_err_mm_per_frame"], 2), _fmt(d["success_rate_pct"], 1),
                  _fmt(d["mpkpe_local_mm"], 1), _fmt(d["mpkpe_pa_mm"], 1),
                  style="bold" if d["dataset"] == "macro" else None)
    return t


def eval_(
    policy: Annotated[str, typer.Option("--policy", help="Checkpoint, .onnx file, pd-replay or kinematic.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder (tables, plots, dumps, videos).")],
    motions: Annotated[str | None, typer.Option(
        "--motions", help="Motion database folder, NPZ folder or NPZ file.")] = None,
    suite: Annotated[str | None, typer.Option(
        "--suite", help="A suite of catalogs/ (e.g. evaluation): its sources' local copies, or the clips of "
                        "--motions that belong to it.")] = None,
    window: Annotated[float | None, typer.Option(
        "--window", min=1.0, help="Cut each clip into consecutive windows of this many seconds, each started "
                                  "from the reference state of its first frame and reported as its own row "
                                  "clip@start_s (e.g. walk1_subject1@10.0); the last, shorter window is kept "
                                  "if it lasts at least 1 s. Dataset means are then over windows.")] = None,
    workers: Annotated[int, typer.Option("--workers", "-j", min=1, help="Worker processes.")] = 1,
    render: Annotated[str, typer.Option("--render", help="Videos of: failures, all or none.")] = "failures",
    video_seconds: Annotated[float, typer.Option(
        "--video-seconds", min=0.1, help="Each video shows the last this many seconds of its rollout.")] = 5.0,
    noise: Annotated[bool, typer.Option("--noise/--no-noise", help="Training's actor observation noise.")] \
        = False,
    dump: Annotated[bool, typer.Option("--dump/--no-dump", help="Write rollout NPZ dumps.")] = True,
    catalogs: Annotated[Path | None, typer.Option("--catalogs", help="Catalog folder (default: the report's, "
                                                  "installed with holo).")] = None,
    robot_xml: Annotated[str | None, typer.Option("--robot-xml", help="G1 MJCF instead of menagerie's.")] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print the summary as JSON (last line).")] = False,
) -> None:
    """Run the policy from frame 0 of every clip (or window) to its end or a fall (deployment mode: 50 Hz
    policy, 200 Hz PD with torque limits, no randomisation, no noise) and report MPKPE, MPJPE, root velocity
    error and success per clip, per dataset and macro-averaged over datasets.

    Example: holo eval --policy pd-replay --motions out/robot --out out/eval-pd

    Example: holo eval --policy runs/walk/checkpoints/last.pt --motions out/db --window 10 --out out/eval-10s
    """
    from holodata.core.robot import g1
    from holotrain.evaluation.clips import ClipSelection, find_clips, suite_clips, window_clips
    from holotrain.evaluation.controllers import BASELINES, make_controller
    from holotrain.evaluation.runner import EvalSettings, evaluate, render_videos, write_outputs

    try:
        writable_dir(out)
        if suite is not None:
            selection = suite_clips(suite, motions, catalogs)
        elif motions is not None:
            selection = ClipSelection(tuple(find_clips(motions)))
        else:
            raise HoloError(None, "give --motions, --suite, or both")
        if window is not None:
            selection = ClipSelection(tuple(window_clips(list(selection.clips), window, g1(robot_xml))),
                                      selection.missing)
        settings = EvalSettings(policy=policy, out=out, render=render, dump=dump, video_seconds=video_seconds,
                                noise=noise, robot_xml=robot_xml)
        if policy not in BASELINES:
            make_controller(policy)  # a bad checkpoint is reported once here, not once per clip
    except (HoloError, ValueError) as e:
        fail(e)
    for dataset, why in selection.missing:
        console.print(f"[yellow]missing dataset[/yellow] {dataset}: {why}", highlight=False, soft_wrap=True)
    clips = list(selection.clips)
    if not clips:
        fail(HoloError(motions, "no clips to evaluate"))
    start = time.perf_counter()
    with counted("eval", len(clips), json_out) as tick:
        result = evaluate(clips, settings, workers=workers, on_done=tick)
    seconds = time.perf_counter() - start  # reported, never written: the same clips give the same tables
    summary = write_outputs(result, settings, out, selection.missing)
    with counted("videos", len(result.videos), json_out or not result.videos) as tick:
        skipped = render_videos(result, settings, out, workers=workers, on_done=tick)
    if skipped:
        console.print(f"[yellow]warning:[/yellow] videos skipped: {escape(skipped)}", highlight=False,
                      soft_wrap=True)
    if json_out:
        print_json({**summary, "seconds": seconds})
    else:
        for clip, error in result.errors:
            console.print(f"[red]failed[/red] {escape(clip)}: {escape(error)}", highlight=False, soft_wrap=True)
        stdout.print(_table(result.datasets, f"holo eval: {policy}"))
        console.print(f"{len(result.rows)} / {len(clips)} clips evaluated in {seconds:.1f} s; tables, plots and "
                      f"dumps in {out}", highlight=False, soft_wrap=True)
    # Falling is a result; a clip that could not be evaluated at all is bad input.
    if not result.rows or result.errors:
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    app.command("eval")(eval_)
