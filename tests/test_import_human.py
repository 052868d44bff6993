"""HumanMotion: the NPZ schema (round trip, every validation error) and the processing steps."""

import json

import numpy as np
import pytest

from holodata.core.errors import HoloError
from holodata.core.rotations import quat_angle_between, quat_from_axis, quat_mul, quat_to_rotvec, quat_yaw
from holodata.formats.human import (
    SCHEMA_VERSION,
    HumanMotion,
    align_ground,
    bone_lengths,
    foot_joint_indices,
    load_human,
    normalize_heading,
    resample,
    save_human,
    trim,
)
from holodata.formats.smpl import SMPL_JOINT_NAMES, SMPL_PARENTS, smpl_fk, template_rest_joints


def walking_motion(T=120, fps=60.0, seed=0) -> HumanMotion:
    """An upright template body turning about +Z at 1 rad/s while moving along +X at 1 m/s, limbs swinging."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) / fps
    pose = np.zeros((T, 22, 3))
    # Root: upright (model Y-up → world Z-up is +90° about X), then yaw.
    q_root = quat_mul(quat_from_axis("z", t), np.broadcast_to(quat_from_axis("x", np.pi / 2), (T, 4)))
    pose[:, 0] = quat_to_rotvec(q_root)
    pose[:, 1:] = 0.3 * np.sin(2 * np.pi * t)[:, None, None] * rng.normal(size=(21, 3))
    trans = np.stack([t, np.zeros(T), np.full(T, 0.9)], axis=-1)
    pos, quat = smpl_fk(pose, trans, template_rest_joints(1.7))
    meta = {"source_format": "test", "source_file": "synthetic", "source_sha256": "0" * 64,
            "skeleton": "smpl", "height_m": 1.7, "gender": "neutral", "betas": [], "body_model": "template",
            "fps_source": "test", "fps": fps}
    return HumanMotion(fps, SMPL_JOINT_NAMES, SMPL_PARENTS.copy(), pos, quat, meta)


def test_round_trip_keeps_arrays_and_metadata(tmp_path):
    m = walking_motion()
    path = save_human(m, tmp_path / "clip.npz")
    back = load_human(path)
    assert back.joint_names == m.joint_names
    np.testing.assert_array_equal(back.parents, m.parents)
    np.testing.assert_allclose(back.joint_pos_w, m.joint_pos_w, atol=1e-5)
    np.testing.assert_allclose(back.joint_quat_w, m.joint_quat_w, atol=1e-6)
    assert back.fps == m.fps
    assert back.metadata["schema_version"] == SCHEMA_VERSION
    assert back.metadata["num_frames"] == m.num_frames
    with np.load(path, allow_pickle=False) as z:
        assert z["joint_names"].ndim == 1 and z["parents"].dtype == np.int64
        assert json.loads(z["metadata"].item())["skeleton"] == "smpl"


def _arrays(m):
    return {
        "schema_version": np.array(SCHEMA_VERSION), "fps": np.array(m.fps),
        "joint_names": np.array(m.joint_names), "parents": m.parents,
        "joint_pos_w": m.joint_pos_w.astype(np.float32), "joint_quat_w": m.joint_quat_w.astype(np.float32),
        "metadata": np.array(json.dumps({**m.metadata, "schema_version": SCHEMA_VERSION})),
    }


def _break(a, how):
    if how == "missing key":
        del a["joint_quat_w"]
    elif how == "wrong shape":
        a["joint_pos_w"] = a["joint_pos_w"][:, :, :2]
    elif how == "wrong dtype":
        a["joint_pos_w"] = a["joint_pos_w"].astype(np.int32)
    elif how == "NaN":
        a["joint_pos_w"][5, 3, 1] = np.nan
    elif how == "fps <= 0":
        a["fps"] = np.array(0.0)
    elif how == "zero frames":
        a["joint_pos_w"] = a["joint_pos_w"][:0]
        a["joint_quat_w"] = a["joint_quat_w"][:0]
    elif how == "bad quaternion norm":
        a["joint_quat_w"][7, 2] *= 1.5
    elif how == "metadata lacks a key":
        a["metadata"] = np.array(json.dumps({"fps": 60.0}))
    elif how == "bad parents":
        a["parents"] = a["parents"][::-1].copy()
    elif how == "schema version":
        a["schema_version"] = np.array(SCHEMA_VERSION + 1)
    return a


@pytest.mark.parametrize("how, words", [
    ("missing key", "joint_quat_w"), ("wrong shape", "shape"), ("wrong dtype", "floating"),
    ("NaN", "frame 5"),
    ("fps <= 0", "fps"), ("zero frames", "zero frames"), ("bad quaternion norm", "frame 7"),
    ("metadata lacks a key", "metadata lacks"), ("bad parents", "parents"),
    ("schema version", "schema_version"),
])
def test_every_schema_violation_is_named(tmp_path, how, words):
    path = tmp_path / "bad.npz"
    np.savez(path, **_break(_arrays(walking_motion(T=10)), how))
    with pytest.raises(HoloError) as e:
        load_human(path)
    assert words in str(e.value) and "\n" not in str(e.value)


def test_truncated_and_non_zip_files_are_refused(tmp_path):
    good = save_human(walking_motion(T=10), tmp_path / "good.npz")
    cut = tmp_path / "cut.npz"
    cut.write_bytes(good.read_bytes()[:500])
    text = tmp_path / "text.npz"
    text.write_text("not a zip")
    for p in (cut, text):
        with pytest.raises(HoloError, match="not a readable NPZ"):
            load_human(p)


def test_save_refuses_invalid_motion_and_leaves_nothing(tmp_path):
    m = walking_motion(T=10)
    bad = HumanMotion(m.fps, m.joint_names, m.parents, m.joint_pos_w * np.nan, m.joint_quat_w, m.metadata)
    with pytest.raises(HoloError, match="NaN"):
        save_human(bad, tmp_path / "x.npz")
    assert list(tmp_path.iterdir()) == []


def test_resample_is_linear_in_position_and_slerp_in_rotation():
    m = walking_motion(T=121, fps=60.0)
    r = resample(m, 50.0)
    assert r.num_frames == 101 and r.fps == 50.0
    assert abs(r.duration_s - m.duration_s) < 1.0 / 50.0
    # The root moves at 1 m/s along X and turns at 1 rad/s: both are exact under linear / slerp.
    t = np.arange(r.num_frames) / 50.0
    np.testing.assert_allclose(r.joint_pos_w[:, 0, 0], m.joint_pos_w[0, 0, 0] + t, atol=1e-9)
    yaw0 = quat_yaw(m.joint_quat_w[0, 0])
    np.testing.assert_allclose(np.unwrap(quat_yaw(r.joint_quat_w[:, 0])), yaw0 + t, atol=1e-9)
    assert r.metadata["resampled_from_fps"] == 60.0
    assert r.metadata["processing"][-1]["step"] == "resample"


def test_trim_keeps_the_half_open_window():
    m = walking_motion(T=120, fps=60.0)
    t = trim(m, 0.5, 1.5)
    assert t.num_frames == 60
    np.testing.assert_array_equal(t.joint_pos_w, m.joint_pos_w[30:90])
    assert t.metadata["trim_s"] == [0.5, 1.5]
    assert trim(m, None, 1.0).num_frames == 60
    for start, end in ((1.5, 0.5), (5.0, 6.0), (-1.0, 1.0)):
        with pytest.raises(HoloError, match="trim window"):
            trim(m, start, end)


def test_align_ground_ignores_a_one_frame_glitch():
    m = walking_motion()
    feet = foot_joint_indices("smpl", m.joint_names)
    clean = align_ground(m)
    assert abs(clean.metadata["ground_offset_m"] - m.joint_pos_w[:, feet, 2].min()) < 0.01
    pos = m.joint_pos_w.copy()
    pos[40, feet[0], 2] -= 0.5  # a foot through the floor for one frame
    g = align_ground(HumanMotion(m.fps, m.joint_names, m.parents, pos, m.joint_quat_w, m.metadata))
    assert abs(g.metadata["ground_offset_m"] - clean.metadata["ground_offset_m"]) < 0.005
    lowest = np.delete(g.joint_pos_w[:, feet, 2].min(axis=1), 40)
    assert -0.01 < lowest.min() < 0.01
    assert g.metadata["processing"][-1]["step"] == "align_ground"


def test_normalize_heading_puts_frame0_at_origin_facing_x_and_keeps_shape():
    m = walking_motion()
    h = normalize_heading(m)
    np.testing.assert_allclose(h.joint_pos_w[0, 0, :2], 0.0, atol=1e-12)
    assert abs(quat_yaw(h.joint_quat_w[0, 0])) < 1e-9
    np.testing.assert_allclose(h.joint_pos_w[..., 2], m.joint_pos_w[..., 2], atol=1e-12)
    np.testing.assert_allclose(bone_lengths(h), bone_lengths(m), atol=1e-12)
    # Relative rotations between joints are untouched.
    rel = quat_angle_between(h.joint_quat_w[:, 5], h.joint_quat_w[:, 0])
    np.testing.assert_allclose(rel, quat_angle_between(m.joint_quat_w[:, 5], m.joint_quat_w[:, 0]), atol=1e-6)
    assert "heading_yaw_rad" in h.metadata


def test_foot_indices_for_unnamed_skeletons():
    names = ("root", "l_thigh", "l_foot", "r_thigh", "r_toe")
    np.testing.assert_array_equal(foot_joint_indices("bvh", names), [2, 4])
    np.testing.assert_array_equal(foot_joint_indices("bvh", ("a", "b")), [0, 1])
