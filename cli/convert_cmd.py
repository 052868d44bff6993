"""`holo convert`: peer robot-motion formats → HoloMotion NPZ."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.markup import escape

from holodata.core.inputs import output_clashes
from holodata.core.robot import g1
from holodata.formats.holonpz import write_holomotion_npz
from holodata.ingest.convert import FORMATS, convert_file

from .common import console, expand_inputs, print_json, run_batch


def convert(
    src: list[str] = typer.Argument(..., help="Files, globs or folders (walked recursively)."),
    out: Path = typer.Option(..., "--out", "-o", help="Output folder; writes OUT/<stem>.npz."),
    fmt: str = typer.Option("auto", "--format", help=f"One of {', '.join(FORMATS)}."),
    fps: float = typer.Option(50.0, "--fps", help="Output frame rate (linear / slerp resampling)."),
    trust_pickle: bool = typer.Option(False, "--trust-pickle", help="Allow GMR .pkl files (pickles run code)."),
    robot_xml: str = typer.Option(None, "--robot-xml", help="G1 MJCF instead of mujoco-menagerie's."),
    json_out: bool = typer.Option(False, "--json", help="Print per-file results as JSON."),
) -> None:
    """Convert Unitree CSV, mjlab/BeyondMimic NPZ or GMR pickle clips to HoloMotion NPZ at --fps.

    Example: holo convert ../shared/data/g1_csv --out out/clips
    """
    spec = g1(robot_xml)
    files = expand_inputs(src, (".csv", ".npz", ".pkl"))
    clashes = output_clashes(files, out)

    def one(path: Path) -> dict:
        if path in clashes:
            raise clashes[path]
        motion = convert_file(path, fmt=fmt, fps=fps, spec=spec, trust_pickle=trust_pickle)
        dst = write_holomotion_npz(out / f"{path.stem}.npz", motion, spec)
        return {"out": str(dst), "frames": motion.num_frames, "fps": motion.fps}

    results = run_batch(files, one, "convert", quiet=json_out)
    rows = [{"file": str(f), "ok": e is None, **(r or {}), **({"error": e} if e else {})} for f, r, e in results]
    failed = [r for r in rows if not r["ok"]]
    if json_out:
        print_json(rows)
    else:
        for r in failed:
            console.print(f"[red]failed[/red] {escape(r['error'])}", highlight=False)
        console.print(f"converted {len(rows) - len(failed)} / {len(rows)} clips into {out}")
    if failed or not rows:
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    app.command("convert")(convert)
