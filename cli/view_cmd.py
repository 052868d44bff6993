"""`holo view`: clips in the browser (viser, the optional extra `holo[view]`)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from holodata.core.errors import HoloError

from .common import console, fail


def view(
    paths: Annotated[list[Path], typer.Argument(help="HoloMotion or HumanMotion NPZs, eval rollout NPZs, motion "
                                                     "databases, holo run folders or catalogs, holo eval folders.")],
    port: Annotated[int, typer.Option("--port", min=1, max=65535, help="Port on 127.0.0.1.")] = 8080,
    frame: Annotated[int, typer.Option("--frame", min=0, help="Frame shown first.")] = 0,
    clip: Annotated[str | None, typer.Option("--clip", help="The clip shown first, by name (a database's "
                                                            "motion key, a catalog's clip id).")] = None,
    score_config: Annotated[Path | None, typer.Option("--score-config", help="holo score's TOML thresholds for "
                                                                            "the verdicts and markers.")] = None,
) -> None:
    """Serve the G1 animated from clips on http://127.0.0.1:PORT: the human skeleton and its retarget targets
    beside or over it, an eval's reference as a ghost, the score's per-frame markers and timeline plots, a
    timeline with play, steps and speed, and a list of the clips (worst first) to pick from; Ctrl-C stops it.

    Example: holo view out/demo/db --clip amass__accad_a1_stand_smplh --port 8080
    """
    from holodata.core.robot import g1
    from holodata.render.viewer import check_port, require_viser, serve
    from holodata.score.scorer import ScoreConfig, Scorer
    from holodata.view.sources import Library, open_paths

    try:
        require_viser()
        check_port(port)  # before the clips are read, which may take a while
        spec = g1()
        config = ScoreConfig.from_toml(score_config) if score_config else ScoreConfig()
        opened = open_paths(paths, Library(spec, Scorer(spec, config)), clip)
        viewer = serve(opened.entries, opened.load_first()[1], port, frame, spec)
    except HoloError as e:
        fail(e)
    console.print(f"holo view: {viewer.url} ({len(opened.entries)} clip{'s' if len(opened.entries) != 1 else ''}; "
                  "Ctrl-C stops)", highlight=False)
    try:
        while True:
            time.sleep(3600)
    finally:
        viewer.stop()


def register(app: typer.Typer) -> None:
    app.command("view")(view)
