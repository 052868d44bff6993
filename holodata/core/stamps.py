"""Content-addressed stage caching: a stage's output is reused only when its inputs, parameters and code
are unchanged.

Each output file `X` gets a sidecar `X.stamp.json` holding the stage key (sha256 over the stage name, the
code version, the canonical JSON of the parameters and the input files' sha256) and the output's own
sha256. Outputs and stamps are both written atomically and the stamp last, so a run killed at any point
leaves either a complete, stamped output or something a rerun recomputes.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import json
import os
from dataclasses import dataclass
from pathlib import Path

from holodata import __version__
from holodata.core.files import sha256_file, write_text_atomic


@functools.lru_cache(maxsize=64)
def code_version(*modules: str) -> str:
    """holo's version plus a hash of the named modules' source, where a package stands for every module in it:
    editing any file of a stage invalidates its cache."""
    h = hashlib.sha256()
    for name, path in source_files(modules):
        h.update(name.encode() + b"\0" + path.read_bytes())
    return f"{__version__}+{h.hexdigest()[:12]}"


def source_files(modules: tuple[str, ...]) -> list[tuple[str, Path]]:
    """(module name, source file) of each named module, and of every module inside each named package."""
    out = []
    for name in modules:
        spec = importlib.util.find_spec(name)
        if spec is None or spec.origin is None:
            raise ModuleNotFoundError(name)
        if spec.submodule_search_locations is None:
            out.append((name, Path(spec.origin)))
            continue
        for root in map(Path, spec.submodule_search_locations):
            for path in sorted(root.rglob("*.py")):
                parts = path.relative_to(root).with_suffix("").parts
                if parts[-1] == "__init__":
                    parts = parts[:-1]
                out.append((".".join((name, *parts)), path))
    return out


def params_hash(params) -> str:
    return hashlib.sha256(json.dumps(params, sort_keys=True, default=str).encode()).hexdigest()


@dataclass(frozen=True)
class StageKey:
    stage: str
    code: str
    params: dict
    inputs: tuple[str, ...]  # sha256 of each input file

    @property
    def digest(self) -> str:
        blob = json.dumps({"stage": self.stage, "code": self.code, "params": self.params,
                           "inputs": list(self.inputs)}, sort_keys=True, default=str)
        return hashlib.sha256(blob.encode()).hexdigest()


def stamp_path(output: Path) -> Path:
    return output.with_name(output.name + ".stamp.json")


def is_fresh(output: str | os.PathLike, key: StageKey) -> bool:
    """True when `output` exists, its stamp carries `key` and the file still has the stamped sha256."""
    output = Path(output)
    sp = stamp_path(output)
    if not (output.is_file() and sp.is_file()):
        return False
    try:
        stamp = json.loads(sp.read_text())
    except (OSError, ValueError):
        return False
    return stamp.get("key") == key.digest and stamp.get("sha256") == sha256_file(output)


def write_stamp(output: str | os.PathLike, key: StageKey, **extra) -> dict:
    """Record that `output` was made from `key` (call after the output itself is in place)."""
    output = Path(output)
    stamp = {"key": key.digest, "stage": key.stage, "code": key.code, "params_sha256": params_hash(key.params),
             "inputs": list(key.inputs), "sha256": sha256_file(output), **extra}
    write_text_atomic(stamp_path(output), json.dumps(stamp, sort_keys=True, indent=1, default=str))
    return stamp


def read_stamp(output: str | os.PathLike) -> dict:
    return json.loads(stamp_path(Path(output)).read_text())
