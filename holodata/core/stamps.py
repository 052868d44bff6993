"""Content-addressed stage caching: a stage's output is reused only when its inputs, parameters and code
are unchanged.

Each item (a clip) has one stamp file (`ClipStamps`) with an entry per stage: the stage key (sha256 over the
stage name, the code version, the canonical JSON of the parameters and the input files' sha256), the output's
path and its own sha256. Outputs and the stamp file are both written atomically and the stamp last, so a run
killed at any point leaves either complete, stamped outputs or something a rerun recomputes.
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


# The stamp file's layout; a file of another version is no stamp (its stages are redone).
STAMP_VERSION = 1


class ClipStamps:
    """The stamp file of one item (a clip): an entry per stage, rewritten whole after each stage's output.

    An entry is the stage key's digest, the output's path (relative to `root`, the run folder, so that the folder
    can be moved as a whole) and sha256, and the key's parts (stage, code version, parameters' hash, inputs'
    sha256). One file per clip instead of one per artifact: a corpus of millions of clips is files on shared
    storage, and a rerun reads one stamp per clip. The file is replaced atomically (temp + rename) after the
    output it records is in place, so a run killed at any point leaves complete, stamped outputs or something
    a rerun recomputes; a lost update (two writers of one clip, which a run never has) costs a recompute only.
    """

    def __init__(self, path: str | os.PathLike, root: str | os.PathLike):
        self.path, self.root = Path(path), Path(root)
        self.entries: dict[str, dict] = _read_entries(self.path)
        self._sha: dict[Path, str] = {}

    def sha256(self, path: str | os.PathLike) -> str:
        """The file's sha256, hashed once while this object lives (a stage's output is the next one's input);
        a stage that writes the file again records its new hash."""
        path = Path(path)
        if path not in self._sha:
            self._sha[path] = sha256_file(path)
        return self._sha[path]

    def name(self, output: str | os.PathLike) -> str:
        output = Path(output)
        try:
            return output.relative_to(self.root).as_posix()
        except ValueError:
            return str(output)

    def is_fresh(self, output: str | os.PathLike, key: StageKey) -> bool:
        """True when the stage's entry carries `key` for `output` and the file still has the recorded sha256."""
        entry = self.entries.get(key.stage)
        if not isinstance(entry, dict) or (entry.get("key"), entry.get("output")) != (key.digest, self.name(output)):
            return False
        try:
            return entry.get("sha256") == self.sha256(output)
        except OSError:  # the output is gone
            return False

    def record(self, output: str | os.PathLike, key: StageKey) -> dict:
        """Record that `output` was made from `key` (call once the output itself is in place)."""
        output = Path(output)
        self._sha[output] = sha256_file(output)
        self.entries[key.stage] = {"key": key.digest, "stage": key.stage, "code": key.code,
                                   "params_sha256": params_hash(key.params), "inputs": list(key.inputs),
                                   "output": self.name(output), "sha256": self._sha[output]}
        write_text_atomic(self.path, json.dumps({"version": STAMP_VERSION, "stages": self.entries}, sort_keys=True,
                                                indent=1, default=str))
        return self.entries[key.stage]


def _read_entries(path: Path) -> dict[str, dict]:
    """The stage entries of a stamp file; none when it is missing or unreadable (its stages are redone)."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    stages = doc.get("stages") if isinstance(doc, dict) and doc.get("version") == STAMP_VERSION else None
    return dict(stages) if isinstance(stages, dict) else {}
