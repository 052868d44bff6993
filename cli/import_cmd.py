"""`holo import`: AMASS (SMPL / SMPL-H / SMPL-X) and BVH clips → HumanMotion NPZ."""

from __future__ import annotations

import warnings
from pathlib import Path

import typer

from holodata.core.inputs import output_clashes
from holodata.formats.human import save_human
from holodata.ingest.importer import FORMATS, SUFFIXES, import_file

from .common import console, expand_inputs, print_json, run_batch


def import_motions(
    src: list[str] = typer.Argument(..., help="Files, globs or folders (walked recursively for .npz/.bvh)."),
    out: Path = typer.Option(..., "--out", "-o", help="Output folder; writes OUT/<stem>.npz."),
    fmt: str = typer.Option("auto", "--format", help=f"One of {', '.join(FORMATS)}."),
    body_model: Path = typer.Option(None, "--body-model", help="Folder of licensed SMPL/SMPL-H/SMPL-X model "
                                    "files for exact joints; without it the template skeleton is used."),
    trust_pickle: bool = typer.Option(False, "--trust-pickle",
                                      help="Allow .pkl body models (pickles run code)."),
    fps: float = typer.Option(None, "--fps", help="Resample to this rate (default: keep the source rate)."),
    start: float = typer.Option(None, "--start", help="Keep frames from this time, s."),
    end: float = typer.Option(None, "--end", help="Keep frames before this time, s."),
    up_axis: str = typer.Option(None, "--up-axis", help="BVH up axis (x, y, z, or signed: -y) instead of "
                                "the one read from the skeleton."),
    unit_scale: float = typer.Option(None, "--unit-scale", help="BVH metres per file unit (LAFAN1: 0.01) "
                                     "instead of the one detected from the skeleton."),
    ground: bool = typer.Option(True, "--ground/--no-ground", help="Put the lowest foot point at z = 0."),
    heading: bool = typer.Option(False, "--heading/--no-heading",
                                 help="Move frame 0's root to the XY origin, facing +X."),
    json_out: bool = typer.Option(False, "--json", help="Print per-file results as JSON."),
) -> None:
    """Import human motion into the canonical HumanMotion NPZ (Z-up, metres, world joint poses).

    Example: holo import ../shared/data/amass ../shared/data/bvh/*.bvh --out out/human --fps 50
    """
    files = expand_inputs(src, SUFFIXES)
    clashes = output_clashes(files, out)
    seen_warnings: set[str] = set()

    def one(path: Path) -> dict:
        if path in clashes:
            raise clashes[path]
        dst = out / f"{path.stem}.npz"
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            motion = import_file(path, fmt=fmt, body_model=body_model, fps=fps, start=start, end=end,
                                 up_axis=up_axis, unit_scale=unit_scale, ground=ground, heading=heading,
                                 trust_pickle=trust_pickle)
        for w in caught:
            if str(w.message) not in seen_warnings:
                seen_warnings.add(str(w.message))
                console.print(f"[yellow]warning:[/yellow] {w.message}", highlight=False, soft_wrap=True)
        save_human(motion, dst)
        meta = motion.metadata
        return {"out": str(dst), "frames": motion.num_frames, "fps": motion.fps,
                "duration_s": motion.duration_s, "skeleton": meta["skeleton"],
                "body_model": meta["body_model"], "height_m": meta["height_m"]}

    results = run_batch(files, one, "import", quiet=json_out)
    rows = [{"file": str(f), "ok": e is None, **(r or {}), **({"error": e} if e else {})}
            for f, r, e in results]
    failed = [r for r in rows if not r["ok"]]
    if json_out:
        print_json({"done": len(rows) - len(failed), "failed": len(failed), "results": rows})
    else:
        for r in failed:
            console.print(f"[red]failed[/red] {r['error']}", highlight=False, soft_wrap=True)
        console.print(f"imported {len(rows) - len(failed)} / {len(rows)} clips into {out}"
                      + (f", {len(failed)} failed" if failed else ""))
    if failed or not rows:
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    app.command("import")(import_motions)
