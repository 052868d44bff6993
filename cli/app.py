"""The `holo` typer app. Each stage's commands live in their own module and register here."""

from __future__ import annotations

import importlib
import warnings

import typer
from typer.core import TyperGroup

from holodata.core.errors import HoloError, one_line_warning

from .common import console, fail

INTERRUPTED = "interrupted; finished outputs are kept, rerun to continue"


class _Holo(TyperGroup):
    """Every command's way out, in one place: bad input that no command caught is one line, and Ctrl-C says
    what is left (each stage writes whole files only, and reruns skip what is done) instead of nothing."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except KeyboardInterrupt:
            # On a terminal the line starts after the echoed ^C.
            console.print(("\n" if console.is_terminal else "") + INTERRUPTED, highlight=False)
            raise typer.Exit(130) from None
        except HoloError as e:
            fail(e)
        except OSError as e:
            # A full disk or an unwritable output that a command did not name itself: one line with the path.
            if e.filename is None:
                raise
            fail(HoloError(e.filename, e.strerror or str(e)))


app = typer.Typer(
    name="holo",
    cls=_Holo,
    help="holo: motion data and training pipeline for whole-body tracking on the Unitree G1.\n\n"
    "Example: holo demo --out /tmp/holo-demo",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

# One module per stage; each exposes `register(app)`. Relative: the package is installed as `holo_cli`.
COMMAND_MODULES = [
    ".robot_cmd",
    ".convert_cmd",
    ".validate_cmd",
    ".score_cmd",
    ".pack_cmd",
    ".catalog_cmd",
    ".pipeline_cmd",
    ".import_cmd",
    ".retarget_cmd",
    ".export_cmd",
    ".train_cmd",
    ".eval_cmd",
    ".report_cmd",
    ".view_cmd",
]

for _name in COMMAND_MODULES:
    importlib.import_module(_name, __package__).register(app)


def main() -> None:
    # Users get warnings as one line, without the source line Python prints by default.
    warnings.formatwarning = one_line_warning
    app()


if __name__ == "__main__":
    main()
