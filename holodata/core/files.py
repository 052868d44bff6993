"""Files written whole or not at all, folders checked before a long run, and file hashes.

Writers go through `atomic_write`, so that an interrupted run never leaves half a file, and an output that
cannot be written is a one-line `HoloError` naming it (`holodata.core.errors.write_error`).
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from holodata.core.errors import HoloError, write_error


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


def json_safe(obj):
    """`obj` (nested dicts and lists) with every non-finite float as None: NaN and Inf are not JSON, and
    strict readers reject them; null is what a metric with too few frames, or no episode yet, has."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return None if isinstance(obj, float) and not math.isfinite(obj) else obj


def sha256_file(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()
