"""Retargeting on real clips: clean (validator), faithful (key-body error, still feet, facing), deterministic,
resumable; bad input fails with one clear error and writes nothing; the pure helpers do what they say."""

import dataclasses
import json
import os
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.app import app
from holodata.core import rotations as rot
from holodata.core.contacts import ContactChecker
from holodata.core.errors import HoloError
from holodata.core.robot import g1
from holodata.formats.holonpz import read_holomotion_npz
from holodata.formats.human import HumanMotion, resample, save_human, trim
from holodata.ingest.importer import import_file
from holodata.retarget.clip import drop_reference_frames, retarget, retarget_file, retarget_files, track_targets
from holodata.retarget.config import CONFIG_DIR, ContactSettings, check_config, config_path_for, load_config
from holodata.retarget.rest import align_quat
from holodata.retarget.solver import Retargeter
from holodata.retarget.targets import _dead_band, build_targets, detect_contacts, plant_feet
from holodata.validate import Validator
from tests.conftest import SHARED_DATA, requires_shared

AMASS = ["amass_smplh_female_500f.npz", "accad_a1_stand_smplh.npz",
         "accad_c17_run_change_direction_smplx_stageii.npz"]
CLIPS = [SHARED_DATA / "amass" / f for f in AMASS] + [SHARED_DATA / "bvh" / "cmu_01_01.bvh"]
STAND = SHARED_DATA / "amass" / "accad_a1_stand_smplh.npz"
RUN = SHARED_DATA / "amass" / "accad_c17_run_change_direction_smplx_stageii.npz"


def quiet_import(path, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return import_file(path, **kw)


@pytest.fixture(scope="module")
def retargeted(tmp_path_factory):
    """Every real clip retargeted once, whole: {clip name: (summary row, output path)}."""
    out = tmp_path_factory.mktemp("robot")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rows = {c.name: retarget_file(c, out) for c in CLIPS if c.is_file()}
    return {name: (row, Path(row["out"])) for name, row in rows.items()}


@requires_shared
@pytest.mark.parametrize("clip", [c.name for c in CLIPS])
def test_real_clip_passes_validation_clean(retargeted, clip):
    row, out = retargeted[clip]
    report = Validator(g1()).validate_file(out)
    assert report.ok, report.errors
    m = report.metrics
    assert m["limit_violation_frames"] == 0
    assert m["max_penetration_m"] <= 0.01
    assert m["self_collision_frames"] == 0
    assert row["limit_violations"] == 0 and row["self_collision_frames"] == 0
    motion = read_holomotion_npz(out)
    assert motion.fps == 50.0
    # The joint speed limit holds per frame (not per solve): no joint outruns it between two frames.
    speed = np.abs(np.diff(motion.dof_pos, axis=0)).max() * motion.fps
    assert speed <= load_config(config_path_for("smpl")).ik.max_joint_speed + 1e-4  # float32 storage


@requires_shared
@pytest.mark.parametrize("clip", AMASS)
def test_amass_key_body_error_within_50mm(retargeted, clip):
    row, out = retargeted[clip]
    assert row["mean_err_mm"] <= 50.0
    rep = read_holomotion_npz(out).metadata["retarget"]
    # Every HoloMotion key body is measured, not a convenient subset.
    assert rep["key_bodies"] == list(g1().key_bodies)


@requires_shared
def test_standing_feet_stay_put_on_the_floor(retargeted):
    motion = read_holomotion_npz(retargeted[STAND.name][1])
    spec = g1()
    feet = motion.bodies.body_pos_w[:, spec.body_indices(spec.foot_bodies)]
    moved = np.linalg.norm(feet - feet[:1], axis=-1).max()
    assert moved <= 0.02
    rep = motion.metadata["retarget"]
    assert min(rep["contact_frames"]) > 0.9 * rep["frames"]  # the human stands: both feet planted throughout
    assert rep["contact_height_max_mm"] <= 5.0


@requires_shared
def test_robot_faces_where_the_human_faces():
    """Rest-pose offsets are derived, not guessed: the pelvis heading follows the human through a run that
    changes direction."""
    human = quiet_import(RUN, fps=50.0)
    result = retarget(human)
    yaw_h = rot.quat_yaw(human.joint_quat_w[: result.motion.num_frames, 0])
    yaw_r = rot.quat_yaw(result.motion.root_quat_w)
    diff = np.abs(np.angle(np.exp(1j * (yaw_r - yaw_h))))
    assert np.degrees(diff).mean() < 10.0


@requires_shared
def test_wrists_follow_the_hands_turn():
    """The wrist links track the human hands' orientation, not only their position (untracked, the mean
    error was 43°)."""
    result = retarget(trim(quiet_import(RUN), 0.0, 2.0))
    spec = g1()
    names = ["left_wrist_yaw_link", "right_wrist_yaw_link"]
    got = result.motion.with_bodies(spec).bodies.body_quat_w[:, spec.body_indices(names)]
    want = result.targets.quat[:, [result.targets.bodies.index(n) for n in names]]
    assert np.degrees(rot.quat_angle_between(got, want)).mean() < 20.0


@requires_shared
def test_no_more_jitter_than_the_gmr_style_loop():
    """holo's key bodies move no more jerkily than GMR's two-stage IK on the same targets (the retarget
    benchmark's baseline, run as a user runs it), although holo also plants the feet."""
    repo = Path(__file__).resolve().parents[1]
    run = subprocess.run([sys.executable, str(repo / "benchmarks" / "bench_retarget.py"), "--clip", str(RUN),
                          "--repeats", "1", "--json"], env={**os.environ, "PYTHONPATH": str(repo)},
                         capture_output=True, text=True, timeout=300, check=True)
    result = json.loads(run.stdout.splitlines()[-1])
    assert result["holo"]["jerk_mean"] <= result["baseline"]["jerk_mean"]


@requires_shared
def test_retargeting_is_deterministic():
    human = trim(quiet_import(RUN), 0.0, 1.0)
    a = retarget(human).motion
    b = retarget(human, load_config(config_path_for("smpl"))).motion  # a fresh Retargeter, not the cached one
    assert np.array_equal(a.qpos(), b.qpos())


def test_the_same_clip_gives_the_same_bytes_and_timings_stay_out_of_the_file(tmp_path):
    from holodata.demo import write_demo_amass

    src = write_demo_amass(tmp_path / "walk.npz", seconds=1.0, stand_seconds=0.2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the template-skeleton warning
        rows = [retarget_file(src, tmp_path / name, resume=False) for name in ("a", "b")]
    a, b = (Path(r["out"]).read_bytes() for r in rows)
    assert a == b
    assert all(r["ik_frames_per_s"] > 0 and r["seconds"] > 0 for r in rows)  # timings are reported, not stored
    report = read_holomotion_npz(rows[0]["out"]).metadata["retarget"]
    assert not {"ik_seconds", "frames_per_s", "seconds"} & set(report)


@requires_shared
def test_sunken_human_never_sinks_the_robot():
    """A human 8 cm under the floor (a bad ground offset) still gives a robot on top of it."""
    human = trim(quiet_import(RUN), 0.0, 1.5)
    sunk = dataclasses.replace(human, joint_pos_w=human.joint_pos_w - [0.0, 0.0, 0.08])
    result = retarget(sunk)
    assert result.report["max_penetration_m"] <= 0.01


@requires_shared
def test_a_lunge_from_a_t_pose_never_self_collides():
    """CMU's reference T-pose kept as frame 0: the arms must swing down fast, which no limit linearisation
    sees coming; the per-frame check still keeps every pair apart."""
    human = resample(trim(quiet_import(SHARED_DATA / "bvh" / "cmu_01_01.bvh"), 0.0, 1.0), 50.0)
    cfg = load_config(config_path_for("cmu"))
    retargeter = Retargeter(cfg)
    targets = build_targets(human, cfg, retargeter.rest)
    qpos, _ = retargeter.solve(plant_feet(targets, human, cfg, retargeter.rest), 50.0)
    assert not ContactChecker(retargeter.spec).scan(qpos).self_collision.any()


@requires_shared
def test_resume_skips_up_to_date_output_and_redoes_on_config_change(tmp_path):
    clip = tmp_path / "short.npz"
    save_human(trim(quiet_import(RUN), 0.0, 0.5), clip)
    first = retarget_file(clip, tmp_path / "out")
    again = retarget_file(clip, tmp_path / "out")
    assert not first["skipped"] and again["skipped"]
    assert again["mean_err_mm"] == first["mean_err_mm"]
    edited = tmp_path / "edited.toml"
    edited.write_text(config_path_for("smpl").read_text() + "\n# edited\n")
    assert not retarget_file(clip, tmp_path / "out", config=edited)["skipped"]


# Run on a copy of holodata: every file of the retarget package is edited in turn, and the code version that
# resume (retarget_file) and the pipeline's retarget stage record must change each time.
_EDIT_EACH_MODULE = """
import json, sys
from pathlib import Path
from holodata.core import stamps
from holodata.pipeline import STAGE_CODE
from holodata.retarget.clip import code_version

def versions():
    stamps.code_version.cache_clear()
    return code_version(), stamps.code_version(*STAGE_CODE["retarget"])

before, changed = versions(), {}
for path in sorted(Path(sys.argv[1]).glob("*.py")):
    text = path.read_text()
    path.write_text(text + "\\n# edited\\n")
    after = versions()
    path.write_text(text)
    changed[path.name] = [a != b for a, b in zip(before, after)]
print(json.dumps(changed))
"""


def test_the_resume_code_version_covers_every_module_of_the_package(tmp_path):
    package = Path(__file__).resolve().parents[1] / "holodata"
    shutil.copytree(package, tmp_path / "holodata", ignore=shutil.ignore_patterns("__pycache__"))
    run = subprocess.run([sys.executable, "-c", _EDIT_EACH_MODULE, str(tmp_path / "holodata" / "retarget")],
                         cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(tmp_path)}, capture_output=True, text=True,
                         timeout=120, check=True)
    changed = json.loads(run.stdout)
    assert set(changed) == {p.name for p in (package / "retarget").glob("*.py")} and len(changed) >= 8
    assert all(resume and stage for resume, stage in changed.values()), changed


@requires_shared
def test_lafan1_config_retargets_a_lafan1_named_skeleton():
    """No LAFAN1 file is here: the CMU clip with its joints renamed as LAFAN1 names them stands in."""
    rename = {"LowerBack": "Spine", "Spine": "Spine1", "Spine1": "Spine2", "LeftToeBase": "LeftToe",
              "RightToeBase": "RightToe"}
    cmu = trim(quiet_import(SHARED_DATA / "bvh" / "cmu_01_01.bvh"), 1.0, 3.0)
    lafan = dataclasses.replace(cmu, joint_names=tuple(rename.get(n, n) for n in cmu.joint_names),
                                metadata={**cmu.metadata, "skeleton": "lafan1"})
    result = retarget(lafan)
    assert result.motion.metadata["retarget_config"] == "retarget_lafan1.toml"
    assert result.report["mean_err_mm"] <= 50.0 and result.report["self_collision_frames"] == 0


def test_packaged_configs_load_and_match_the_robot():
    spec = g1()
    for path in sorted(CONFIG_DIR.glob("retarget_*.toml")):
        cfg = load_config(path)
        check_config(cfg, spec)
        assert cfg.skeleton == path.stem.removeprefix("retarget_")
        assert len(cfg.sha256) == 64


# --- bad input ---------------------------------------------------------------------------------------------


@requires_shared
def test_unknown_skeleton_without_config_fails_and_writes_nothing(tmp_path):
    human = trim(quiet_import(RUN), 0.0, 0.2)
    names = tuple(f"joint{i}" for i in range(len(human.joint_names)))
    odd = dataclasses.replace(human, joint_names=names, metadata={**human.metadata, "skeleton": "custom"})
    clip = save_human(odd, tmp_path / "odd.npz")
    with pytest.raises(HoloError, match="no retarget config for skeleton 'custom'"):
        retarget_file(clip, tmp_path / "out")
    assert not (tmp_path / "out").exists()


@requires_shared
def test_config_naming_a_missing_robot_body_fails(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(config_path_for("smpl").read_text().replace('robot = "left_wrist_yaw_link"',
                                                               'robot = "left_hand_link"'))
    with pytest.raises(HoloError, match="'left_hand_link', which the robot"):
        Retargeter(load_config(bad))
    clip = tmp_path / "c.npz"
    save_human(trim(quiet_import(RUN), 0.0, 0.2), clip)
    with pytest.raises(HoloError, match="left_hand_link"):
        retarget_file(clip, tmp_path / "out", config=bad)
    assert not (tmp_path / "out").exists()


@requires_shared
@pytest.mark.parametrize("frames", [0, 1])
def test_clip_of_zero_or_one_frame_fails(tmp_path, frames):
    human = quiet_import(RUN)
    short = dataclasses.replace(human, joint_pos_w=human.joint_pos_w[:frames],
                                joint_quat_w=human.joint_quat_w[:frames])
    with pytest.raises(HoloError, match="at least 2 frames"):
        retarget(short)
    if frames == 1:
        clip = save_human(short, tmp_path / "one.npz")
        with pytest.raises(HoloError, match="at least 2 frames"):
            retarget_file(clip, tmp_path / "out")
        assert not (tmp_path / "out").exists()


def test_malformed_config_is_one_clear_error(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(config_path_for("smpl").read_text().replace('\nanchor = "bone"', '\nanchor = "elastic"', 1))
    with pytest.raises(HoloError, match="anchor must be one of"):
        load_config(bad)
    bad.write_text("skeleton = [")
    with pytest.raises(HoloError, match="not valid TOML"):
        load_config(bad)


@requires_shared
def test_cli_isolates_failures_and_reports_json(tmp_path):
    good = tmp_path / "good.npz"
    save_human(trim(quiet_import(RUN), 0.0, 0.3), good)
    broken = tmp_path / "broken.npz"
    broken.write_bytes(b"not a zip")
    res = CliRunner().invoke(app, ["retarget", str(good), str(broken), "--out", str(tmp_path / "out"), "--json"])
    assert res.exit_code == 1
    rows = {Path(r["file"]).name: r for r in json.loads(res.stdout.strip().splitlines()[-1])}
    assert rows["good.npz"]["ok"] and not rows["broken.npz"]["ok"]
    for key in ("file", "ok", "frames", "seconds", "frames_per_s", "mean_err_mm", "max_err_mm",
                "limit_violations", "max_penetration_m"):
        assert key in rows["good.npz"]
    assert "broken.npz" in rows["broken.npz"]["error"]
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["good.npz"]


@requires_shared
def test_cli_process_pool_then_resume_skips_everything(tmp_path):
    clips = []
    for i, (a, b) in enumerate([(0.0, 0.4), (0.4, 0.8)]):
        clips.append(save_human(trim(quiet_import(RUN), a, b), tmp_path / f"part{i}.npz"))
    args = ["retarget", *map(str, clips), "--out", str(tmp_path / "out"), "--workers", "2", "--json"]
    first = json.loads(CliRunner().invoke(app, args).stdout.strip().splitlines()[-1])
    again = json.loads(CliRunner().invoke(app, args).stdout.strip().splitlines()[-1])
    assert [r["ok"] and not r["skipped"] for r in first] == [True, True]
    assert [r["skipped"] for r in again] == [True, True]
    assert [r["mean_err_mm"] for r in again] == [r["mean_err_mm"] for r in first]


# --- pure helpers --------------------------------------------------------------------------------------------


def test_a_batch_refuses_a_second_input_of_one_stem_and_goes_on_past_a_bad_one(tmp_path):
    first, second = tmp_path / "d1" / "a.npz", tmp_path / "d2" / "a.npz"
    for f in (first, second):
        f.parent.mkdir()
        f.write_bytes(b"not an npz")
    seen = []
    rows = retarget_files([first, second], tmp_path / "out", on_done=lambda i, row, error: seen.append(i))
    assert [r["ok"] for r in rows] == [False, False] and sorted(seen) == [0, 1]
    assert "would overwrite" not in rows[0]["error"] and str(first) in rows[1]["error"]
    assert "would overwrite" in rows[1]["error"] and not (tmp_path / "out").exists()


def test_dead_band_holds_still_then_drags_at_the_tolerance():
    xy = np.array([[0.0, 0.0], [0.01, 0.0], [0.015, 0.005], [0.10, 0.0], [0.10, 0.0]])
    out = _dead_band(xy, 0.02)
    assert np.allclose(out[:3], 0.0)  # wandering inside the band: the point does not move
    assert np.isclose(np.linalg.norm(xy[3] - out[3]), 0.02)  # beyond it: dragged, exactly tol behind
    assert np.allclose(out[4], out[3])


def test_align_quat_maps_one_direction_onto_another():
    for a, b in [([0, 0, -1], [0, 1, 0]), ([1, 0, 0], [1, 0, 0]), ([1, 0, 0], [-1, 0, 0]), ([1, 2, 3], [-2, 0, 1])]:
        a, b = np.array(a, float), np.array(b, float)
        got = rot.quat_apply(align_quat(a, b), a / np.linalg.norm(a))
        assert np.allclose(got, b / np.linalg.norm(b), atol=1e-9)


def _walker(fps=50.0, T=100):
    """Two-joint 'feet' on a line: the left one planted, the right one gliding at 1 m/s above the floor."""
    t = np.arange(T) / fps
    pos = np.zeros((T, 3, 3))
    pos[:, 0] = [0.0, 0.0, 0.9]
    pos[:, 1] = [0.0, 0.1, 0.02]
    pos[:, 2] = np.c_[t, -0.1 + 0 * t, 0.02 + 0 * t]
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (T, 3, 1))
    return HumanMotion(fps, ("root", "lfoot", "rfoot"), np.array([-1, 0, 0]), pos, quat, {"skeleton": "test"})


def test_contacts_need_low_and_slow_feet():
    c = ContactSettings(joints=(("lfoot",), ("rfoot",)), robot=("a", "b"), pivot_forward_m=(0.0,))
    contact = detect_contacts(_walker(), c)
    assert contact[:, 0].all() and not contact[:, 1].any()


def test_track_targets_gives_what_the_solver_tracked(tmp_path):
    """`holo view` draws `track_targets`' targets as the ones a clip was retargeted to: they must be those."""
    from holodata.demo import write_demo_amass

    human = quiet_import(write_demo_amass(tmp_path / "walk.npz", seconds=1.0, stand_seconds=0.2))
    result = retarget(human)
    cfg = load_config(config_path_for(human.skeleton))
    tracked = track_targets(human, cfg, Retargeter(cfg).rest)
    assert tracked.human.num_frames == result.motion.num_frames and tracked.planted.bodies == result.targets.bodies
    np.testing.assert_array_equal(tracked.planted.pos, result.targets.pos)
    np.testing.assert_array_equal(tracked.planted.quat, result.targets.quat)


def test_drop_reference_frames_removes_a_leading_t_pose_only():
    m = _walker()
    pos = m.joint_pos_w.copy()
    pos[0, 1:] += [0.0, 0.0, 1.0]  # frame 0 teleported: a reference pose, not motion
    dropped, n = drop_reference_frames(dataclasses.replace(m, joint_pos_w=pos))
    assert n == 1 and dropped.num_frames == m.num_frames - 1
    assert drop_reference_frames(m)[1] == 0


@requires_shared
def test_planted_targets_sit_on_the_floor_and_hold_still():
    human = quiet_import(STAND, fps=50.0)
    cfg = load_config(config_path_for("smpl"))
    retargeter = Retargeter(cfg)
    scaled = build_targets(human, cfg, retargeter.rest)
    planted = plant_feet(scaled, human, cfg, retargeter.rest)
    k = [planted.bodies.index(b) for b in cfg.contact.robot]
    assert planted.contact.all()
    assert np.allclose(planted.pos[:, k, 2], retargeter.rest.foot_height_m)  # flat sole exactly on z = 0
    assert np.ptp(planted.pos[:, k, :2], axis=0).max() <= cfg.contact.slide_tol_m
