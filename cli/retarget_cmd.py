"""`holo retarget`: human motion (HumanMotion NPZ, raw AMASS NPZ or BVH) → G1 HoloMotion NPZ at 50 fps."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.markup import escape
from rich.table import Table

from holodata.retarget.clip import retarget_files

from .common import console, counted, expand_inputs, print_json, stdout

JSON_KEYS = ("file", "ok", "skipped", "frames", "seconds", "frames_per_s", "ik_frames_per_s", "mean_err_mm",
             "max_err_mm", "limit_violations", "max_penetration_m", "self_collision_frames", "out", "error")


def retarget(
    src: list[str] = typer.Argument(..., help="HumanMotion NPZ, AMASS NPZ or BVH files, globs or folders."),
    out: Path = typer.Option(..., "--out", "-o", help="Output folder; writes OUT/<stem>.npz."),
    config: Path = typer.Option(None, "--config", help="Mapping TOML (default: the packaged one for each "
                                "clip's skeleton: smpl, cmu or lafan1)."),
    workers: int = typer.Option(1, "--workers", "-j", min=1, help="Worker processes."),
    force: bool = typer.Option(False, "--force", help="Redo clips whose output is up to date."),
    robot_xml: str = typer.Option(None, "--robot-xml", help="G1 MJCF instead of mujoco-menagerie's."),
    json_out: bool = typer.Option(False, "--json", help="Print a JSON list of per-clip results."),
) -> None:
    """Retarget human clips to the Unitree G1 with mink differential IK: scaled key-body targets, feet
    planted on the floor while the human's are, joint, velocity, floor and self-collision limits.

    A clip whose output already exists with the same input hash, config hash and code version is skipped
    (resume). Each output's metadata holds the retarget report (key-body error, contacts, limits,
    penetration, self-collision, jerk). Exit 0 only when every clip succeeds.

    Example: holo retarget ../shared/data/amass ../shared/data/bvh --out out/robot --workers 2 --json
    """
    files = expand_inputs(src, (".npz", ".bvh"))
    with counted("retarget", len(files), json_out) as tick:
        rows = retarget_files(files, out, config, robot_xml, resume=not force, workers=workers, on_done=tick)
    rows = [{k: r[k] for k in JSON_KEYS if k in r} for r in rows]
    if json_out:
        print_json(rows)
    else:
        _print_table(rows, out)
    if not rows or not all(r["ok"] for r in rows):
        raise typer.Exit(1)


def _print_table(rows: list[dict], out: Path) -> None:
    table = Table(title="holo retarget")
    for col in ("clip", "ok", "frames", "err mm", "max mm", "limit", "pen cm", "self", "frames/s"):
        table.add_column(col, no_wrap=True)
    for r in rows:
        if not r["ok"]:
            table.add_row(Path(r["file"]).name, "[red]FAIL", *[""] * 7)
            continue
        table.add_row(Path(r["file"]).name, "[green]skip" if r["skipped"] else "[green]ok", str(r["frames"]),
                      f"{r['mean_err_mm']:.1f}", f"{r['max_err_mm']:.0f}", str(r["limit_violations"]),
                      f"{r['max_penetration_m'] * 100:.1f}", str(r["self_collision_frames"]),
                      f"{r['frames_per_s']:.0f}")
    stdout.print(table)
    for r in rows:
        if not r["ok"]:
            console.print(f"[red]failed[/red] {escape(r['error'])}", highlight=False)
    done = sum(r["ok"] for r in rows)
    skipped = sum(r.get("skipped", False) for r in rows)
    console.print(f"retargeted {done} / {len(rows)} clips into {out} ({skipped} up to date, skipped)")


def register(app: typer.Typer) -> None:
    app.command("retarget")(retarget)
