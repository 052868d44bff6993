"""`holo run PIPELINE.toml` and `holo demo`: the whole data pipeline, resumable."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import typer
from rich.markup import escape
from rich.table import Table

from holodata.core.errors import HoloError
from holodata.pipeline import (
    ClipCounts,
    PipelineConfig,
    RunSummary,
    Source,
    collect_jobs,
    load_pipeline,
    run_pipeline,
)

from .common import console, fail, print_json, progress, stdout

# `--data DIR` folders of the shared sample layout → catalog dataset and licence.
SAMPLE_SOURCES = {
    "amass": ("AMASS", "AMASS licence (non-commercial research)"),
    "bvh": ("CMU", "CMU mocap (free for all uses)"),
    "lafan1": ("LAFAN1", "CC BY-NC-ND 4.0"),
    "g1_csv": ("LAFAN1", "CC BY-NC-ND 4.0 (Unitree's G1 retargeting of LAFAN1)"),
}


def run(
    pipeline: Path = typer.Argument(..., help="Pipeline TOML: out, workers, stage options and [[sources]]."),
    workers: int = typer.Option(None, "--workers", "-j", help="Override the config's worker processes."),
    executor: str = typer.Option(None, "--executor", help="local (worker processes) or ray (Ray tasks); "
                                 "overrides the config's executor."),
    address: str = typer.Option(None, "--address", help="Ray cluster to join: auto or ray://host:port "
                                "(default: a local Ray instance on 127.0.0.1)."),
    json_out: bool = typer.Option(False, "--json", help="Print the run summary as JSON."),
) -> None:
    """Run import → retarget → validate → score → pack → catalog over a corpus. Stages whose inputs,
    parameters and code are unchanged are skipped, so rerunning after an interruption finishes the job.

    Example: holo run corpus.toml --workers 2        (or on Ray: holo run corpus.toml --executor ray)
    """
    try:
        config = load_pipeline(pipeline)
    except HoloError as e:
        fail(e)
    if workers:
        config = dataclasses.replace(config, workers=workers)
    _run(_with_executor(config, executor, address), json_out)


def demo(
    out: Path = typer.Option(Path("out/demo"), "--out", "-o", help="Run folder."),
    data: Path = typer.Option(None, "--data", help="Use real data instead of the generated walk: a folder "
                              "with amass/, bvh/, g1_csv/ subfolders (e.g. ../shared/data)."),
    workers: int = typer.Option(1, "--workers", "-j", help="Worker processes."),
    executor: str = typer.Option("local", "--executor", help="local (worker processes) or ray (Ray tasks)."),
    address: str = typer.Option(None, "--address", help="Ray cluster to join: auto or ray://host:port "
                                "(default: a local Ray instance on 127.0.0.1)."),
    json_out: bool = typer.Option(False, "--json", help="Print the run summary as JSON."),
) -> None:
    """Run the whole pipeline with no set-up: a procedurally generated walk (an AMASS-style file on the
    template skeleton) goes through every stage into a database and a catalog.

    Example: holo demo --out out/demo          (or: holo demo --data ../shared/data)
    """
    from holodata.demo import write_demo_amass

    if data is None:
        walk = write_demo_amass(out / "input" / "procedural_walk.npz")
        sources = (Source("procedural", (str(walk),), dataset="Procedural", licence="generated (public domain)"),)
    else:
        sources = tuple(Source(sub.name, (str(sub),), *SAMPLE_SOURCES.get(sub.name, (sub.name, "unknown")))
                        for sub in sorted(data.iterdir()) if sub.is_dir())
        if not sources:
            fail(HoloError(data, "no source folders inside"))
    _run(_with_executor(PipelineConfig(out=out, sources=sources, workers=workers), executor, address), json_out)


def _with_executor(config: PipelineConfig, executor: str | None, address: str | None) -> PipelineConfig:
    changes = {k: v for k, v in (("executor", executor), ("address", address)) if v is not None}
    try:
        return dataclasses.replace(config, **changes)
    except HoloError as e:
        fail(e)


def _run(config: PipelineConfig, json_out: bool) -> None:
    try:
        total = len(collect_jobs(config))
        with progress(json_out, info=True) as bar:
            task = bar.add_task("clips", total=total, info="")
            counts = ClipCounts()
            summary = run_pipeline(config, on_clip=lambda outcome: bar.update(
                task, advance=1, info=counts_text(counts.add(outcome))))
    except HoloError as e:
        fail(e)
    if json_out:
        print_json(_summary_dict(summary))
    else:
        _print_summary(summary)
    if summary.failed:
        raise typer.Exit(1)


def _summary_dict(s: RunSummary) -> dict:
    return {
        "clips": [dataclasses.asdict(o) for o in s.outcomes],
        "packed": s.packed,
        "not_packed": s.not_packed,
        "db": None if s.db is None else str(s.db),
        "catalog": str(s.catalog),
    }


# A run of more clips than this lists only the clips left out of the database, at most this many: the catalog
# has a row for every clip.
TABLE_ROWS = 50


def _print_summary(s: RunSummary) -> None:
    packed = set(s.packed)
    rows = s.outcomes if len(s.outcomes) <= TABLE_ROWS else [o for o in s.outcomes if o.clip_id not in packed]
    title = "holo run" if rows is s.outcomes else f"holo run: {len(rows)} of {len(s.outcomes)} clips left out"
    table = Table(title=title + (f" (the first {TABLE_ROWS})" if len(rows) > TABLE_ROWS else ""))
    for col in ("clip", "source", "stages run", "result"):
        table.add_column(col)
    for o in rows[:TABLE_ROWS]:
        result = ("[green]packed" if o.clip_id in packed else
                  f"[yellow]{escape(s.not_packed.get(o.clip_id, ''))}" if o.ok else f"[red]{escape(o.error)}")
        table.add_row(o.clip_id, o.source, ", ".join(o.stages_run) or "(cached)", result)
    if rows:
        stdout.print(table)
    into = f"{len(packed)} packed into {s.db}" if s.db else "nothing packed (no database written)"
    counts = s.counts
    console.print(f"{into}, {counts.failed} failed, {counts.fresh} of {counts.done} clips fresh (nothing to do); "
                  f"catalog: {s.catalog}", highlight=False)


def counts_text(counts: ClipCounts) -> str:
    """What the progress bar shows beside the clips done: those failed and those skipped as fresh."""
    return f"{counts.failed} failed, {counts.fresh} fresh"


def register(app: typer.Typer) -> None:
    app.command("run")(run)
    app.command("demo")(demo)
