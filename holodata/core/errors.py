"""One error type for bad input and for outputs that cannot be written, and the one-line form of both.

Every loader raises `HoloError(path, problem)`; the CLI prints it as one line `path: problem` and exits
non-zero. `write_error` turns an OSError about an output (a full disk, an immutable folder, a file where a
folder should be) into such a line too.
"""

from __future__ import annotations

import errno
import os
import re
from pathlib import Path


class HoloError(Exception):
    """Bad input: `path` is the offending file (or None), `problem` one human sentence."""

    def __init__(self, path: str | os.PathLike | None, problem: str):
        self.path = None if path is None else str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}" if self.path else problem)

    def __reduce__(self):
        # Rebuilt from (path, problem), so that one raised in a worker process reaches the parent intact
        # (the default pickles the message alone, fails to unpickle and breaks the whole process pool).
        return type(self), (self.path, self.problem)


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


def write_error(path: str | os.PathLike, err: OSError) -> HoloError:
    """The one-line error for an output `path` that `err` kept from being written."""
    path = Path(path)
    code = err.errno
    if code is None:  # pyarrow and h5py put the errno in the message only
        m = re.search(r"errno\s*=?\s*(\d+)", str(err), re.IGNORECASE)
        code = int(m.group(1)) if m else None
    if code in (errno.EEXIST, errno.ENOTDIR):
        blocking = next((p for p in (path, *path.parents) if p.exists() and not p.is_dir()), None)
        if blocking is not None:
            return HoloError(blocking, "is a file, not a folder")
    if code == errno.EISDIR:
        return HoloError(path, "is a folder, not a file")
    reason = os.strerror(code) if code else (str(err).splitlines() or [type(err).__name__])[0]
    return HoloError(path, f"cannot write: {reason}")
