"""One error type for bad input, and atomic file writes.

Every loader raises `HoloError(path, problem)`; the CLI prints it as one line `path: problem` and exits
non-zero. Writers go through `atomic_write` so that an interrupted run never leaves half a file, and an
output that cannot be written (a full disk, an immutable folder, a file where a folder should be) is a
`HoloError` naming it too.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import os
import re
import tempfile
from collections.abc import Iterator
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


def make_dir(folder: str | os.PathLike) -> Path:
    """Create `folder` and its parents if needed; one `HoloError` naming the path when that fails."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise write_error(folder, e) from None
    return folder


def writable_dir(folder: str | os.PathLike) -> Path:
    """`folder`, created if needed, once a file could be made in it: checked before a long run, so that an
    immutable or read-only folder, or a file in its place, is one `HoloError` up front, not after the work."""
    folder = make_dir(folder)
    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as e:
        raise write_error(folder, e) from None
    return folder


def writable_file(path: str | os.PathLike) -> Path:
    """`path`, once its folder is `writable_dir` and it is not a folder itself."""
    path = Path(path)
    if path.is_dir():
        raise HoloError(path, "is a folder, not a file")
    writable_dir(path.parent)
    return path


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path in the target's folder; rename it onto `path` only on success.

    `suffix` defaults to the target's own suffix, because some writers (numpy, h5py) look at it. An OSError
    while creating, writing or renaming the file becomes `write_error(path, ...)`, and nothing is left behind.
    """
    path = Path(path)
    make_dir(path.parent)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=(suffix if suffix is not None else path.suffix)
                                   + ".tmp", dir=path.parent)
    except OSError as e:
        raise write_error(path, e) from None
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        # mkstemp makes the file 0600; give the result the permissions a plain open() would have.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp_path, 0o666 & ~umask)
        yield tmp_path
        os.replace(tmp_path, path)
    except OSError as e:
        if e.filename is not None and str(e.filename) not in (str(tmp_path), str(path)):
            raise  # about another file (an input read while writing), not this output
        raise write_error(path, e) from None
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
