"""`holo view`: a robot clip in the browser (viser, the optional extra `holo[view]`)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from holodata.core.errors import HoloError

from .common import console, fail


def view(
    npz: Annotated[Path, typer.Argument(help="HoloMotion NPZ (robot clip) to show.")],
    port: Annotated[int, typer.Option("--port", min=1, max=65535, help="Port on 127.0.0.1.")] = 8080,
    frame: Annotated[int, typer.Option("--frame", min=0, help="Frame shown first.")] = 0,
) -> None:
    """Serve the G1 animated from a clip on http://127.0.0.1:PORT, with a timeline slider, play and speed;
    Ctrl-C stops it.

    Example: holo view out/demo/robot/amass__accad_a1_stand_smplh.npz --port 8080
    """
    from holodata.formats.holonpz import read_holomotion_npz
    from holodata.render.viewer import serve

    try:
        viewer = serve(read_holomotion_npz(npz), npz.stem, port, frame)
    except HoloError as e:
        fail(e)
    console.print(f"holo view: {viewer.url} (Ctrl-C stops)", highlight=False)
    try:
        while True:
            time.sleep(3600)
    finally:
        viewer.stop()


def register(app: typer.Typer) -> None:
    app.command("view")(view)
