"""`holo pack`: HoloMotion NPZ clips → a sharded HDF5 motion database."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.markup import escape

from holodata.core.errors import HoloError
from holodata.core.robot import g1
from holodata.formats.motion import DEFAULT_ANG_VEL
from holodata.pack.writer import COMPRESSIONS, pack

from .common import console, expand_inputs, fail, print_json, progress


def pack_command(
    npz: list[str] = typer.Argument(..., help="HoloMotion NPZ files, globs or folders (walked recursively)."),
    out: Path = typer.Option(..., "--out", "-o", help="Database folder (manifest.json + shards/)."),
    shard_size: str = typer.Option("1GB", "--shard-size", help="Roll over to a new shard near this many "
                                   "uncompressed bytes (e.g. 1GB, 256MB)."),
    compression: str = typer.Option("lzf", "--compression", help=f"One of {', '.join(COMPRESSIONS)}."),
    with_bodies: bool = typer.Option(False, "--with-bodies", help="Also store per-body states (10x larger; "
                                     "training then needs no FK)."),
    ang_vel: str = typer.Option(DEFAULT_ANG_VEL, "--ang-vel", help="Convention of the stored body angular "
                                "velocities: forward (HoloMotion's loader) or central."),
    append: bool = typer.Option(False, "--append", help="Add clips to an existing database without "
                                "rewriting its shards."),
    no_validate: bool = typer.Option(False, "--no-validate", help="Skip holo validate's checks (for inputs "
                                     "already validated); the schema is checked either way."),
    source: str = typer.Option(None, "--source", help="Set each clip's source_dataset (e.g. amass), used "
                               "by the sampler's source mix and the catalog."),
    robot_xml: str = typer.Option(None, "--robot-xml", help="G1 MJCF instead of mujoco-menagerie's."),
    workers: int = typer.Option(1, "--workers", "-j", help="Processes writing shards in parallel (each holds "
                                "the shard it builds in memory: about twice its compressed size)."),
    json_out: bool = typer.Option(False, "--json", help="Print the result as JSON."),
) -> None:
    """Pack clips into DB_DIR/shards/holomotion_NNN.h5 + DB_DIR/manifest.json in HoloMotion's HDF5 layout.

    Clips that fail validation are listed and left out (exit 1, the others are packed). Safe to
    interrupt: rerun the same command to finish; rerunning over a complete database changes nothing.

    Examples:

      holo pack out/clips --out out/db

      holo pack new_clips/ --out out/db --append --source lafan1

      holo pack corpus/robot --out out/db --workers 8
    """
    try:
        spec = g1(robot_xml)
        files = expand_inputs(npz, (".npz",))
        with progress(quiet=json_out) as bar:
            tasks: dict[str, int] = {}

            def report(stage: str, done: int, total: int) -> None:
                if stage not in tasks:
                    tasks[stage] = bar.add_task(stage, total=total)
                bar.update(tasks[stage], completed=done, total=total)

            result = pack(files, out, shard_size=shard_size, compression=compression, with_bodies=with_bodies,
                          append=append, validate=not no_validate, source=source, spec=spec, progress=report,
                          ang_vel=ang_vel, workers=workers)
    except HoloError as e:
        fail(e)
    if json_out:
        print_json({"db": str(result.db_dir), "clips": len(result.clips), "frames": result.num_frames,
                    "hours": result.duration_s / 3600,
                    "shards": [s["file"] for s in result.shards], "written": list(result.written),
                    "up_to_date": result.up_to_date,
                    "rejected": [{"file": r.file, "reason": r.reason} for r in result.rejected]})
    else:
        for r in result.rejected:
            console.print(f"[yellow]not packed[/yellow] {escape(r.file)}: {escape(r.reason)}", highlight=False,
                          soft_wrap=True)
        if result.clips:
            what = "up to date" if result.up_to_date else f"wrote {len(result.written)} shard(s)"
            console.print(f"{out}: {len(result.clips)} clips, {result.num_frames} frames "
                          f"({result.duration_s / 3600:.2f} h), {len(result.shards)} shard(s); {what}",
                          highlight=False)
    if not result.clips and not json_out:
        console.print("[red]error:[/red] no clip could be packed; the database is unchanged")
    # Like holo validate: a clip left out is a failure the caller should see, even though the others are in.
    if result.rejected or not result.clips:
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    app.command("pack")(pack_command)
