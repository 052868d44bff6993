"""Shared CLI plumbing: input expansion, one-line errors, progress bars, JSON output."""

from __future__ import annotations

import functools
import json
import sys
from collections.abc import Callable, Sequence

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from holodata.errors import HoloError, error_line  # noqa: F401 - error_line re-exported for the commands
from holodata.inputs import expand_inputs  # noqa: F401
from holodata.npzio import json_default

console = Console(stderr=True)  # progress, messages, errors
stdout = Console()  # tables that are the command's output


def fail(err: Exception, code: int = 1) -> None:
    """Print one line (no traceback) and exit non-zero."""
    console.print(f"[red]error:[/red] {escape(str(err))}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def one_line_errors(command: Callable) -> Callable:
    """`command` with a HoloError, or an OSError about a file, that escapes it printed by `fail`: a full
    disk or an unwritable output ends in one line naming the path, never a traceback."""

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        try:
            return command(*args, **kwargs)
        except HoloError as e:
            fail(e)
        except OSError as e:
            if e.filename is None:
                raise
            fail(HoloError(e.filename, e.strerror or str(e)))

    return wrapper


def progress(quiet: bool = False) -> Progress:
    """A rich progress bar with counts and ETA, on stderr so `--json` stdout stays clean."""
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("eta"),
        TimeRemainingColumn(),
        console=console,
        disable=quiet or not sys.stderr.isatty(),
        transient=False,
    )


def run_batch(items: Sequence, fn: Callable, description: str, quiet: bool = False) -> list[tuple]:
    """Apply `fn` to each item with a progress bar; a failing item is recorded, never fatal.

    Returns (item, result, error_line_or_None) per item, in order.
    """
    results = []
    with progress(quiet) as bar:
        task = bar.add_task(description, total=len(items))
        for item in items:
            try:
                results.append((item, fn(item), None))
            except Exception as e:  # one bad clip must not stop the batch
                results.append((item, None, error_line(e)))
            bar.advance(task)
    return results


def print_json(obj) -> None:
    """One JSON document on stdout (last line), for scripts."""
    sys.stdout.write(json.dumps(obj, default=json_default) + "\n")
    sys.stdout.flush()

