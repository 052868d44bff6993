"""`holo report`: one self-contained HTML page about `holo run` and `holo eval` folders."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from holodata.core.errors import HoloError
from holodata.core.files import writable_file

from .common import console, fail


def report(
    folders: Annotated[list[Path], typer.Argument(help="`holo run` folders (catalog.parquet) and `holo eval` "
                                                       "folders (summary.json, datasets.parquet), in any mix.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="The HTML file to write.")] = Path("report.html"),
    thumbnails: Annotated[int, typer.Option("--thumbnails", min=0, help="Worst clips drawn as a strip of frames "
                                                                        "(0: none; ~0.3-1 s per frame).")] = 3,
    frames: Annotated[int, typer.Option("--frames", min=1, help="Frames drawn per clip.")] = 4,
) -> None:
    """Write one HTML file (images and videos embedded, nothing fetched from the network) that says what the
    runs produced: clips and hours per source, score histograms, the worst clips with their reasons and
    frames of them, and the tracking metrics of each eval folder beside the kinematic and pd-replay baselines.

    Example: holo report out/demo out/eval-policy out/eval-pd out/eval-kin --out report.html
    """
    from holodata.report.html import page, write_page
    from holodata.report.run import is_run, run_sections
    from holotrain.evaluation.page import eval_sections, is_eval

    try:
        writable_file(out)
        runs, evals = [], []
        for folder in folders:
            if not folder.is_dir():
                raise HoloError(folder, "not a folder")
            if is_run(folder):
                runs.append(folder)
            elif is_eval(folder):
                evals.append(folder)
            else:
                raise HoloError(folder, "neither a holo run folder (no catalog.parquet) nor a holo eval folder "
                                        "(no summary.json and datasets.parquet)")
        sections = []
        for folder in runs:
            sections += run_sections(folder, thumbnails, frames)
        sections += eval_sections(evals)
        subtitle = "From " + ", ".join(str(f) for f in folders) + "."
        write_page(out, page("holo report", subtitle, sections))
    except HoloError as e:
        fail(e)
    console.print(f"wrote {out}", highlight=False)


def register(app: typer.Typer) -> None:
    app.command("report")(report)
