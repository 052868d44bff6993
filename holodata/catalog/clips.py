"""The clip catalog: one Parquet row per clip with its full provenance, so any output can be traced back.

A row records where the clip came from (source dataset and licence, source file and sha256), how it was
made (importer and its parameters, retarget configuration hash, code version), what was decided about it
(scores, decision) and every artifact made from it (path and sha256). It holds no timestamps or timings:
the same corpus gives the same bytes. Scores, artifacts
and extra fields are open-ended: each name becomes a column (`score_<name>`, `artifact_<name>` and
`artifact_<name>_sha256`, `<name>`), so the catalog grows with the pipeline without a schema change.

Artifact paths are stored relative to the catalog's folder when they lie inside it, so a run's output
folder can be moved as a whole; `verify` resolves them the same way.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import itertools
import json
import operator
import os
import pickle
import subprocess
import tempfile
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from holodata.core.errors import HoloError
from holodata.core.files import atomic_write, sha256_file

CATALOG_VERSION = "1"
# Decisions that keep a clip in the training set (holo score's "warn" clips are usable).
KEPT_DECISIONS = ("accept", "warn")
CORE_SCHEMA = pa.schema([
    ("clip_id", pa.string()),
    ("source_dataset", pa.string()),
    ("licence", pa.string()),
    ("source_file", pa.string()),
    ("source_sha256", pa.string()),
    ("importer", pa.string()),
    ("importer_params", pa.string()),  # JSON
    ("retarget_config_sha256", pa.string()),
    ("code_version", pa.string()),
    ("num_frames", pa.int64()),
    ("fps", pa.float64()),
    ("duration_s", pa.float64()),
    ("score", pa.float64()),
    ("decision", pa.string()),
    ("accepted", pa.bool_()),
    ("reasons", pa.string()),  # "; "-joined
])
SCORE_PREFIX = "score_"
ARTIFACT_PREFIX = "artifact_"
HASH_SUFFIX = "_sha256"


def config_hash(config: Mapping | str | None) -> str | None:
    """sha256 of a configuration (canonical JSON of a mapping; a string is taken as an existing hash)."""
    if config is None or isinstance(config, str):
        return config
    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()


@functools.lru_cache(maxsize=1)
def code_version() -> str:
    """holo's version, plus the git commit when running from a checkout (e.g. 'holo 0.1.0+g1332b87')."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        v = f"holo {version('holo')}"
    except PackageNotFoundError:
        v = "holo (not installed)"
    try:
        sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=Path(__file__).parent,
                             capture_output=True, text=True, timeout=5, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return v
    return f"{v}+g{sha}" if sha else v


def clip_row(*, clip_id: str, source_dataset: str, licence: str, source_file: str | os.PathLike,
             importer: str, importer_params: Mapping | None = None,
             retarget_config: Mapping | str | None = None, num_frames: int | None = None,
             fps: float | None = None, decision: str | None = None, score: float | None = None,
             scores: Mapping[str, float] | None = None, reasons: Iterable[str] = (),
             accepted: bool | None = None, artifacts: Mapping[str, str | os.PathLike] | None = None,
             artifact_sha256: Mapping[str, str] | None = None, source_sha256: str | None = None,
             extra: Mapping[str, object] | None = None, code: str | None = None,
             root: str | os.PathLike | None = None) -> dict:
    """One catalog row. Hashes of the source file and of each artifact are computed unless given
    (`source_sha256`, `artifact_sha256[name]`: a pipeline that caches by content already knows them).

    `root` is the catalog's folder (artifact paths inside it are stored relative to it). `accepted`
    defaults to the decision being one of `KEPT_DECISIONS`.
    """
    artifacts = dict(artifacts or {})
    known = dict(artifact_sha256 or {})
    row: dict = {
        "clip_id": clip_id,
        "source_dataset": source_dataset,
        "licence": licence,
        "source_file": str(source_file),
        "source_sha256": source_sha256 or (sha256_file(source_file) if Path(source_file).is_file() else None),
        "importer": importer,
        "importer_params": json.dumps(dict(importer_params or {}), sort_keys=True, default=str),
        "retarget_config_sha256": config_hash(retarget_config),
        "code_version": code or code_version(),
        "num_frames": num_frames,
        "fps": fps,
        "duration_s": None if num_frames is None or not fps else num_frames / fps,
        "score": score,
        "decision": decision,
        "accepted": (decision in KEPT_DECISIONS) if accepted is None else bool(accepted),
        "reasons": "; ".join(reasons),
    }
    for name, value in (scores or {}).items():
        row[SCORE_PREFIX + name] = None if value is None else float(value)
    for name, path in artifacts.items():
        row[ARTIFACT_PREFIX + name] = _stored_path(path, root)
        row[ARTIFACT_PREFIX + name + HASH_SUFFIX] = known.get(name) or sha256_file(path)
    for name, value in (extra or {}).items():
        if name in row:
            raise HoloError(None, f"extra catalog field {name!r} clashes with a standard column")
        row[name] = value
    return row


def _stored_path(path: str | os.PathLike, root: str | os.PathLike | None) -> str:
    # os.path rather than pathlib: a corpus-sized catalog stores millions of these, and pathlib's objects cost
    # more than the lstat calls of resolving.
    if root is not None:
        real, base = os.path.realpath(path), os.path.realpath(root)
        if real == base or real.startswith(base.rstrip(os.sep) + os.sep):
            return Path(os.path.relpath(real, base)).as_posix()
    return str(Path(path))


def rows_to_table(rows: list[dict], schema: pa.Schema | None = None) -> pa.Table:
    """Rows → a table with the core columns first, then scores, artifacts and extras in sorted order
    (`schema`: the one of the whole catalog these rows are part of; by default, the rows' own)."""
    schema = schema or _Columns().add(rows).schema()
    arrays = []
    for f in schema:
        try:
            arrays.append(pa.array([r.get(f.name) for r in rows], type=f.type))
        except (pa.ArrowInvalid, pa.ArrowTypeError) as e:
            raise HoloError(None, f"catalog field {f.name!r} mixes value types ({e})") from None
    return pa.Table.from_arrays(arrays, schema=schema)


class _Columns:
    """The catalog's columns, gathered batch by batch: names, and each extra's type as Arrow infers it from the
    values (a column all None so far is null-typed; integers and floats make a float column)."""

    def __init__(self):
        self.names: set[str] = set()
        self.extra_types: dict[str, pa.DataType] = {}

    def add(self, rows: list[dict]) -> _Columns:
        names = {k for r in rows for k in r}
        self.names |= names
        for n in names - set(CORE_SCHEMA.names):
            if n.startswith((SCORE_PREFIX, ARTIFACT_PREFIX)):
                continue
            try:
                kind = pa.array([r.get(n) for r in rows]).type
            except (pa.ArrowInvalid, pa.ArrowTypeError) as e:
                raise HoloError(None, f"catalog field {n!r} mixes value types ({e})") from None
            self.extra_types[n] = _merged(n, self.extra_types.get(n, pa.null()), kind)
        return self

    def schema(self) -> pa.Schema:
        unknown = self.names - set(CORE_SCHEMA.names)
        scores = sorted(n for n in unknown if n.startswith(SCORE_PREFIX))
        artifacts = sorted(n for n in unknown if n.startswith(ARTIFACT_PREFIX))
        extras = sorted(unknown - set(scores) - set(artifacts))
        fields = list(CORE_SCHEMA)
        fields += [pa.field(n, pa.float64()) for n in scores]
        fields += [pa.field(n, pa.string()) for n in artifacts]
        fields += [pa.field(n, self.extra_types[n]) for n in extras]
        return pa.schema(fields, metadata={"holo_catalog_version": CATALOG_VERSION})


def _merged(name: str, a: pa.DataType, b: pa.DataType) -> pa.DataType:
    if a == b or pa.types.is_null(b):
        return a
    if pa.types.is_null(a):
        return b
    if {a, b} == {pa.int64(), pa.float64()}:
        return pa.float64()
    raise HoloError(None, f"catalog field {name!r} mixes value types ({a} and {b})")


# Rows per Parquet row group, and so the most rows `write_catalog` holds in memory at once.
BATCH_ROWS = 16384


def write_catalog(rows: Iterable[dict], path: str | os.PathLike, batch_rows: int = BATCH_ROWS) -> Path:
    """Write the rows as a Parquet file, atomically (a killed run leaves the previous catalog).

    Streamed: `rows` (any iterable, a generator too) is consumed once, `batch_rows` at a time; each batch is
    spooled to a temporary file beside the catalog, then written as one row group once every batch is seen
    (the columns are the union over all rows). So at most one batch of rows is in memory, plus the clip ids
    (a clip id twice is refused). The same rows give the same bytes.
    """
    path = Path(path)
    columns, seen, count = _Columns(), set(), 0
    with atomic_write(path) as tmp:
        with tempfile.TemporaryFile(dir=tmp.parent, prefix=f".{path.name}.", suffix=".spool") as spool:
            batch: list[dict] = []
            for row in itertools.chain(rows, [None]):
                if row is not None:
                    clip = row.get("clip_id")
                    if clip in seen:
                        raise HoloError(path, f"clip_id {clip!r} appears in more than one row")
                    seen.add(clip)
                    batch.append(row)
                if batch and (row is None or len(batch) == batch_rows):
                    columns.add(batch)
                    pickle.dump(batch, spool, protocol=pickle.HIGHEST_PROTOCOL)
                    count += 1
                    batch = []
            spool.seek(0)
            schema = columns.schema()
            with pq.ParquetWriter(tmp, schema) as writer:
                if not count:
                    writer.write_table(rows_to_table([], schema))
                for _ in range(count):
                    writer.write_table(rows_to_table(pickle.load(spool), schema))
    return path


def read_catalog(path: str | os.PathLike) -> pa.Table:
    path = Path(path)
    if not path.is_file():
        raise HoloError(path, "catalog not found")
    try:
        table = pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as e:
        raise HoloError(path, f"not a readable Parquet file ({e})") from None
    missing = [n for n in ("clip_id", "source_dataset") if n not in table.column_names]
    if missing:
        raise HoloError(path, f"not a holo catalog (no column {', '.join(missing)})")
    return table


@dataclass(frozen=True)
class SourceSummary:
    source_dataset: str
    clips: int
    hours: float
    accepted_clips: int
    accepted_hours: float

    @property
    def accepted_share(self) -> float:
        return self.accepted_clips / self.clips if self.clips else 0.0


def summarize(table: pa.Table) -> list[SourceSummary]:
    """Per source dataset (sorted), then a last row 'all': clips, hours, and the accepted ones.

    Hours come from `duration_s` (else `num_frames` / `fps`; clips without either count 0 h); accepted
    from `accepted` (else a `decision` in `KEPT_DECISIONS`).
    """
    acc: dict[str, list] = {}
    for r in table.to_pylist():
        a = acc.setdefault(r["source_dataset"] or "unknown", [0, 0.0, 0, 0.0])
        seconds = r.get("duration_s")
        if seconds is None and r.get("num_frames") is not None and r.get("fps"):
            seconds = r["num_frames"] / r["fps"]
        h = (seconds or 0.0) / 3600.0
        accepted = r["accepted"] if r.get("accepted") is not None else r.get("decision") in KEPT_DECISIONS
        a[0] += 1
        a[1] += h
        if accepted:
            a[2] += 1
            a[3] += h
    out = [SourceSummary(k, *v) for k, v in sorted(acc.items())]
    total = SourceSummary("all", sum(s.clips for s in out), sum(s.hours for s in out),
                          sum(s.accepted_clips for s in out), sum(s.accepted_hours for s in out))
    return out + [total]


# pyarrow expressions overload these operators, so the filter builds a lazy expression (no evaluation).
_COMPARE = {ast.Eq: operator.eq, ast.NotEq: operator.ne, ast.Lt: operator.lt, ast.LtE: operator.le,
            ast.Gt: operator.gt, ast.GtE: operator.ge}
_ARITH = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: operator.truediv}


def parse_filter(text: str, columns: Iterable[str]) -> pc.Expression:
    """A Python-like boolean expression → a pyarrow filter, without `eval`.

    Names are columns; supports comparisons (chained too), `and` / `or` / `not`, `in` / `not in` a list,
    arithmetic, and `is_null(col)`. Example: `source_dataset == 'amass' and score_jitter < 0.2`.
    """
    columns = set(columns)
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError as e:
        raise HoloError(None, f"cannot parse filter {text!r}: {e.msg}") from None
    return _expr(tree.body, columns, text)


def _expr(node: ast.AST, columns: set[str], text: str):
    bad = lambda what: HoloError(None, f"filter {text!r}: {what}")  # noqa: E731
    if isinstance(node, ast.BoolOp):
        parts = [_expr(v, columns, text) for v in node.values]
        return functools.reduce(lambda a, b: (a & b) if isinstance(node.op, ast.And) else (a | b), parts)
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.Not):
        return ~_expr(node.operand, columns, text)
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
        return pc.scalar(0) - _expr(node.operand, columns, text)
    if isinstance(node, ast.Compare):
        out, left = None, node.left
        for op, right in zip(node.ops, node.comparators, strict=True):
            if isinstance(op, (ast.In, ast.NotIn)):
                if not isinstance(right, (ast.List, ast.Tuple, ast.Set)):
                    raise bad("'in' needs a literal list, e.g. source_dataset in ['amass', 'lafan1']")
                values = [_literal(v, bad) for v in right.elts]
                term = _expr(left, columns, text).isin(values)
                term = ~term if isinstance(op, ast.NotIn) else term
            elif type(op) in _COMPARE:
                term = _COMPARE[type(op)](_expr(left, columns, text), _expr(right, columns, text))
            else:
                raise bad(f"unsupported comparison {type(op).__name__}")
            out = term if out is None else out & term
            left = right
        return out
    if isinstance(node, ast.BinOp):
        if type(node.op) not in _ARITH:
            raise bad(f"unsupported operator {type(node.op).__name__}")
        return _ARITH[type(node.op)](_expr(node.left, columns, text), _expr(node.right, columns, text))
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "is_null" \
            and len(node.args) == 1:
        return _expr(node.args[0], columns, text).is_null()
    if isinstance(node, ast.Name):
        if node.id in ("True", "False"):
            return pc.scalar(node.id == "True")
        if node.id not in columns:
            raise bad(f"no column {node.id!r} (columns: {', '.join(sorted(columns))})")
        return pc.field(node.id)
    if isinstance(node, ast.Constant):
        return pc.scalar(_literal(node, bad))
    raise bad(f"unsupported syntax {type(node).__name__}")


def _literal(node: ast.AST, bad):
    if isinstance(node, ast.Constant) and isinstance(node.value, (str, int, float, bool)):
        return node.value
    raise bad("only string and number literals are allowed")


def query(table: pa.Table, where: str) -> pa.Table:
    """Rows of `table` matching the filter expression (see `parse_filter`)."""
    expr = parse_filter(where, table.column_names)
    try:
        return table.filter(expr)
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError, pa.ArrowTypeError) as e:
        raise HoloError(None, f"filter {where!r}: {e}") from None


def query_sql(table: pa.Table, sql: str) -> pa.Table:
    """Run SQL over the catalog (table name `catalog`) with DuckDB, when it is installed."""
    try:
        import duckdb
    except ImportError:
        raise HoloError(None, "SQL queries need DuckDB (pip install duckdb); or use a filter expression") \
            from None
    con = duckdb.connect()
    con.register("catalog", table)
    try:
        relation = con.sql(sql)  # a relation: DuckDB 2 dropped Arrow output from con.execute results
        if relation is None:
            raise HoloError(None, "SQL must be a query that returns rows (SELECT ...)")
        return relation.to_arrow_table()
    except duckdb.Error as e:
        raise HoloError(None, f"SQL error: {str(e).splitlines()[0]}") from None


@dataclass(frozen=True)
class ArtifactProblem:
    """An artifact that is not as recorded: `kind` is 'missing', 'changed', or 'unusable' (a record that
    cannot be checked against, `reason` says why)."""

    path: str
    kind: str
    expected_sha256: str
    actual_sha256: str | None
    clip_ids: tuple[str, ...]
    reason: str = ""

    def line(self) -> str:
        who = ", ".join(self.clip_ids[:3]) + (f" and {len(self.clip_ids) - 3} more" if len(self.clip_ids) > 3
                                              else "")
        what = {"missing": "missing", "unusable": self.reason}.get(self.kind) or \
            f"changed (sha256 {self.actual_sha256[:12]}…, recorded {self.expected_sha256[:12]}…)"
        return f"{self.path}: {what}" + (f" [{who}]" if who else "")


def artifact_columns(schema: pa.Schema) -> list[tuple[str, str]]:
    """(path column, sha256 column) pairs of a catalog's artifacts."""
    names = set(schema.names)
    out = []
    for f in schema:
        if not pa.types.is_string(f.type) or f.name.endswith(HASH_SUFFIX):
            continue
        stem = f.name.removesuffix("_path")
        for hcol in (f.name + HASH_SUFFIX, stem + HASH_SUFFIX):
            if hcol in names:
                out.append((f.name, hcol))
                break
    return out


def verify_catalog(path: str | os.PathLike, progress=None) -> tuple[int, list[ArtifactProblem]]:
    """Recompute the sha256 of every artifact the catalog lists (each file once).

    An artifact column is a string column `X` (e.g. `artifact_robot`) or `X_path` with a companion
    `X_sha256`. Relative paths are taken from the catalog's folder. Returns (number of files checked,
    problems); `progress(done, total)` is called per file.
    """
    path = Path(path)
    table = read_catalog(path)
    root = path.parent
    expected: dict[str, tuple[str, list[str]]] = {}
    ids = table.column("clip_id").to_pylist()
    for col, hcol in artifact_columns(table.schema):
        for clip, p, h in zip(ids, table.column(col).to_pylist(), table.column(hcol).to_pylist(), strict=True):
            if p is None:
                continue
            entry = expected.setdefault(p, (h, []))
            if entry[0] != h:
                raise HoloError(path, f"{p} is recorded with two different sha256 values")
            entry[1].append(clip)
    problems = []
    for n, (p, (h, clips)) in enumerate(sorted(expected.items())):
        f = Path(p) if Path(p).is_absolute() else root / p
        if not f.is_file():
            problems.append(ArtifactProblem(p, "missing", h, None, tuple(clips)))
        else:
            actual = sha256_file(f)
            if actual != h:
                problems.append(ArtifactProblem(p, "changed", h, actual, tuple(clips)))
        if progress:
            progress(n + 1, len(expected))
    return len(expected), problems


def verify_database(db_dir: str | os.PathLike, progress=None) \
        -> tuple[int, list[ArtifactProblem], tuple[str, ...]]:
    """Check every shard of a motion database against the size and sha256 its manifest records, or else the
    checksum sidecar `holo catalog verify --record` wrote (`holodata.pack.integrity`).

    Returns (number of shards hashed, problems, shards with no sha256 recorded anywhere: those of a database
    from HoloMotion's own packer, checked for presence only).
    """
    from holodata.pack.integrity import recorded_shards
    from holodata.pack.motiondb import read_manifest

    db_dir = Path(db_dir)
    manifest = read_manifest(db_dir)
    clips_of: dict[int, list[str]] = {}
    for key, c in manifest["clips"].items():
        clips_of.setdefault(int(c.get("shard", 0)), []).append(key)
    recorded, sidecar_problems = recorded_shards(db_dir, manifest)
    problems = [ArtifactProblem(str(p.relative_to(db_dir)), "unusable", "", None, (), why)
                for p, why in sidecar_problems]
    hashed, unrecorded = 0, []
    shards = manifest["hdf5_shards"]
    for i, s in enumerate(shards):
        f = db_dir / s["file"]
        h = recorded.get(s["file"], {}).get("sha256")
        clips = tuple(clips_of.get(i, ()))
        if not f.is_file():
            problems.append(ArtifactProblem(s["file"], "missing", h or "", None, clips))
        elif h:
            hashed += 1
            actual = sha256_file(f)
            if actual != h:
                problems.append(ArtifactProblem(s["file"], "changed", h, actual, clips))
        else:
            unrecorded.append(s["file"])
        if progress:
            progress(i + 1, len(shards))
    return hashed, problems, tuple(unrecorded)
