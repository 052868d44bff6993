"""The motion sources of the report (training corpus and evaluation suite), read from `catalogs/*.toml`.

A source says what a dataset is (role, capture device, licence, where to get it, the report's duration);
where the user keeps a copy is theirs to say: `HOLO_SOURCE_<ID>` or a local override file
(`catalogs/local.toml` in a clone, or the file named by `HOLO_SOURCES_LOCAL`) with a `[paths]` table.
"""

from __future__ import annotations

import importlib.util
import os
from dataclasses import dataclass
from pathlib import Path

from holodata.core.config import read_toml
from holodata.core.errors import HoloError

CATALOGS_ENV = "HOLO_CATALOGS"
CATALOGS_PACKAGE = "holo_catalogs"  # how pyproject.toml installs catalogs/
LOCAL_ENV = "HOLO_SOURCES_LOCAL"
LOCAL_FILE = "local.toml"
_FIELDS = ("id", "name", "component", "role", "capture_device", "licence", "url", "access", "expected_hours",
           "format")


@dataclass(frozen=True)
class Source:
    """One dataset of the report. `expected_hours` is the report's duration; `local_path` the user's copy."""

    id: str
    name: str
    suite: str  # "training" or "evaluation"
    component: str
    role: str
    capture_device: str
    licence: str
    url: str
    access: str
    expected_hours: float
    format: str
    local_path: Path | None = None

    @property
    def env_var(self) -> str:
        return f"HOLO_SOURCE_{self.id.upper()}"

    def require_local(self) -> Path:
        """The local copy, or a one-line error telling where to get it and how to point holo at it."""
        if self.local_path is None:
            where = f" from {self.url}" if self.url else f" ({self.access})"
            raise HoloError(None, f"source {self.id!r} has no local copy: get it{where}, then set "
                            f"{self.env_var}=/path or add '{self.id} = \"/path\"' under [paths] in {LOCAL_FILE}")
        if not self.local_path.exists():
            raise HoloError(self.local_path, f"local copy of source {self.id!r} not found")
        return self.local_path


def default_catalog_dir() -> Path:
    """`$HOLO_CATALOGS`, else the manifests installed with holo (the repository's `catalogs/` folder, shipped
    as the package `holo_catalogs`), else that folder of the source tree holodata runs from uninstalled."""
    env = os.environ.get(CATALOGS_ENV)
    if env:
        return Path(env)
    spec = importlib.util.find_spec(CATALOGS_PACKAGE)
    if spec is not None and spec.submodule_search_locations:
        return Path(next(iter(spec.submodule_search_locations)))
    return Path(__file__).resolve().parents[1] / "catalogs"


def load_sources(catalog_dir: str | os.PathLike | None = None,
                 local: str | os.PathLike | None = None) -> dict[str, Source]:
    """Every source of every `*.toml` manifest in the folder (except the local file), by id.

    A single manifest file may be given instead of a folder. Local paths come from `HOLO_SOURCE_<ID>`,
    else from `local` (default: `$HOLO_SOURCES_LOCAL`, else `<catalog_dir>/local.toml` if present).
    """
    path = Path(catalog_dir) if catalog_dir is not None else default_catalog_dir()
    files = [path] if path.is_file() else sorted(f for f in path.glob("*.toml") if f.name != LOCAL_FILE)
    if not files:
        raise HoloError(path, "no source manifests (*.toml) found")
    folder = path.parent if path.is_file() else path
    local = local if local is not None else os.environ.get(LOCAL_ENV) or folder / LOCAL_FILE
    paths = _local_paths(Path(local))
    out: dict[str, Source] = {}
    for f in files:
        doc = read_toml(f)
        suite = doc.get("suite")
        entries = doc.get("source")
        if not isinstance(suite, str) or not isinstance(entries, list):
            raise HoloError(f, "a source manifest needs suite = \"...\" and [[source]] tables")
        for e in entries:
            missing = [k for k in _FIELDS if k not in e]
            if missing:
                raise HoloError(f, f"source {e.get('id', '?')!r} lacks {', '.join(missing)}")
            if e["id"] in out:
                raise HoloError(f, f"source id {e['id']!r} is defined twice")
            env = os.environ.get(f"HOLO_SOURCE_{e['id'].upper()}")
            local_path = Path(env).expanduser() if env else paths.get(e["id"])
            out[e["id"]] = Source(suite=suite, local_path=local_path, expected_hours=float(e["expected_hours"]),
                                  **{k: str(e[k]) for k in _FIELDS if k != "expected_hours"})
    return out


def _local_paths(path: Path) -> dict[str, Path]:
    if not path.is_file():
        return {}
    paths = read_toml(path).get("paths", {})
    if not isinstance(paths, dict) or not all(isinstance(v, str) for v in paths.values()):
        raise HoloError(path, "[paths] must map source ids to folder names")
    return {k: Path(v).expanduser() for k, v in paths.items()}
