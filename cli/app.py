"""The `holo` typer app. Each stage's commands live in their own module and register here."""

from __future__ import annotations

import importlib
import warnings

import typer

from cli.common import one_line_errors

app = typer.Typer(
    name="holo",
    help="holo: motion data and training pipeline for whole-body tracking on the Unitree G1.\n\n"
    "Example: holo demo --out /tmp/holo-demo",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

# One module per stage; each exposes `register(app)`.
COMMAND_MODULES = [
    "cli.robot_cmd",
    "cli.convert_cmd",
    "cli.validate_cmd",
    "cli.score_cmd",
    "cli.pack_cmd",
    "cli.catalog_cmd",
    "cli.pipeline_cmd",
    "cli.import_cmd",
    "cli.retarget_cmd",
    "cli.export_cmd",
    "cli.train_cmd",
    "cli.eval_cmd",
]

for _name in COMMAND_MODULES:
    importlib.import_module(_name).register(app)


def _guard(group: typer.Typer) -> None:
    """Every command, in sub-groups too, ends a HoloError in one line (`cli.common.one_line_errors`)."""
    for info in group.registered_commands:
        info.callback = one_line_errors(info.callback)
    for sub in group.registered_groups:
        _guard(sub.typer_instance)


_guard(app)


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> str:
    return f"warning: {message}\n"


def main() -> None:
    # Users get warnings as one line, without the source line Python prints by default.
    warnings.formatwarning = _one_line_warning
    app()


if __name__ == "__main__":
    main()
