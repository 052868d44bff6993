"""Quality scoring: each defect injected into a real clean clip is detected and named; clean clips pass."""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import mujoco
import numpy as np
import pytest

from holodata.core import rotations as rot
from holodata.core.errors import HoloError
from holodata.formats.motion import RobotMotion
from holodata.score.dynamics import InverseDynamics, generalized_trajectory, joint_groups
from holodata.score.scorer import ROBOT_ONLY_SCORES, ScoreConfig, Scorer, decide, reason_names

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "g1_csv"
needs_data = pytest.mark.skipif(not (DATA / "walk1_subject1.csv").is_file(),
                                reason="../shared/data/g1_csv (real G1 clips) is not available")


@pytest.fixture(scope="module")
def scorer():
    return Scorer()


@pytest.fixture(scope="module")
def walk():
    """The cleanest real clip at 50 fps (loaded once)."""
    if not (DATA / "walk1_subject1.csv").is_file():
        pytest.skip("../shared/data/g1_csv (real G1 clips) is not available")
    from holodata.ingest.convert import convert_file

    return convert_file(DATA / "walk1_subject1.csv")


def crop(motion, start: int, n: int, step: int = 1):
    s = slice(start, start + n * step, step)
    return motion.replace(root_pos_w=motion.root_pos_w[s].copy(), root_quat_w=motion.root_quat_w[s].copy(),
                          dof_pos=motion.dof_pos[s].copy(), bodies=None)


def bump(n: int, start: int, length: int) -> np.ndarray:
    """(n,) smooth 0 → 1 → 0 bump (sin²) over [start, start + length)."""
    out = np.zeros(n)
    out[start:start + length] = np.sin(np.linspace(0.0, np.pi, length)) ** 2
    return out


@pytest.fixture(scope="module")
def clean(walk):
    return crop(walk, 1000, 400)  # 8 s of walking


@pytest.fixture(scope="module")
def clean_result(scorer, clean):
    return scorer.score_motion(clean)


INJECTED = ("jerk_max", "penetration_max_m", "skate_ratio", "joint_limit_excess_max", "root_speed_max",
            "torque_exceed_arms", "flying_s")


def test_clean_crop_has_none_of_the_injected_defects(clean_result):
    assert clean_result.decision != "reject"
    assert not reason_names(clean_result.reasons) & set(INJECTED), clean_result.reasons
    assert 0.5 < clean_result.score <= 1.0


def test_spike_is_jerk(scorer, clean):
    root = clean.root_pos_w.copy()
    root[200, 1] += 0.1  # one frame pops 10 cm sideways
    r = scorer.score_motion(clean.replace(root_pos_w=root))
    assert r.decision == "reject" and "jerk_max" in reason_names(r.reasons), r.reasons


def test_sinking_root_is_penetration(scorer, clean):
    root = clean.root_pos_w.copy()
    root[:, 2] -= 0.3 * bump(len(root), 100, 150)
    r = scorer.score_motion(clean.replace(root_pos_w=root))
    assert r.decision == "reject" and "penetration_max_m" in reason_names(r.reasons), r.reasons
    assert r.scores["penetration_max_m"] > 0.25


def test_sliding_feet_are_skating(scorer, clean):
    root = clean.root_pos_w.copy()
    root[:, 0] += 1.0 * np.arange(len(root)) / clean.fps  # the whole body glides at 1 m/s
    r = scorer.score_motion(clean.replace(root_pos_w=root))
    assert "skate_ratio" in reason_names(r.reasons), r.reasons
    assert r.scores["skate_ratio"] > 2 * scorer.score_motion(clean).scores["skate_ratio"]


def test_frame_beyond_joint_limit(scorer, clean):
    spec = scorer.spec
    j = spec.joint_names.index("left_elbow_joint")
    dof = clean.dof_pos.copy()
    target = spec.dof_upper[j] + 0.15
    dof[:, j] += (target - dof[:, j]) * bump(len(dof), 100, 40)
    r = scorer.score_motion(clean.replace(dof_pos=dof))
    assert r.decision == "reject" and "joint_limit_excess_max" in reason_names(r.reasons), r.reasons
    assert r.scores["joint_limit_excess_max"] == pytest.approx(0.15, abs=0.01)


def test_teleport_is_root_speed(scorer, clean):
    root = clean.root_pos_w.copy()
    root[200:, 0] += 1.0
    r = scorer.score_motion(clean.replace(root_pos_w=root))
    assert r.decision == "reject" and "root_speed_max" in reason_names(r.reasons), r.reasons


@needs_data
def test_too_fast_exceeds_torque_limits(scorer):
    """A dance played 3× faster: arm accelerations ×9 need more than the 25 N·m of the arm motors.
    (The walk's light arm swing stays within them even at 6×.)"""
    from holodata.ingest.convert import convert_file

    dance = convert_file(DATA / "dance1_subject2.csv")
    normal = scorer.score_motion(crop(dance, 1000, 150))
    assert not any(n.startswith("torque_exceed_") for n in reason_names(normal.reasons)), normal.reasons
    fast = scorer.score_motion(crop(dance, 1000, 150, step=3))
    assert "torque_exceed_arms" in reason_names(fast.reasons) and fast.decision == "reject", fast.reasons


def test_flying_phase(scorer, clean):
    root = clean.root_pos_w.copy()
    root[:, 2] += 0.4 * bump(len(root), 150, 30)  # lifted 40 cm for 0.6 s, no ballistic arc
    r = scorer.score_motion(clean.replace(root_pos_w=root))
    assert "flying_s" in reason_names(r.reasons) and r.decision == "reject", r.reasons
    assert r.scores["flying_s"] >= 0.3


@needs_data
@pytest.mark.parametrize("name", ["walk1_subject1", "dance1_subject2", "fallAndGetUp3_subject1"])
def test_real_clips_are_not_rejected(scorer, name):
    from holodata.ingest.convert import convert_file

    r = scorer.score_motion(convert_file(DATA / f"{name}.csv"))
    assert r.decision in ("accept", "warn"), r.reasons
    assert r.scores["pulling_s"] < 0.1 and r.scores["torque_exceed_arms"] < 0.02


def test_pinocchio_matches_mujoco_inverse_dynamics(scorer, clean):
    """Free-flyer conventions: pinocchio's RNEA equals MuJoCo's mj_inverse on a real moving frame."""
    from holodata.core.robot import build_kinematic_model

    dyn: InverseDynamics = scorer.dynamics
    q, v, a = generalized_trajectory(clean)
    gen = dyn.rnea(q, v, a)
    m = build_kinematic_model(scorer.spec, floor=False)
    m.dof_armature[6:] = scorer.spec.armature
    m.dof_damping[:] = m.dof_frictionloss[:] = 0.0
    d = mujoco.MjData(m)
    t = 150
    R = rot.quat_to_matrix(rot.quat_normalize(clean.root_quat_w[t]))
    lin, ang = v[t, :3], v[t, 3:6]
    d.qpos[:] = clean.qpos()[t]
    d.qvel[:] = np.concatenate([R @ lin, ang, v[t, 6:]])  # MuJoCo: world linear, local angular
    d.qacc[:] = np.concatenate([R @ (a[t, :3] + np.cross(ang, lin)), a[t, 3:6], a[t, 6:]])
    mujoco.mj_inverse(m, d)
    np.testing.assert_allclose(gen[t, 6:], d.qfrc_inverse[6:], atol=1e-6)
    np.testing.assert_allclose(R @ gen[t, :3], d.qfrc_inverse[:3], atol=1e-6)


def test_standing_still_needs_only_body_weight(scorer):
    spec = scorer.spec
    T = 50
    still = RobotMotion(50.0, np.tile([0.0, 0.0, spec.default_root_height], (T, 1)), np.tile([1.0, 0, 0, 0], (T, 1)),
                        np.tile(spec.default_dof_pos, (T, 1)))
    r = scorer.score_motion(still)
    assert r.decision == "accept", r.reasons
    for name in ("pulling_s", "flying_s", "slipping_s", "cop_outside_ratio", "torque_exceed_legs"):
        assert r.scores[name] == 0.0, name
    q, v, a = generalized_trajectory(still)
    force = scorer.dynamics.rnea(q, v, a)[:, :3]
    np.testing.assert_allclose(force[:, 2], scorer.dynamics.mass * 9.81, rtol=1e-6)


def test_joint_groups_cover_every_joint_once(scorer):
    groups = joint_groups(scorer.spec)
    idx = np.sort(np.concatenate(list(groups.values())))
    np.testing.assert_array_equal(idx, np.arange(29))
    assert [scorer.spec.joint_names[j] for j in groups["wrists"]][0] == "left_wrist_roll_joint"


def test_human_motion_gets_kinematic_scores(scorer, clean):
    """Duck-typed human clip: joint centres and orientations only (here the robot's bodies stand in)."""
    rp = scorer.robot_pass(clean.qpos())
    names = scorer.spec.body_names
    human = SimpleNamespace(fps=clean.fps, joint_names=names, parents=np.arange(len(names)) - 1,
                            joint_pos_w=rp.body_pos, joint_quat_w=rot.matrix_to_quat(rp.body_rot), metadata={})
    r = scorer.score_motion(human)
    assert r.decision != "reject", r.reasons
    assert all(math.isnan(r.scores[n]) for n in ROBOT_ONLY_SCORES)
    assert r.scores["root_speed_max"] > 0.3 and r.scores["skate_ratio"] >= 0.0
    teleported = human.joint_pos_w.copy()
    teleported[200:, :, 0] += 1.0
    bad = scorer.score_motion(SimpleNamespace(**{**vars(human), "joint_pos_w": teleported}))
    assert "root_speed_max" in reason_names(bad.reasons)


def test_non_finite_and_short_clips_are_rejected(scorer, clean):
    root = clean.root_pos_w.copy()
    root[10, 0] = np.nan
    r = scorer.score_motion(clean.replace(root_pos_w=root))
    assert r.decision == "reject" and reason_names(r.reasons) == {"finite"}
    short = scorer.score_motion(crop(clean, 0, 10))
    assert short.decision == "reject" and "duration_s" in reason_names(short.reasons)


def test_a_file_with_nan_is_rejected_by_the_cli_not_an_error(tmp_path):
    from typer.testing import CliRunner

    from cli.app import app
    from holodata.core.npzio import load_npz, save_npz
    from holodata.demo import write_demo_amass
    from holodata.formats.holonpz import write_holomotion_npz
    from holodata.formats.human import save_human
    from holodata.ingest.importer import import_file
    from tests.helpers import spinning_motion

    write_holomotion_npz(tmp_path / "robot.npz", spinning_motion(T=60))
    with pytest.warns(UserWarning):  # the template skeleton
        save_human(import_file(write_demo_amass(tmp_path / "walk.npz", seconds=1.0)), tmp_path / "human.npz")
    for name, key in (("robot.npz", "ref_dof_pos"), ("human.npz", "joint_pos_w")):
        arrays = load_npz(tmp_path / name)
        arrays[key][7, 2] = np.inf if name == "human.npz" else np.nan
        save_npz(tmp_path / name, arrays)
    res = CliRunner().invoke(app, ["score", str(tmp_path / "robot.npz"), str(tmp_path / "human.npz"), "--json"])
    assert res.exit_code == 0, res.output  # a rejected clip is a result; only unreadable files are errors
    rows = {Path(r["file"]).name: r for r in json.loads(res.stdout.strip().splitlines()[-1])}
    for name, key in (("robot.npz", "ref_dof_pos"), ("human.npz", "joint_pos_w")):
        assert rows[name]["decision"] == "reject" and rows[name]["score"] == 0.0
        assert rows[name]["reasons"] == [f"finite: '{key}' has NaN or Inf (first at frame 7)"]


def test_decide_composite_and_thresholds():
    cfg = ScoreConfig()
    base = {"duration_s": 10.0, "finite": 1.0, "root_speed_max": 0.0}
    assert decide(base, cfg) == ("accept", (), 1.0)
    warn = decide({**base, "root_speed_max": 7.0}, cfg)
    assert warn[0] == "warn" and 0.0 < warn[2] < 1.0
    assert decide({**base, "root_speed_max": 10.0}, cfg)[0] == "reject"


def test_config_from_toml(tmp_path):
    good = tmp_path / "s.toml"
    good.write_text("jerk_max = [1500, 3000]\nfriction = 0.8\ndynamics = false\n")
    cfg = ScoreConfig.from_toml(good)
    assert cfg.jerk_max == (1500.0, 3000.0) and cfg.friction == 0.8 and cfg.dynamics is False
    for text, words in (("jerk_max = [3000, 1500]", "warn ≤ reject"), ("nonsense = 1", "unknown"),
                        ("friction = 'high'", "number"), ("jerk_max = [", "TOML")):
        bad = tmp_path / "bad.toml"
        bad.write_text(text)
        with pytest.raises(HoloError, match=words):
            ScoreConfig.from_toml(bad)


def test_cli_batch_continues_past_a_bad_file(tmp_path, clean):
    pq = pytest.importorskip("pyarrow.parquet")
    from typer.testing import CliRunner

    from cli.app import app
    from holodata.formats.holonpz import write_holomotion_npz

    write_holomotion_npz(tmp_path / "good.npz", crop(clean, 0, 150))
    (tmp_path / "broken.npz").write_bytes(b"not a zip")
    out = tmp_path / "scores.parquet"
    result = CliRunner().invoke(app, ["score", str(tmp_path / "good.npz"), str(tmp_path / "broken.npz"),
                                      "--json", "--out", str(out), "--plots", str(tmp_path / "plots")])
    assert result.exit_code == 1
    rows = json.loads(result.stdout.strip().splitlines()[-1])
    by_name = {Path(r["file"]).name: r for r in rows}
    assert by_name["broken.npz"]["decision"] == "error" and "not a readable NPZ" in by_name["broken.npz"]["reasons"][0]
    good = by_name["good.npz"]
    assert good["decision"] in ("accept", "warn") and {"score", "reasons", "jerk_max", "flying_s"} <= set(good)
    table = pq.read_table(out).to_pylist()
    assert [Path(r["file"]).name for r in table] == ["good.npz", "broken.npz"]
    assert table[0]["torque_exceed_legs"] is not None and table[1]["jerk_max"] is None
    assert (tmp_path / "plots" / "jerk_max.png").stat().st_size > 1000


def test_leg_torques_match_rnea_with_the_floor_wrench_on_the_foot(scorer, clean):
    """The Jacobian-transpose correction equals pinocchio's RNEA with the floor wrench applied at the
    supporting ankle, and that wrench leaves nothing for the base to supply."""
    import pinocchio as pin

    dyn: InverseDynamics = scorer.dynamics
    rp = scorer.robot_pass(clean.qpos())
    sup = scorer.support(rp)
    c = scorer.config
    res = dyn.analyse(clean, rp.body_pos, rp.body_rot, sup, c.smooth_sigma_s, c.friction, c.cop_margin_m,
                      c.force_tol_frac)
    down = sup.sole_contact.any(axis=2)
    single = np.flatnonzero(down[:, 0] & ~down[:, 1] & ~sup.other_contact)
    assert single.size, "the walk crop has left single-support frames"
    t = int(single[len(single) // 2])
    q, v, a = generalized_trajectory(clean, c.smooth_sigma_s)
    model = dyn.model
    data = model.createData()
    pin.forwardKinematics(model, data, q[t])
    ankle = model.getJointId("left_ankle_roll_joint")
    placement = data.oMi[ankle]
    F, M = res.force_w[t], res.moment_w[t]  # about the world origin
    R, p = placement.rotation, placement.translation
    fext = [pin.Force.Zero() for _ in range(model.njoints)]
    fext[ankle] = pin.Force(R.T @ F, R.T @ (M - np.cross(p, F)))
    tau = pin.rnea(model, data, q[t], v[t], a[t], fext)
    np.testing.assert_allclose(tau[:6], 0.0, atol=1e-6)
    np.testing.assert_allclose(res.tau[t], tau[6:], atol=1e-6)


def test_jerk_is_measured_at_the_peers_rate(scorer, clean):
    """The same motion sampled at 100 fps gets about the same jerk as at 50 fps (not 8× from 1/dt³)."""
    rp = scorer.robot_pass(clean.qpos())
    names = scorer.spec.body_names
    quat = rot.matrix_to_quat(rp.body_rot)
    fine_t = np.arange(2 * len(quat) - 1) / 2.0
    i0 = np.floor(fine_t).astype(int)
    i1 = np.minimum(i0 + 1, len(quat) - 1)
    w = (fine_t - i0)[:, None, None]
    human = lambda fps, pos, q: SimpleNamespace(fps=fps, joint_names=names, parents=np.arange(len(names)) - 1,  # noqa: E731
                                                joint_pos_w=pos, joint_quat_w=q, metadata={})
    coarse = scorer.score_motion(human(50.0, rp.body_pos, quat)).scores
    fine = scorer.score_motion(human(100.0, rp.body_pos[i0] + (rp.body_pos[i1] - rp.body_pos[i0]) * w,
                                     quat[np.round(fine_t).astype(int)])).scores
    assert fine["jerk_max"] == pytest.approx(coarse["jerk_max"], rel=0.05)


def test_robot_pass_agrees_with_contact_checker_and_fk(scorer, clean):
    """The fused FK + collision loop gives what `ContactChecker.scan` and `Kinematics` give separately."""
    from holodata.core.contacts import ContactChecker
    from holodata.formats.motion import Kinematics

    root = clean.root_pos_w.copy()
    root[:, 2] -= 0.1 * bump(len(root), 50, 100)  # some frames through the floor
    qpos = clean.replace(root_pos_w=root).qpos()
    rp = scorer.robot_pass(qpos)
    scan = ContactChecker(scorer.spec).scan(qpos)
    np.testing.assert_allclose(rp.penetration_m, scan.penetration_m, atol=1e-12)
    np.testing.assert_array_equal(rp.self_collision, scan.self_collision)
    assert rp.penetration_m.max() > 0.05 and rp.self_collision.any()
    pos, quat = Kinematics(scorer.spec).body_poses(qpos)
    np.testing.assert_allclose(rp.body_pos, pos, atol=1e-12)
    np.testing.assert_allclose(rp.body_rot, rot.quat_to_matrix(quat), atol=1e-9)
