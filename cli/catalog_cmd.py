"""`holo catalog show|query|verify`: inspect and check Parquet clip catalogs, databases and source manifests."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq
import typer
from rich.markup import escape
from rich.table import Table

from holodata.catalog.clips import query, query_sql, read_catalog, summarize, verify_catalog, verify_database
from holodata.catalog.sources import default_catalog_dir, load_sources
from holodata.core.errors import HoloError
from holodata.core.files import atomic_write
from holodata.pack.integrity import record_checksums
from holodata.pack.motiondb import MANIFEST, MotionDB

from .common import console, fail, print_json, progress, stdout

catalog_app = typer.Typer(help="Inspect and verify clip catalogs (Parquet), motion databases and the "
                          "source manifests in catalogs/.", no_args_is_help=True)

DEFAULT_COLUMNS = ("clip_id", "source_dataset", "decision", "score", "duration_s")


@catalog_app.command("show")
def show(
    path: Path = typer.Argument(None, help="A catalog .parquet, a database folder, or a folder of source "
                                "manifests (or one .toml); default: the report's sources installed with holo."),
    json_out: bool = typer.Option(False, "--json", help="Print JSON instead of a table."),
) -> None:
    """Summarise by source: clips, hours and accepted share (catalog), clips and hours (database), or the
    sources with their licence and local copy (manifests).

    Examples:

      holo catalog show out/catalog.parquet

      holo catalog show out/db

      holo catalog show
    """
    try:
        if path is None:
            _show_sources(default_catalog_dir(), json_out)
        elif path.is_dir() and (path / MANIFEST).is_file():
            _show_db(path, json_out)
        elif path.suffix == ".toml" or path.is_dir():
            _show_sources(path, json_out)
        else:
            _show_catalog(path, json_out)
    except HoloError as e:
        fail(e)


def _show_catalog(path: Path, json_out: bool) -> None:
    table = read_catalog(path)
    rows = summarize(table)
    if json_out:
        print_json([{**vars(s), "accepted_share": s.accepted_share} for s in rows])
        return
    t = Table(title=f"{path.name}: {table.num_rows} clips")
    for col in ("source", "clips", "hours", "accepted", "accepted share", "accepted hours"):
        t.add_column(col, justify="left" if col == "source" else "right")
    for s in rows:
        t.add_row(s.source_dataset, str(s.clips), f"{s.hours:.3f}", str(s.accepted_clips),
                  f"{100 * s.accepted_share:.1f} %", f"{s.accepted_hours:.3f}",
                  style="bold" if s.source_dataset == "all" else None)
    stdout.print(t)


def _show_db(path: Path, json_out: bool) -> None:
    with MotionDB(path) as db:
        info = {"db": str(path), "clips": db.num_clips, "frames": db.num_frames, "hours": db.duration_s / 3600,
                "shards": len(db.shard_files), "bodies_stored": db.has_bodies,
                "sources": {k: vars(v) for k, v in sorted(db.source_totals().items())}}
    if json_out:
        print_json(info)
        return
    t = Table(title=f"{path}: {info['clips']} clips, {info['hours']:.3f} h, {info['shards']} shard(s), "
              f"bodies {'stored' if info['bodies_stored'] else 'by FK'}")
    for col in ("source", "clips", "frames", "hours"):
        t.add_column(col, justify="left" if col == "source" else "right")
    for k, v in info["sources"].items():
        t.add_row(k, str(v["clips"]), str(v["frames"]), f"{v['hours']:.3f}")
    stdout.print(t)


def _show_sources(path: Path, json_out: bool) -> None:
    sources = load_sources(path)
    if json_out:
        print_json([{**vars(s), "local_path": None if s.local_path is None else str(s.local_path)}
                    for s in sources.values()])
        return
    t = Table(title="motion sources (report durations)")
    for col in ("id", "suite", "role", "hours", "licence", "local copy"):
        t.add_column(col, overflow="fold")
    for s in sorted(sources.values(), key=lambda s: (s.suite != "training", s.suite)):
        local = "-" if s.local_path is None else (str(s.local_path) if s.local_path.exists()
                                                  else f"[red]{s.local_path} (missing)")
        t.add_row(s.id, s.suite, s.role, f"{s.expected_hours:g}", s.licence, local)
    stdout.print(t)
    console.print(f"{len(sources)} sources from {escape(str(path))}; point one at a local copy with "
                  "HOLO_SOURCE_<ID>=/path, or \\[paths] in catalogs/local.toml or the file HOLO_SOURCES_LOCAL names",
                  highlight=False, soft_wrap=True)


@catalog_app.command("query")
def query_command(
    path: Path = typer.Argument(..., help="A catalog .parquet."),
    where: str = typer.Argument(..., help="Filter, e.g. \"source_dataset == 'amass' and score > 0.8\" "
                                "(with --sql: a SQL query over the table 'catalog')."),
    sql: bool = typer.Option(False, "--sql", help="WHERE is SQL, run by DuckDB (must be installed)."),
    columns: str = typer.Option(",".join(DEFAULT_COLUMNS), "--columns", help="Comma-separated columns to "
                                "print ('all' for every column)."),
    limit: int = typer.Option(50, "--limit", help="Print at most this many rows (the count is of all)."),
    out: Path = typer.Option(None, "--out", help="Write the matching rows as a new catalog .parquet."),
    json_out: bool = typer.Option(False, "--json", help="Print matching rows as JSON."),
) -> None:
    """Select catalog rows with a pyarrow filter expression (or SQL when DuckDB is installed).

    Filters use column names, comparisons, and/or/not, `in [...]` and is_null(col).

    Examples:

      holo catalog query out/catalog.parquet "accepted and source_dataset in ['amass', 'lafan1']"

      holo catalog query out/catalog.parquet "score_jitter > 0.5" --columns clip_id,score_jitter

      holo catalog query out/catalog.parquet "SELECT source_dataset, count(*) FROM catalog GROUP BY 1" --sql
    """
    try:
        table = read_catalog(path)
        result = query_sql(table, where) if sql else query(table, where)
        if out is not None:
            with atomic_write(out) as tmp:
                pq.write_table(result, tmp)
        names = result.column_names if columns == "all" or sql else [c.strip() for c in columns.split(",")]
        unknown = [c for c in names if c not in result.column_names]
        if unknown:
            raise HoloError(path, f"no column {', '.join(unknown)} (columns: {', '.join(result.column_names)})")
    except HoloError as e:
        fail(e)
    shown = result.select(names).slice(0, limit)
    if json_out:
        print_json(json.loads(json.dumps(result.select(names).to_pylist(), default=str)))
        return
    t = Table(title=f"{result.num_rows} of {table.num_rows} rows")
    for n in names:
        t.add_column(n)
    for row in shown.to_pylist():
        t.add_row(*[_cell(row[n]) for n in names])
    stdout.print(t)
    if result.num_rows > limit:
        console.print(f"(showing {limit}; --limit to see more, --out to save them)")


def _cell(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return "" if v is None else escape(str(v))


# `verify` on a database whose shards have no recorded sha256: nothing was checked, which is not "intact".
EXIT_NOTHING_RECORDED = 3


@catalog_app.command("verify")
def verify(
    path: Path = typer.Argument(..., help="A catalog .parquet, or a database folder."),
    record: bool = typer.Option(False, "--record", help="For a database whose manifest records no sha256 "
                                "(HoloMotion's packer): hash its shards into holo_checksums.json beside the "
                                "manifest, touching none of its files; later verifies check against it."),
    json_out: bool = typer.Option(False, "--json", help="Print the problems as JSON."),
) -> None:
    """Recompute sha256 of every artifact the catalog lists (or every shard of a database) and name
    each missing or changed one. Exit 1 when any is; exit 3 when a database has shards with no sha256
    recorded, so there is nothing to verify them against (record them with --record).

    Examples:

      holo catalog verify out/catalog.parquet

      holo catalog verify out/db

      holo catalog verify theirs/db --record
    """
    unrecorded: tuple[str, ...] = ()
    try:
        with progress(quiet=json_out) as bar:
            task = bar.add_task("record" if record else "verify", total=None)
            report = lambda done, total: bar.update(task, completed=done, total=total)  # noqa: E731
            if record:
                if not path.is_dir():
                    raise HoloError(path, "--record takes a database folder")
                sidecar, n = record_checksums(path, report)
            elif path.is_dir():
                checked, problems, unrecorded = verify_database(path, report)
            else:
                checked, problems = verify_catalog(path, report)
    except HoloError as e:
        fail(e)
    if record:
        if json_out:
            print_json({"recorded": n, "sidecar": str(sidecar)})
        else:
            console.print(f"recorded the sha256 of {n} shard(s) in {escape(str(sidecar))}; the database's own "
                          "files are unchanged", highlight=False, soft_wrap=True)
        return
    if json_out:
        print_json({"checked": checked, "problems": [vars(p) for p in problems], "unrecorded": list(unrecorded)})
    else:
        for p in problems:
            console.print(escape(p.line()), style="red", highlight=False, soft_wrap=True)
        if unrecorded:
            console.print(f"{escape(str(path))}: {len(unrecorded)} shard(s) have no recorded sha256 (HoloMotion's "
                          "packer records none), so there is nothing to verify them against; record them with "
                          f"holo catalog verify --record {escape(str(path))}", style="yellow", highlight=False,
                          soft_wrap=True)
        console.print(f"{checked} file(s) hashed, {len(problems)} problem(s)")
    if problems:
        raise typer.Exit(1)
    if unrecorded:
        raise typer.Exit(EXIT_NOTHING_RECORDED)


def register(app: typer.Typer) -> None:
    app.add_typer(catalog_app, name="catalog")
