"""`holo validate`: check HoloMotion NPZ clips in MuJoCo."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import typer
from rich.markup import escape
from rich.table import Table

from holodata.core.files import writable_file
from holodata.core.robot import g1
from holodata.formats.holonpz import read_holomotion_npz
from holodata.render import offscreen
from holodata.validate import ValidateConfig, Validator

from .common import console, expand_inputs, print_json, run_batch, stdout


def validate(
    npz: list[str] = typer.Argument(..., help="HoloMotion NPZ files, globs or folders."),
    strict: bool = typer.Option(False, "--strict", help="Treat warnings as errors."),
    render: Path = typer.Option(None, "--render", help="Write an offscreen MP4 (one clip: this path; "
                                "several: <stem>_<clip>.mp4). Uses EGL or OSMesa without a display."),
    render_seconds: float = typer.Option(10.0, "--render-seconds", help="Render at most this much of each clip."),
    robot_xml: str = typer.Option(None, "--robot-xml", help="G1 MJCF instead of mujoco-menagerie's."),
    json_out: bool = typer.Option(False, "--json", help="Print a JSON list of per-clip reports."),
) -> None:
    """Check schema, finiteness, quaternions, FK consistency, joint limits, floor penetration,
    self-collision, speeds and root height of each clip. Exit 0 only when no clip fails.

    Example: holo validate out/clips --json
    """
    if render is not None:
        writable_file(render)
    spec = g1(robot_xml)
    validator = Validator(spec, dataclasses.replace(ValidateConfig(), strict=strict))
    files = expand_inputs(npz, (".npz",))
    results = run_batch(files, validator.validate_file, "validate", quiet=json_out)
    reports = [r.as_dict() if r else {"file": str(f), "ok": False, "errors": [e], "warnings": [], "metrics": {}}
               for f, r, e in results]
    if render is not None:
        _render_all(files, reports, render, render_seconds, spec)
    if json_out:
        print_json(reports)
    else:
        _print_table(reports)
    if not reports or not all(r["ok"] for r in reports):
        raise typer.Exit(1)


def _render_all(files, reports, render: Path, seconds: float, spec) -> None:
    """A video of each clip that passed, once the checks are done; without a working OpenGL backend, one
    warning and no videos."""
    from holodata.render.video import render_qpos

    backend, why = offscreen.choose()
    if backend is None:
        console.print(f"[yellow]warning:[/yellow] videos skipped: {escape(why)}", highlight=False, soft_wrap=True)
        return
    for f, rep in zip(files, reports, strict=True):
        if not rep["ok"]:
            continue
        motion = read_holomotion_npz(f, spec)
        n = min(motion.num_frames, int(seconds * motion.fps))
        out = render if len(files) == 1 else render.with_name(f"{render.stem}_{Path(f).stem}{render.suffix}")
        rep["video"] = str(render_qpos(motion.qpos()[:n], motion.fps, out, spec, backend=backend))


def _print_table(reports) -> None:
    table = Table(title="holo validate")
    for col in ("clip", "ok", "frames", "limit", "pen cm", "self", "qd max"):
        table.add_column(col, no_wrap=True)
    for r in reports:
        m = r["metrics"]
        table.add_row(Path(r["file"]).name, "[green]ok" if r["ok"] else "[red]FAIL", str(m.get("frames", "")),
                      str(m.get("limit_violation_frames", "")),
                      f"{m['max_penetration_m'] * 100:.1f}" if "max_penetration_m" in m else "",
                      str(m.get("self_collision_frames", "")),
                      f"{m['max_joint_speed']:.1f}" if "max_joint_speed" in m else "")
    stdout.print(table)
    for r in reports:
        for kind, lines in (("[red]error", r["errors"]), ("[yellow]warning", r["warnings"])):
            for line in lines:
                stdout.print(f"{kind}[/] {escape(Path(r['file']).name)}: {escape(line)}", highlight=False,
                             soft_wrap=True)
    bad = sum(not r["ok"] for r in reports)
    console.print(f"{len(reports) - bad} / {len(reports)} clips ok")


def register(app: typer.Typer) -> None:
    app.command("validate")(validate)
