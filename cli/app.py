"""The `holo` typer app. Each stage's commands live in their own module and register here."""

from __future__ import annotations

import importlib
import warnings

import typer

app = typer.Typer(
    name="holo",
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
]

for _name in COMMAND_MODULES:
    importlib.import_module(_name, __package__).register(app)


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> str:
    return f"warning: {message}\n"


def main() -> None:
    # Users get warnings as one line, without the source line Python prints by default.
    warnings.formatwarning = _one_line_warning
    app()


if __name__ == "__main__":
    main()
