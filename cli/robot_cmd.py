"""`holo robot info`: the G1 description as holo sees it."""

from __future__ import annotations

import typer
from rich.table import Table

from holodata.core.errors import HoloError
from holodata.core.robot import g1

from .common import fail, print_json, stdout

robot_app = typer.Typer(help="The robot model.", no_args_is_help=True)


@robot_app.command("info")
def info(
    robot_xml: str = typer.Option(None, "--robot-xml", help="G1 MJCF to use instead of mujoco-menagerie's."),
    json_out: bool = typer.Option(False, "--json", help="Print the table as JSON."),
) -> None:
    """Print joints, limits, default pose and PD gains of the G1.

    Example: holo robot info --json
    """
    try:
        s = g1(robot_xml)
    except HoloError as e:
        fail(e)
    rows = [
        {"joint": n, "lower": float(s.dof_lower[i]), "upper": float(s.dof_upper[i]),
         "default": float(s.default_dof_pos[i]), "motor": s.motor[i], "armature": float(s.armature[i]),
         "kp": float(s.kp[i]), "kd": float(s.kd[i]), "effort": float(s.effort_limit[i]),
         "action_scale": float(s.action_scale[i])}
        for i, n in enumerate(s.joint_names)
    ]
    if json_out:
        print_json({"xml": str(s.xml_path), "joints": rows, "bodies": list(s.body_names),
                    "key_bodies": list(s.key_bodies), "default_root_height": s.default_root_height})
        return
    table = Table(title=f"Unitree G1 ({s.num_dofs} DoF) from {s.xml_path}")
    for col in ("#", "joint", "lower", "upper", "default", "motor", "armature", "kp", "kd", "effort",
                "scale"):
        table.add_column(col, justify="left" if col in ("joint", "motor") else "right")
    for i, r in enumerate(rows):
        table.add_row(str(i), r["joint"], f"{r['lower']:.3f}", f"{r['upper']:.3f}", f"{r['default']:.3f}",
                      r["motor"], f"{r['armature']:.5f}", f"{r['kp']:.2f}", f"{r['kd']:.3f}",
                      f"{r['effort']:.0f}", f"{r['action_scale']:.3f}")
    stdout.print(table)
    stdout.print(f"key bodies: {', '.join(s.key_bodies)}")
    stdout.print(f"default pelvis height: {s.default_root_height:.3f} m")


def register(app: typer.Typer) -> None:
    app.add_typer(robot_app, name="robot")
