"""Shared CLI plumbing: input expansion, one-line errors, progress bars, JSON output."""

from __future__ import annotations

import contextlib
import json
import sys
from collections.abc import Callable, Iterator, Sequence

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from holodata.core.inputs import expand_inputs  # noqa: F401
from holodata.core.npzio import json_default
from holodata.core.workers import run_jobs

# Progress, messages and errors. soft_wrap: a message is never broken into lines at the terminal's (or, piped,
# rich's default 80) width, so that an error stays one line that scripts and `grep` can read.
console = Console(stderr=True, soft_wrap=True)
stdout = Console()  # tables that are the command's output


def fail(err: Exception, code: int = 1) -> None:
    """Print one line (no traceback) and exit non-zero."""
    # Some libraries' messages hold line breaks; the error stays one line.
    console.print(f"[red]error:[/red] {escape(' '.join(str(err).splitlines()))}", highlight=False)
    raise typer.Exit(code)


def progress(quiet: bool = False, info: bool = False) -> Progress:
    """A rich progress bar with counts and ETA, on stderr so `--json` stdout stays clean; `info` adds a
    column showing each task's `info` field (e.g. the latest metrics)."""
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("eta"),
        TimeRemainingColumn(),
        *([TextColumn("{task.fields[info]}")] if info else []),
        console=console,
        disable=quiet or not sys.stderr.isatty(),
        transient=False,
    )


@contextlib.contextmanager
def counted(description: str, total: int | None, quiet: bool = False) -> Iterator[Callable[..., None]]:
    """A progress bar of `total` items; yields the callback that counts one item done (whatever it is passed,
    so it serves as any stage's `on_done`)."""
    with progress(quiet) as bar:
        task = bar.add_task(description, total=total)
        yield lambda *_: bar.advance(task)


def run_batch(items: Sequence, fn: Callable, description: str, quiet: bool = False) -> list[tuple]:
    """Apply `fn` to each item with a progress bar; a failing item is recorded, never fatal.

    Returns (item, result, error_line_or_None) per item, in order.
    """
    with counted(description, len(items), quiet) as tick:
        done = run_jobs(fn, items, on_done=tick)
    return [(item, result, error) for item, (result, error) in zip(items, done, strict=True)]


def print_json(obj) -> None:
    """One JSON document on stdout (last line), for scripts."""
    sys.stdout.write(json.dumps(obj, default=json_default) + "\n")
    sys.stdout.flush()

