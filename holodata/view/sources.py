"""What `holo view PATH...` shows: each PATH becomes clips of the viewer's list.

- a HoloMotion NPZ: the robot clip, scored here (verdict, per-frame markers and plots);
- an eval rollout NPZ (`holo eval`'s `rollouts/<dataset>/<clip>.npz`: `ref_*` and `robot_*` arrays): the
  simulated robot, and the reference as a ghost;
- a HumanMotion NPZ: the human skeleton with its retarget targets; given with the robot clip retargeted from
  it (the same `source_sha256`), the two are one clip;
- a motion database (`holo pack` output: manifest.json): every clip, with the catalog's verdicts and human
  clips where a `holo run` catalog sits beside it;
- a `holo run` folder, or its catalog.parquet: every clip of the catalog (robot and human motion);
- a `holo eval` folder (summary.json, clips.parquet): every rollout it dumped, failures first.

Opening checks every PATH (a file that cannot be read is a one-line `HoloError`); a collection's clips are
read when picked. Nothing here needs torch: an eval folder is read from its Parquet table and NPZ dumps.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from holodata.catalog.clips import read_catalog
from holodata.core import rotations as rot
from holodata.core.errors import HoloError
from holodata.core.npzio import load_npz, read_json_array
from holodata.core.robot import RobotSpec
from holodata.formats.holonpz import motion_from_arrays
from holodata.formats.human import HumanMotion, is_human_npz, load_human
from holodata.formats.motion import RobotMotion
from holodata.pack.integrity import MANIFEST
from holodata.pack.motiondb import MotionDB
from holodata.render.viewer.clip import ClipEntry, ClipView
from holodata.report.run import CATALOG, clip_decision, clip_reasons, human_file, robot_file, worst_key
from holodata.score.scorer import Scorer
from holodata.view.frames import scored, verdict_lines
from holodata.view.human import human_layers

EVAL_SUMMARY, EVAL_CLIPS = "summary.json", "clips.parquet"
ROLLOUT_KEY = "robot_dof_pos"  # an eval dump holds the robot's states under `robot_*` beside the reference's


@dataclass(frozen=True)
class Opened:
    """The clips of every PATH, in order, and the ones to show first (`first`: indices into `entries`, tried in
    turn: a collection's clips worst first, so that a clip that failed in the pipeline does not keep the others
    from being shown)."""

    entries: list[ClipEntry]
    first: list[int]

    def load_first(self) -> tuple[int, ClipView]:
        """The first clip that loads, and its index; the first one's `HoloError` when none does."""
        error = None
        for i in self.first:
            try:
                return i, self.entries[i].load()
            except HoloError as e:
                error = error or e
        raise error


def _rank(decision: str, score: float | None, name: str) -> tuple:
    return worst_key({"decision": decision, "score": score, "clip_id": name})


def _value(score: float | None) -> str:
    return "–" if score is None or not math.isfinite(score) else f"{score:.2f}"


class Library:
    """Turns paths into clips; one scorer (and robot) for all of them."""

    def __init__(self, spec: RobotSpec, scorer: Scorer):
        self.spec = spec
        self.scorer = scorer

    # --- one clip ----------------------------------------------------------------------------------------
    def robot_view(self, name: str, motion: RobotMotion, summary: Sequence[str] = (), human: HumanMotion | None = None,
                   ghost: RobotMotion | None = None, file: str = "", known: tuple | None = None) -> ClipView:
        """A robot clip, scored here (`known`: the catalog's decision and score); with the human clip it was
        retargeted from, and a reference ghost."""
        score, over = scored(motion, self.scorer, file)
        lines = [*summary, *verdict_lines(score, known)]
        skeleton = targets = None
        if human is not None:
            skeleton, targets, notes = human_layers(human, self.spec, motion.metadata, motion.fps)
            lines += notes
            if len(skeleton.joint_pos_w) != motion.num_frames:
                lines.append(f"the human clip has {len(skeleton.joint_pos_w)} frames at the robot's rate, the robot "
                             f"{motion.num_frames}: its last frame is held")
        view = ClipView(name, motion.fps, motion.num_frames, robot_qpos=_qpos(motion),
                        ghost_qpos=None if ghost is None else _qpos(ghost), skeleton=skeleton, targets=targets,
                        overlays=over, summary=tuple(lines))
        return view

    def human_view(self, name: str, human: HumanMotion, summary: Sequence[str] = ()) -> ClipView:
        """A human clip without a robot: its skeleton and retarget targets."""
        skeleton, targets, notes = human_layers(human, self.spec)
        return ClipView(name, skeleton.fps, len(skeleton.joint_pos_w), skeleton=skeleton, targets=targets,
                        summary=(*summary, "human clip only: no robot clip given", *notes))

    # --- files -------------------------------------------------------------------------------------------
    def files(self, paths: Sequence[Path]) -> list[ClipEntry]:
        """Entries of NPZ files given one by one: a human clip and the robot clip retargeted from it pair up."""
        humans, robots, rollouts = {}, [], []
        for path in paths:
            if is_human_npz(path):
                humans[path] = load_human(path)
            else:
                arrays = load_npz(path)
                (rollouts if ROLLOUT_KEY in arrays else robots).append((path, arrays))
        by_source = {h.metadata.get("source_sha256"): p for p, h in humans.items()}
        entries, paired = [], set()
        for path, arrays in robots:
            motion = motion_from_arrays(path, arrays, self.spec)
            twin = by_source.get(motion.metadata.get("source_sha256"))
            if twin is not None:
                paired.add(twin)
            score = self.scorer.score_motion(motion.replace(bodies=None), str(path))
            entries.append(ClipEntry(path.stem, score.decision, "; ".join(score.reasons), _value(score.score),
                                     _rank(score.decision, score.score, path.stem),
                                     lambda path=path, twin=twin: self._robot_file(path, twin)))
        for path, arrays in rollouts:
            entries.append(self._rollout_entry(path, arrays, path.stem))
        for path, human in humans.items():
            if path not in paired:
                score = self.scorer.score_motion(human, str(path))
                entries.append(ClipEntry(path.stem, score.decision, "; ".join(score.reasons), _value(score.score),
                                         _rank(score.decision, score.score, path.stem),
                                         lambda path=path: self.human_view(path.stem, load_human(path))))
        return entries

    def _robot_file(self, path: Path, human: Path | None) -> ClipView:
        motion = motion_from_arrays(path, load_npz(path), self.spec).replace(bodies=None)
        summary = [f"robot clip {path.name}" + ("" if human is None else f", retargeted from {human.name}")]
        return self.robot_view(path.stem, motion, summary, None if human is None else load_human(human),
                               file=str(path))

    def _rollout_entry(self, path: Path, arrays: dict, name: str) -> ClipEntry:
        ev = read_json_array(path, arrays["metadata"]).get("eval") or {}
        return _outcome_entry(name, ev.get("success"), ev.get("failure_frame"), str(ev.get("policy", "–")), None,
                              lambda: self.rollout_view(path, name))

    def rollout_view(self, path: Path, name: str) -> ClipView:
        """An eval dump: the simulated robot (scored here), the reference as its ghost."""
        arrays = load_npz(path)
        ref = motion_from_arrays(path, arrays, self.spec)
        robot = motion_from_arrays(path, arrays, self.spec, prefix="robot").replace(bodies=None)
        ev = read_json_array(path, arrays["metadata"]).get("eval") or {}
        if ev.get("success") is None:
            outcome = "eval rollout"
        elif ev["success"]:
            outcome = "tracked the whole clip"
        else:
            frame = ev.get("failure_frame")
            outcome = f"failed at frame {frame} ({frame / robot.fps:.2f} s)" if frame is not None else "failed"
        head = f"eval of **{ev.get('policy', '?')}**: {outcome}; the reference is the translucent ghost"
        return self.robot_view(name, robot, [head, "the robot's simulated motion, scored here:"], ghost=ref,
                               file=str(path))

    # --- collections -------------------------------------------------------------------------------------
    def catalog(self, path: Path) -> list[ClipEntry]:
        """Every clip of a `holo run` catalog; artifact paths are relative to its folder."""
        rows = read_catalog(path).to_pylist()
        return [self._catalog_entry(path.parent, r) for r in rows]

    def _catalog_entry(self, folder: Path, r: dict, db: MotionDB | None = None) -> ClipEntry:
        decision = clip_decision(r)
        return ClipEntry(r["clip_id"], decision, clip_reasons(r), _value(r.get("score")), worst_key(r),
                         lambda: self.catalog_view(folder, r, db))

    def catalog_view(self, folder: Path, r: dict, db: MotionDB | None = None) -> ClipView:
        """A catalog row's clip: its robot motion (from the database when given, else its file) and its human
        motion where it has one, scored here beside the catalog's verdict."""
        name = r["clip_id"]
        known = (clip_decision(r), r.get("score"))
        verdict = f"catalog: **{known[0]}**, {_value(known[1])}" + (f" — {clip_reasons(r)}" if clip_reasons(r) else "")
        hf = human_file(r)
        human = load_human(folder / hf) if hf and (folder / hf).is_file() else None
        rf = robot_file(r)
        if db is not None:
            motion = db.clip(name)
        elif rf and (folder / rf).is_file():
            motion = motion_from_arrays(folder / rf, load_npz(folder / rf), self.spec).replace(bodies=None)
        elif human is not None:
            return self.human_view(name, human, (verdict,))
        else:
            raise HoloError(folder / CATALOG, f"clip {name!r} has no robot or human motion to show "
                                              f"({clip_reasons(r) or 'no artifact recorded'})")
        return self.robot_view(name, motion, (), human, known=known)

    def database(self, path: Path) -> list[ClipEntry]:
        """Every clip of a motion database, with the verdicts of the `holo run` catalog beside it, if any."""
        db = MotionDB(path, self.spec)
        beside = path.parent / CATALOG
        rows = {r["clip_id"]: r for r in read_catalog(beside).to_pylist()} if beside.is_file() else {}
        entries = []
        for c in db.clips:
            r = rows.get(c.motion_key)
            if r is not None:
                entries.append(self._catalog_entry(beside.parent, r, db))
            else:
                entries.append(ClipEntry(c.motion_key, "–", "", "–", (9, 0.0, c.motion_key),
                                         lambda key=c.motion_key: self._db_view(db, key)))
        return entries

    def _db_view(self, db: MotionDB, key: str) -> ClipView:
        info = db.clip_info(key)
        return self.robot_view(key, db.clip(key), (f"clip {info.index + 1} of {db.num_clips} in {db.path.name}, "
                                                   f"source {info.source}",))

    def eval_folder(self, path: Path) -> list[ClipEntry]:
        """Every clip of a `holo eval` folder that has a rollout dump."""
        try:
            policy = json.loads((path / EVAL_SUMMARY).read_text()).get("policy", "?")
            rows = pq.read_table(path / EVAL_CLIPS).to_pylist()
        except (OSError, UnicodeDecodeError, ValueError, pa.ArrowInvalid) as e:
            raise HoloError(path, f"not a readable holo eval folder ({' '.join(str(e).split())})") from None
        entries = []
        for r in rows:
            if not r.get("rollout"):
                continue
            entries.append(self._eval_entry(path, r, f"{r['dataset']}/{r['clip']}", policy))
        if not entries and rows:
            raise HoloError(path, "no clip of this eval has a rollout dump (rollouts/) to show")
        return entries

    def _eval_entry(self, folder: Path, r: dict, name: str, policy: str) -> ClipEntry:
        mpkpe = r.get("mpkpe_mm")
        value = f"{mpkpe:.0f} mm" if mpkpe is not None and math.isfinite(mpkpe) else policy  # the clip's MPKPE
        return _outcome_entry(name, r.get("success"), r.get("failure_frame"), value, mpkpe,
                              lambda: self.rollout_view(folder / r["rollout"], name))


def _outcome_entry(name: str, success: bool | None, failure: int | None, value: str, mpkpe: float | None,
                   load) -> ClipEntry:
    """An eval rollout's entry: failures first, then by descending MPKPE."""
    decision = "–" if success is None else ("success" if success else "failure")
    reasons = "" if success or failure is None else f"fails at frame {failure}"
    finite = mpkpe is not None and math.isfinite(mpkpe)
    return ClipEntry(name, decision, reasons, value, (bool(success), -(mpkpe if finite else 0.0), name), load)


def _qpos(motion: RobotMotion):
    """The clip's qpos (T, 36) with unit root quaternions, as MuJoCo poses it."""
    q = motion.qpos()
    q[:, 3:7] = rot.quat_normalize(q[:, 3:7])
    return q


def kind(path: Path) -> str:
    """What a PATH is: npz, catalog, database, run or eval (a one-line `HoloError` when none)."""
    if path.is_dir():
        if (path / MANIFEST).is_file():
            return "database"
        if (path / CATALOG).is_file():
            return "run"
        if (path / EVAL_SUMMARY).is_file() and (path / EVAL_CLIPS).is_file():
            return "eval"
        raise HoloError(path, f"neither a motion database ({MANIFEST}), a holo run folder ({CATALOG}) nor a holo "
                              f"eval folder ({EVAL_SUMMARY}, {EVAL_CLIPS})")
    if not path.exists():
        raise HoloError(path, "not found")
    if path.suffix.lower() == ".npz":
        return "npz"
    if path.suffix.lower() == ".parquet":
        return "catalog"
    raise HoloError(path, "not a clip (.npz), a catalog (.parquet) or a folder")


def open_paths(paths: Sequence[str | os.PathLike], library: Library, clip: str | None = None) -> Opened:
    """The clips of `paths` and the one to show first: the clip named `clip`, else the first file's, else the
    first collection's worst clip."""
    paths = [Path(p) for p in paths]
    kinds = [kind(p) for p in paths]
    entries: list[ClipEntry] = []
    first = None
    files = [p for p, k in zip(paths, kinds, strict=True) if k == "npz"]
    if files:
        entries += library.files(files)
        first = [0]
    for path, k in zip(paths, kinds, strict=True):
        if k == "npz":
            continue
        found = {"catalog": library.catalog, "run": lambda p: library.catalog(p / CATALOG),
                 "database": library.database, "eval": library.eval_folder}[k](path)
        if not found:
            raise HoloError(path, "holds no clips")
        if first is None:
            first = [len(entries) + i for i in sorted(range(len(found)), key=lambda i: (found[i].rank, found[i].name))]
        entries += found
    if clip is not None:
        named = [i for i, e in enumerate(entries) if e.name == clip]
        if not named:
            raise HoloError(None, f"--clip {clip!r}: no clip of that name among the {len(entries)} given")
        first = named[:1]
    return Opened(entries, first)
