"""Safe, deterministic NPZ reading and writing.

Reading never unpickles (`allow_pickle=False`) and turns every way a file can be broken into one
`HoloError` line. Writing is atomic and byte-reproducible (fixed zip timestamps), so the same arrays
always give the same file and the same sha256, which the pipeline's content-addressed cache relies on.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from pathlib import Path

import numpy as np

from holodata.core.errors import HoloError
from holodata.core.files import atomic_write

_ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)


def npz_keys(path: str | os.PathLike) -> list[str]:
    """The array names in an NPZ file, without loading any array."""
    return load_npz(path, keys=())[1]


def load_npz(path: str | os.PathLike, keys=None):
    """The arrays of an NPZ file, loaded eagerly, with object (pickled) arrays refused.

    keys=None loads every array and returns the dict. With `keys`, only those of them that exist are
    loaded (others may be pickled: AMASS stage-II files carry such extras) and (dict, all names) returned.
    """
    path = Path(path)
    if not path.is_file():
        raise HoloError(path, "file not found")
    with open(path, "rb") as f:
        if f.read(4) != b"PK\x03\x04":
            # np.load would otherwise try to read it as a pickle
            raise HoloError(path, "not a readable NPZ file (not a zip archive)")
    try:
        with np.load(path, allow_pickle=False) as z:
            if keys is None:
                return {k: z[k] for k in z.files}
            return {k: z[k] for k in keys if k in z.files}, list(z.files)
    except ValueError as e:
        if "pickle" in str(e).lower():
            raise HoloError(path, "holds pickled objects; refusing to unpickle an untrusted file") from None
        raise HoloError(path, f"not a readable NPZ file ({e})") from None
    except (zipfile.BadZipFile, EOFError, OSError) as e:
        raise HoloError(path, f"not a readable NPZ file (truncated or not a zip: {e})") from None


def save_npz(path: str | os.PathLike, arrays: dict[str, np.ndarray]) -> None:
    """Write arrays as an uncompressed NPZ, atomically and with deterministic bytes."""
    with atomic_write(path) as tmp:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
            for name, arr in arrays.items():
                buf = io.BytesIO()
                np.lib.format.write_array(buf, np.asanyarray(arr), allow_pickle=False)
                info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_EPOCH)
                info.external_attr = 0o644 << 16
                zf.writestr(info, buf.getvalue())


def json_array(obj) -> np.ndarray:
    """A JSON document as a 0-d numpy unicode array (loads without pickle)."""
    return np.array(json.dumps(obj, sort_keys=True, default=json_default))


def read_json_array(path, arr: np.ndarray, key: str = "metadata") -> dict:
    if arr.dtype.kind not in "US" or arr.ndim != 0:
        raise HoloError(path, f"'{key}' must be a JSON string, got dtype {arr.dtype} shape {arr.shape}")
    try:
        value = json.loads(arr.item() if arr.dtype.kind == "U" else arr.item().decode("utf-8"))
    except (ValueError, UnicodeDecodeError) as e:
        raise HoloError(path, f"'{key}' is not valid JSON ({e})") from None
    if not isinstance(value, dict):
        raise HoloError(path, f"'{key}' must be a JSON object")
    return value


def json_default(o):
    """`json.dumps(default=...)` for numpy scalars and arrays and paths."""
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
