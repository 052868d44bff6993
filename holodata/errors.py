"""One error type for bad input, and atomic file writes.

Every loader raises `HoloError(path, problem)`; the CLI prints it as one line `path: problem` and exits
non-zero. Writers go through `atomic_write` so that an interrupted run never leaves half a file.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path


class HoloError(Exception):
    """Bad input: `path` is the offending file (or None), `problem` one human sentence."""

    def __init__(self, path: str | os.PathLike | None, problem: str):
        self.path = None if path is None else str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}" if self.path else problem)


class HoloWarning(UserWarning):
    """Input that was repaired or is suspicious but usable (e.g. renormalised quaternions)."""


def one_line_warning(message, category, filename, lineno, file=None, line=None) -> str:
    """A `warnings.formatwarning` for users: one line, without the source line Python adds by default."""
    return f"warning: {message}\n"


def error_line(err: BaseException) -> str:
    """The one-line message recorded for a failed clip in a batch."""
    if isinstance(err, HoloError):
        return str(err)
    return f"{type(err).__name__}: {err}"


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path in the target's folder; rename it onto `path` only on success.

    `suffix` defaults to the target's own suffix, because some writers (numpy, h5py) look at it.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=(suffix if suffix is not None else path.suffix)
                               + ".tmp", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    # mkstemp makes the file 0600; give the result the permissions a plain open() would have.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp_path, 0o666 & ~umask)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    with atomic_write(path) as tmp:
        tmp.write_bytes(data)


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    write_bytes_atomic(path, text.encode("utf-8"))


def sha256_file(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()
