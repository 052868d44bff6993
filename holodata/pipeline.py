"""`holo run`: the staged, resumable pipeline import → retarget → validate → score → pack → catalog.

Per clip, each stage writes one artifact under the run folder and its entry in the clip's one stamp file
(`holodata.core.stamps`); a stage is skipped when its entry matches its inputs' sha256, its parameters and its
code version. Clips run
in worker processes (`executor = "local"`) or as Ray tasks (`executor = "ray"`, `holodata.core.raypool`) on the
same stage functions and stamps; the database and the catalog are built at the end from the stamped artifacts, so a
run killed at any point (even `kill -9`) is finished by running it again, with the same result.

At corpus scale the driver (this process) must not become the bottleneck nor hold the corpus: each clip's
worker also reads its reports and says whether the clip is packed, its frame count and its NPZ's sha256 (known
from its stamps), so the driver reads no clip file; the database's shards are written by the same workers in
parallel; the catalog is written in batches of rows.

Layout of a run folder:

    human/<clip>.npz           canonical human motion (human sources only)
    robot/<clip>.npz           HoloMotion NPZ at 50 fps (retargeted, or converted from a robot format)
    reports/<clip>.validate.json, reports/<clip>.score.json
    stamps/<clip>.json         the clip's stamps: one entry per stage (holodata.core.stamps.ClipStamps)
    db/                        the packed HDF5 database (accepted, valid clips)
    catalog.parquet            one row per clip: provenance, scores, decision, artifacts and hashes
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from holodata.core.config import dataclass_from_dict, read_toml
from holodata.core.errors import HoloError, error_line
from holodata.core.files import sha256_file, write_text_atomic
from holodata.core.inputs import expand_inputs
from holodata.core.stamps import ClipStamps, StageKey, code_version
from holodata.core.workers import per_process, run_jobs

if TYPE_CHECKING:
    from holodata.core.raypool import RayPool

ROBOT_SUFFIXES = (".csv", ".pkl")
HUMAN_SUFFIXES = (".bvh",)
INPUT_SUFFIXES = (".npz", ".csv", ".bvh", ".pkl")
EXECUTORS = ("local", "ray")
# The code each stage's output depends on: editing one of these modules redoes that stage.
STAGE_CODE = {
    "import": ("holodata.ingest.importer", "holodata.formats.smpl", "holodata.formats.bvh", "holodata.formats.human"),
    "retarget": ("holodata.retarget", "holodata.formats.human", "holodata.core.contacts", "holodata.formats.motion"),
    "convert": ("holodata.ingest.convert", "holodata.formats.peers"),
    "validate": ("holodata.validate", "holodata.core.contacts"),
    "score": ("holodata.score.scorer", "holodata.score.dynamics"),
}


@dataclass(frozen=True)
class Source:
    """One corpus component: where its files are and what they are (name is the catalog's dataset)."""

    name: str
    paths: tuple[str, ...]
    dataset: str = ""
    licence: str = "unknown"
    format: str = "auto"
    body_model: str | None = None

    @property
    def dataset_name(self) -> str:
        return self.dataset or self.name


@dataclass(frozen=True)
class PipelineConfig:
    """Everything a run depends on. Paths are relative to the config file's folder when loaded from TOML.

    executor: "local" (`workers` processes on this machine) or "ray" (Ray tasks; `address` None starts a local
    Ray instance of `workers` CPUs, "auto" or "ray://host:port" joins a running cluster). Neither changes
    any output: the database and catalog are the same bytes either way.
    """

    out: Path
    sources: tuple[Source, ...]
    workers: int = 1
    executor: str = "local"
    address: str | None = None
    import_fps: float | None = None
    retarget_config: str | None = None
    strict_validate: bool = False
    score_config: str | None = None
    shard_size: str = "1GB"
    compression: str = "lzf"
    with_bodies: bool = True
    pack_decisions: tuple[str, ...] = ("accept", "warn")

    def __post_init__(self):
        if self.executor not in EXECUTORS:
            raise HoloError(None, f"executor must be one of {', '.join(EXECUTORS)}, got {self.executor!r}")


def load_pipeline(path: str | os.PathLike) -> PipelineConfig:
    """Read a pipeline TOML (keys mirror `PipelineConfig`; `[[sources]]` tables mirror `Source`, whose `paths`
    may be one string); paths are taken relative to the file's folder."""
    path = Path(path)
    doc = read_toml(path)
    base = path.parent
    sources = doc.pop("sources", [])
    if not sources:
        raise HoloError(path, "no [[sources]] given")
    for s in sources:
        if isinstance(s, dict) and "paths" in s:
            s["paths"] = [str(base / p) for p in ([s["paths"]] if isinstance(s["paths"], str) else s["paths"])]
    for key in ("retarget_config", "score_config"):
        if doc.get(key):
            doc[key] = str(base / doc[key])
    doc.update(out=base / doc.get("out", "out"), sources=sources)
    return dataclass_from_dict(PipelineConfig, doc, path=path)


@dataclass(frozen=True)
class ClipJob:
    clip_id: str
    source: Source
    path: Path


@dataclass(slots=True)
class ClipOutcome:
    """One clip's run. not_packed: why the clip stays out of the database (None: it goes in); robot_sha256 and
    frames: its HoloMotion NPZ's, for the pack."""

    clip_id: str
    source: str
    file: str
    ok: bool = True
    error: str | None = None
    stages_run: list[str] = field(default_factory=list)
    artifacts: dict[str, str] = field(default_factory=dict)
    not_packed: str | None = None
    robot_sha256: str | None = None
    frames: int | None = None


def collect_jobs(config: PipelineConfig) -> list[ClipJob]:
    """Every input file of every source, with a run-unique clip id `<source>__<stem>`."""
    jobs, seen = [], set()
    for src in config.sources:
        for path in expand_inputs(list(src.paths), INPUT_SUFFIXES):
            clip_id = f"{src.name}__{path.stem}"
            n = 1
            while clip_id in seen:
                n += 1
                clip_id = f"{src.name}__{path.stem}_{n}"
            seen.add(clip_id)
            jobs.append(ClipJob(clip_id, src, path))
    return jobs


def clip_kind(path: Path) -> str:
    """'human' for AMASS / BVH / canonical human NPZ, 'robot' for Unitree CSV, GMR, mjlab or HoloMotion NPZ."""
    suffix = path.suffix.lower()
    if suffix in HUMAN_SUFFIXES:
        return "human"
    if suffix in ROBOT_SUFFIXES:
        return "robot"
    from holodata.core.npzio import npz_keys

    keys = set(npz_keys(path))
    return "robot" if keys & {"ref_dof_pos", "joint_pos"} else "human"


def stamps_of(config: PipelineConfig, clip_id: str) -> ClipStamps:
    return ClipStamps(config.out / "stamps" / f"{clip_id}.json", config.out)


def _stage(name: str, out: Path, params: dict, inputs: list[Path], make: Callable[[Path], None],
           outcome: ClipOutcome, stamps: ClipStamps) -> Path:
    """Run `make(out)` unless `out` is fresh for these inputs, parameters and `STAGE_CODE[name]`; stamp it."""
    key = StageKey(name, code_version(*STAGE_CODE[name]), params, tuple(stamps.sha256(p) for p in inputs))
    if not stamps.is_fresh(out, key):
        make(out)
        stamps.record(out, key)
        outcome.stages_run.append(name)
    outcome.artifacts[name] = str(out)
    return out


def run_clip(job: ClipJob, config: PipelineConfig) -> ClipOutcome:
    """All per-clip stages of one input; a failure is recorded in the outcome, never raised."""
    out = config.out
    outcome = ClipOutcome(job.clip_id, job.source.dataset_name, str(job.path))
    try:
        stamps = stamps_of(config, job.clip_id)
        stage = functools.partial(_stage, outcome=outcome, stamps=stamps)
        robot_npz = out / "robot" / f"{job.clip_id}.npz"
        if clip_kind(job.path) == "human":
            human_npz = stage("import", out / "human" / f"{job.clip_id}.npz",
                              {"format": job.source.format, "fps": config.import_fps,
                               "body_model": job.source.body_model},
                              [job.path], lambda p: _import(job, config, p))
            stage("retarget", robot_npz, {"config": _file_digest(config.retarget_config), **_provenance(job)},
                  [human_npz], lambda p: _retarget(job, human_npz, config, p))
        else:
            stage("convert", robot_npz, {"format": job.source.format, **_provenance(job)}, [job.path],
                  lambda p: _convert(job, p))
        stage("validate", out / "reports" / f"{job.clip_id}.validate.json", {"strict": config.strict_validate},
              [robot_npz], lambda p: _validate(robot_npz, config, p))
        stage("score", out / "reports" / f"{job.clip_id}.score.json", {"config": _file_digest(config.score_config)},
              [robot_npz], lambda p: _score(robot_npz, config, p))
        report = json.loads(Path(outcome.artifacts["validate"]).read_text())
        outcome.not_packed = _not_packed(report, json.loads(Path(outcome.artifacts["score"]).read_text()), config)
        outcome.robot_sha256 = stamps.sha256(robot_npz)
        outcome.frames = int(report["metrics"]["frames"]) if outcome.not_packed is None else None
    except Exception as e:  # one bad clip must not stop the corpus
        outcome.ok, outcome.error = False, error_line(e)
        outcome.not_packed = f"failed: {outcome.error}"
    return outcome


def _not_packed(report: dict, score: dict, config: PipelineConfig) -> str | None:
    """Why a clip with these validate and score reports stays out of the database, or None."""
    if not report["ok"]:
        return "invalid: " + "; ".join(report["errors"])
    if score["decision"] not in config.pack_decisions:
        return f"{score['decision']}: " + "; ".join(score["reasons"])
    return None


def _import(job: ClipJob, config: PipelineConfig, out: Path) -> None:
    from holodata.formats.human import save_human
    from holodata.ingest.importer import import_file

    save_human(import_file(job.path, fmt=job.source.format, body_model=job.source.body_model,
                           fps=config.import_fps), out)


def _provenance(job: ClipJob) -> dict[str, str]:
    """The source's dataset and licence, as every robot clip's metadata carries them: the database's
    per-clip source (the report's hybrid mix, eval's per-dataset tables) comes from there."""
    from holodata.pack.motiondb import LICENCE_KEY, SOURCE_KEY

    return {SOURCE_KEY: job.source.dataset_name, LICENCE_KEY: job.source.licence}


def _retarget(job: ClipJob, human_npz: Path, config: PipelineConfig, out: Path) -> None:
    from holodata.formats.holonpz import write_holomotion_npz
    from holodata.formats.human import load_human
    from holodata.retarget.clip import retarget

    motion = retarget(load_human(human_npz), config.retarget_config).motion
    write_holomotion_npz(out, motion.replace(metadata={**motion.metadata, **_provenance(job)}))


def _convert(job: ClipJob, out: Path) -> None:
    from holodata.formats.holonpz import write_holomotion_npz
    from holodata.ingest.convert import convert_file

    motion = convert_file(job.path, fmt=job.source.format)
    write_holomotion_npz(out, motion.replace(metadata={**motion.metadata, **_provenance(job)}))


def _validate(robot_npz: Path, config: PipelineConfig, out: Path) -> None:
    report = _validator(config.strict_validate).validate_file(robot_npz)
    write_text_atomic(out, json.dumps(report.as_dict(), sort_keys=True, default=float))


def _score(robot_npz: Path, config: PipelineConfig, out: Path) -> None:
    result = _scorer(config.score_config).score_file(robot_npz)
    write_text_atomic(out, json.dumps(result.as_dict(), sort_keys=True, default=float))


# Building the MuJoCo and pinocchio models takes ~0.3 s: once per worker process, not once per clip.
@per_process(maxsize=2)
def _validator(strict: bool):
    from holodata.validate import ValidateConfig, Validator

    return Validator(config=ValidateConfig(strict=strict))


@per_process(maxsize=2)
def _scorer(score_config: str | None):
    from holodata.score.scorer import ScoreConfig, Scorer

    return Scorer(config=ScoreConfig.from_toml(score_config) if score_config else ScoreConfig())


def _file_digest(path: str | None) -> str | None:
    return sha256_file(path) if path else None


@dataclass
class ClipCounts:
    """Clips finished so far (`done`, whatever their result), of which `failed` failed and `fresh` had nothing to
    do (every stage skipped: its stamps matched). What a progress display shows beside the count and ETA."""

    done: int = 0
    failed: int = 0
    fresh: int = 0

    def add(self, outcome: ClipOutcome) -> ClipCounts:
        self.done += 1
        self.failed += not outcome.ok
        self.fresh += outcome.ok and not outcome.stages_run
        return self


@dataclass
class RunSummary:
    """db: the packed database, None when no clip was packed (then none was written)."""

    outcomes: list[ClipOutcome]
    packed: list[str]
    not_packed: dict[str, str]
    db: Path | None
    catalog: Path

    @property
    def failed(self) -> list[ClipOutcome]:
        return [o for o in self.outcomes if not o.ok]

    @property
    def counts(self) -> ClipCounts:
        counts = ClipCounts()
        for o in self.outcomes:
            counts.add(o)
        return counts


def run_pipeline(config: PipelineConfig, on_clip: Callable[[ClipOutcome], None] | None = None) -> RunSummary:
    """Run every stage over the corpus; `on_clip` is called as each clip finishes (for progress)."""
    workers = _executor(config)
    jobs = collect_jobs(config)
    if not jobs:
        raise HoloError(None, "the pipeline's sources hold no input files")
    from holodata.core.robot import resolve_robot_xml

    resolve_robot_xml()  # a robot model that cannot be had fails the run once, not every clip
    config.out.mkdir(parents=True, exist_ok=True)

    def outcome(i: int, result: ClipOutcome | None, error: str | None) -> ClipOutcome:
        # run_clip records its own failures; an error here is a worker that died (e.g. killed for memory).
        job = jobs[i]
        return result or ClipOutcome(job.clip_id, job.source.dataset_name, str(job.path), ok=False, error=error,
                                     not_packed=f"failed: {error}")

    with _session(workers):
        done = run_jobs(functools.partial(run_clip, config=config), jobs, workers,
                        on_done=None if on_clip is None else lambda i, r, e: on_clip(outcome(i, r, e)))
        outcomes = [outcome(i, r, e) for i, (r, e) in enumerate(done)]
        not_packed = {o.clip_id: o.not_packed for o in outcomes if o.not_packed is not None}
        packable = [o for o in outcomes if o.not_packed is None]
        db = config.out / "db"
        shards: dict[str, tuple[str, str]] = {}
        if packable:
            from holodata.pack.writer import KnownInput, pack

            robot = config.out / "robot"
            result = pack([robot / f"{o.clip_id}.npz" for o in packable], db, shard_size=config.shard_size,
                          compression=config.compression, with_bodies=config.with_bodies, validate=False,
                          known={robot / f"{o.clip_id}.npz": KnownInput(o.robot_sha256, o.frames) for o in packable},
                          workers=workers)
            for rej in result.rejected:
                not_packed[Path(rej.file).stem] = rej.reason
            where = {s["file"]: (str(db / s["file"]), s["sha256"]) for s in result.shards}  # one pair per shard
            shards = {c.motion_key: where[c.shard_file] for c in result.clips}
    catalog = config.out / "catalog.parquet"
    write_run_catalog(outcomes, jobs, config, shards, catalog)
    packed = [o.clip_id for o in packable if o.clip_id not in not_packed]
    return RunSummary(outcomes, packed, not_packed, db if packed else None, catalog)


def _session(workers: int | RayPool) -> contextlib.AbstractContextManager:
    """One Ray connection for all of a run's batches (clips, then shards), where the executor is Ray."""
    return contextlib.nullcontext() if isinstance(workers, int) else workers.session()


def _executor(config: PipelineConfig) -> int | RayPool:
    """The local worker count, or a `RayPool` (whose absence of Ray fails the run here, before any work)."""
    if config.executor == "local":
        return config.workers
    from holodata.core.raypool import RayPool, require_ray

    require_ray()
    return RayPool(config.address, num_cpus=config.workers, shared=config.out)


def write_run_catalog(outcomes: Iterable[ClipOutcome], jobs: list[ClipJob], config: PipelineConfig,
                      packed: dict[str, tuple[str, str]], path: Path) -> Path:
    """One catalog row per clip from the stamped artifacts, streamed: each clip's reports and stamps are read
    when its row is made, and rows go to the catalog in batches (`write_catalog`), never all in memory.

    `packed` maps clip id → (shard path, shard sha256) for the clips in the database. Hashes come from the
    stamps, so an interrupted-and-resumed run catalogues exactly what an uninterrupted one does.
    """
    from holodata.catalog.clips import write_catalog

    by_id = {j.clip_id: j for j in jobs}
    retarget_config = _file_digest(config.retarget_config)
    write_catalog((_catalog_row(o, by_id[o.clip_id], config, packed, retarget_config, path.parent)
                   for o in outcomes), path)
    return path


def _catalog_row(o: ClipOutcome, job: ClipJob, config: PipelineConfig, packed: dict[str, tuple[str, str]],
                 retarget_config: str | None, root: Path) -> dict:
    from holodata.catalog.clips import clip_row

    entries = stamps_of(config, o.clip_id).entries
    stamps = {stage: entries[stage] for stage in o.artifacts}
    artifacts = dict(o.artifacts)
    hashes = {stage: st["sha256"] for stage, st in stamps.items()}
    if o.clip_id in packed:
        artifacts["db_shard"], hashes["db_shard"] = packed[o.clip_id]
    score = json.loads(Path(o.artifacts["score"]).read_text()) if "score" in o.artifacts else {}
    report = json.loads(Path(o.artifacts["validate"]).read_text()) if "validate" in o.artifacts else {}
    named = {k: v for k, v in score.items() if k not in ("file", "decision", "reasons", "score")}
    extra = {"ok": o.ok, "error": o.error, "valid": report.get("ok"),
             "validate_errors": "; ".join(report.get("errors", []))}
    extra.update({f"code_version_{stage}": st["code"] for stage, st in stamps.items()})
    # The first stage hashed the source file this run: the driver need not read it again.
    first = stamps.get("import") or stamps.get("convert")
    return clip_row(
        clip_id=o.clip_id, source_dataset=job.source.dataset_name, licence=job.source.licence,
        source_file=job.path, source_sha256=first["inputs"][0] if first else None,
        importer="retarget" if "retarget" in o.artifacts else "convert",
        importer_params={"format": job.source.format, "fps": config.import_fps, "body_model": job.source.body_model},
        retarget_config=retarget_config, num_frames=named.get("frames"),
        fps=50.0 if named else None, decision=score.get("decision"), score=score.get("score"), scores=named,
        reasons=score.get("reasons", ()), accepted=o.clip_id in packed, artifacts=artifacts,
        artifact_sha256=hashes, extra=extra, code=stamps.get("score", {}).get("code"), root=root)
