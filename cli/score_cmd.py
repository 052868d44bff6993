"""`holo score`: quality scores, decisions and reports for a set of clips."""

from __future__ import annotations

import math
from pathlib import Path

import typer
from rich.table import Table

from holodata.core.errors import HoloError
from holodata.core.files import writable_dir, writable_file
from holodata.core.robot import g1
from holodata.score.scorer import ScoreConfig, Scorer
from holodata.score.tables import error_row, write_histograms, write_parquet

from .common import console, expand_inputs, fail, print_json, run_batch, stdout

_COLOUR = {"accept": "green", "warn": "yellow", "reject": "red", "error": "red"}


def score(
    npz: list[str] = typer.Argument(..., help="HoloMotion NPZ (robot) or HumanMotion NPZ files, globs or folders."),
    config: Path = typer.Option(None, "--config", help="TOML file of ScoreConfig fields, e.g. "
                                "'jerk_max = [1500, 3000]' or 'friction = 0.8'."),
    out: Path = typer.Option(None, "--out", help="Write a Parquet table: one row per clip, one column per score."),
    plots: Path = typer.Option(None, "--plots", help="Write one PNG histogram per score (thresholds drawn) here."),
    robot_xml: str = typer.Option(None, "--robot-xml", help="G1 MJCF instead of mujoco-menagerie's."),
    json_out: bool = typer.Option(False, "--json", help="Print a JSON list of per-clip results."),
) -> None:
    """Score each clip (kinematics, contacts, inverse dynamics) and decide accept / warn / reject with the
    reasons. Exit 0 unless a file could not be scored; rejected clips are a result, not a failure.

    Example: holo score out/clips --out scores.parquet --plots score_plots --config strict.toml
    """
    try:
        cfg = ScoreConfig.from_toml(config) if config is not None else ScoreConfig()
        scorer = Scorer(g1(robot_xml), cfg)
    except HoloError as e:
        fail(e)
    files = expand_inputs(npz, (".npz",))
    if not files:
        fail(HoloError(None, "no input files"))
    if out is not None:
        writable_file(out)
    if plots is not None:
        writable_dir(plots)
    results = run_batch(files, scorer.score_file, "score", quiet=json_out)
    rows = [r.as_dict() if r is not None else error_row(f, e) for f, r, e in results]
    if out is not None:
        write_parquet(rows, out)
    if plots is not None:
        write_histograms(rows, cfg, plots)
    if json_out:
        print_json(rows)
    else:
        _print_table(rows)
    if any(r["decision"] == "error" for r in rows):
        raise typer.Exit(1)


def _print_table(rows: list[dict]) -> None:
    table = Table(title="holo score")
    for col in ("clip", "decision", "score", "s", "reasons"):
        table.add_column(col, no_wrap=col != "reasons")
    for r in rows:
        colour = _COLOUR[r["decision"]]
        dur = r.get("duration_s")
        table.add_row(Path(r["file"]).name, f"[{colour}]{r['decision']}",
                      "" if math.isnan(r["score"]) else f"{r['score']:.2f}",
                      "" if dur is None else f"{dur:.1f}", "; ".join(r["reasons"]))
    stdout.print(table)
    counts = {d: sum(r["decision"] == d for r in rows) for d in _COLOUR}
    console.print(", ".join(f"{n} {d}" for d, n in counts.items() if n))


def register(app: typer.Typer) -> None:
    app.command("score")(score)
