"""BVH: parser robustness, forward kinematics against an independent matrix implementation, axis and unit
detection, skeleton profiles, line-numbered errors, and physical sense on the real CMU clip."""

import numpy as np
import pytest

from holodata.core.errors import HoloError
from holodata.core.rotations import quat_apply, quat_to_matrix, quat_yaw
from holodata.formats.bvh import detect_unit, euler_to_quat, load_bvh, parse_bvh
from holodata.formats.human import align_ground, bone_lengths
from tests.conftest import SHARED_DATA, requires_shared
from tests.helpers import HUMANOID, HUMANOID_ENDS, ROT6, bvh_text, humanoid_frames

CMU = SHARED_DATA / "bvh" / "cmu_01_01.bvh"


def _axis_matrix(axis, deg):
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    return {"X": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
            "Y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "Z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def reference_fk(joints, frame):
    """Plain per-joint matrix FK in the file's axes and units, channel by channel."""
    pos, rot, col = [], [], 0
    for _, parent, off, chans in joints:
        local_t, local_r = np.array(off, float), np.eye(3)
        for c in chans:
            if c.endswith("position"):
                local_t["XYZ".index(c[0])] = frame[col]
            else:
                local_r = local_r @ _axis_matrix(c[0], frame[col])
            col += 1
        if parent < 0:
            pos.append(local_t)
            rot.append(local_r)
        else:
            pos.append(pos[parent] + rot[parent] @ local_t)
            rot.append(rot[parent] @ local_r)
    return np.array(pos), np.array(rot)


def test_fk_matches_matrix_reference_in_z_up_metres(tmp_path):
    frames = humanoid_frames()
    p = tmp_path / "h.bvh"
    p.write_text(bvh_text(HUMANOID, frames, end_sites=HUMANOID_ENDS))
    m = load_bvh(p)
    assert m.metadata["up_axis"] == "+y" and m.metadata["unit_scale_m"] == 0.01
    assert m.metadata["skeleton"] == "bvh" and m.fps == 30.0
    assert m.height_m == pytest.approx(1.5)
    # Rest frame of this skeleton: forward +Z, left +X, up +Y → world X, Y, Z.
    rest = np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0]], float)
    for t, frame in enumerate(frames):
        pos, rot = reference_fk(HUMANOID, frame)
        np.testing.assert_allclose(m.joint_pos_w[t], 0.01 * pos @ rest.T, atol=1e-9)
        np.testing.assert_allclose(quat_to_matrix(m.joint_quat_w[t]), rest @ rot @ rest.T, atol=1e-9)


def test_yaw_of_the_root_is_the_heading(tmp_path):
    frames = np.zeros((2, 30))
    frames[:, 1] = 90.0
    frames[1, 4] = 90.0  # Yrotation of the hips: turn left about up
    p = tmp_path / "turn.bvh"
    p.write_text(bvh_text(HUMANOID, frames, end_sites=HUMANOID_ENDS))
    m = load_bvh(p)
    assert quat_yaw(m.joint_quat_w[0, 0]) == pytest.approx(0.0, abs=1e-12)
    assert quat_yaw(m.joint_quat_w[1, 0]) == pytest.approx(np.pi / 2)
    # Facing +Y after the turn, the left hip is on the −X side.
    np.testing.assert_allclose(m.joint_pos_w[1, 1] - m.joint_pos_w[1, 0], [-0.10, 0, -0.05], atol=1e-12)


def test_formatting_comments_blank_lines_and_crlf(tmp_path):
    text = (
        "HIERARCHY\r\n# exported by hand\r\nROOT Hips {\r\n\tOFFSET 0 0 0\r\n"
        "\tCHANNELS 6 Xposition Yposition Zposition Xrotation Yrotation Zrotation // root\r\n"
        "\r\n\tJOINT Chest\r\n\t{\r\n\t\tOFFSET 0 1 0\r\n\t\tCHANNELS 3 Zrotation Xrotation Yrotation\r\n"
        "\t\tEnd Site\r\n\t\t{\r\n\t\t\tOFFSET 0 1 0\r\n\t\t}\r\n\t}\r\n}\r\n"
        "MOTION\r\nFrames: 2\r\n# data follows\r\nFrame Time: 0.01\r\n"
        "0 0 0 0 0 0 0 0 0\r\n\r\n1 2 3 0 90 0 0 0 0 # second frame\r\n"
    )
    bvh = parse_bvh(text)
    assert bvh.names == ("Hips", "Chest") and bvh.motion.shape == (2, 9)
    assert bvh.end_sites == ((1, (0.0, 1.0, 0.0)),)
    assert bvh.frame_time == 0.01


def test_any_depth_three_channel_root_and_position_channels(tmp_path):
    depth = 80
    chain = [("Root", -1, (0, 5, 0), ("Zrotation", "Yrotation", "Xrotation"))]
    chain += [(f"J{i}", i - 1, (0, 1, 0), ("Xrotation", "Yrotation", "Zrotation")) for i in range(1, depth)]
    # One joint with position channels: they replace its offset (absolute local translation).
    chain[40] = ("J40", 39, (0, 1, 0), ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation",
                                         "Zrotation"))
    rng = np.random.default_rng(1)
    frames = rng.uniform(-30, 30, size=(4, 3 * depth + 3))
    frames[:, 120:123] = [0.0, 7.0, 0.0]
    frames = frames.round(6)
    p = tmp_path / "deep.bvh"
    p.write_text(bvh_text(chain, frames))
    m = load_bvh(p, unit_scale=0.01)
    assert len(m.joint_names) == depth and m.metadata["unit_source"] == "user"
    np.testing.assert_allclose(m.joint_pos_w[:, 0], np.broadcast_to([0, 0, 0.05], (4, 3)), atol=1e-12)
    bl = bone_lengths(m)
    np.testing.assert_allclose(bl[:, 39], 0.07, atol=1e-12)
    np.testing.assert_allclose(np.delete(bl, 39, axis=1), 0.01, atol=1e-12)
    for t in range(4):
        pos, _ = reference_fk(chain, frames[t])
        np.testing.assert_allclose(np.linalg.norm(m.joint_pos_w[t] - m.joint_pos_w[t, :1], axis=-1),
                                   0.01 * np.linalg.norm(pos - pos[:1], axis=-1), atol=1e-9)


def test_z_up_file_is_detected_and_overrides_are_recorded(tmp_path):
    zup = [(n, par, (o[0], -o[2], o[1]), ch) for n, par, o, ch in HUMANOID]
    ends = {k: (o[0], -o[2], o[1]) for k, o in HUMANOID_ENDS.items()}
    frames = np.zeros((3, 30))
    frames[:, 2] = 90.0
    p = tmp_path / "zup.bvh"
    p.write_text(bvh_text(zup, frames, end_sites=ends))
    m = load_bvh(p)
    assert m.metadata["up_axis"] == "+z" and m.metadata["up_axis_source"] == "skeleton"
    head = m.index("Head")
    assert np.all(m.joint_pos_w[:, head, 2] - m.joint_pos_w[:, 0, 2] == pytest.approx(0.5))
    forced = load_bvh(p, up_axis="y", unit_scale=0.02)
    assert forced.metadata["up_axis"] == "+y" and forced.metadata["up_axis_source"] == "user"
    assert forced.metadata["unit_scale_m"] == 0.02
    with pytest.raises(HoloError, match="up axis"):
        load_bvh(p, up_axis="w")


LAFAN1_NAMES = ["Hips", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToe", "RightUpLeg", "RightLeg", "RightFoot",
                "RightToe", "Spine", "Spine1", "Spine2", "Neck", "Head", "LeftShoulder", "LeftArm",
                "LeftForeArm", "LeftHand", "RightShoulder", "RightArm", "RightForeArm", "RightHand"]


def lafan1_skeleton():
    par = [-1, 0, 1, 2, 3, 0, 5, 6, 7, 0, 9, 10, 11, 12, 11, 14, 15, 16, 11, 18, 19, 20]
    off = [(0, 0, 0), (10, -8, 0), (0, -42, 0), (0, -40, 0), (0, -6, 12), (-10, -8, 0), (0, -42, 0),
           (0, -40, 0), (0, -6, 12), (0, 10, 0), (0, 12, 0), (0, 12, 0), (0, 15, 0), (0, 10, 0), (4, 10, 0), (12, 0, 0),
           (28, 0, 0), (25, 0, 0), (-4, 10, 0), (-12, 0, 0), (-28, 0, 0), (-25, 0, 0)]
    return [(n, p, o, ROT6 if p < 0 else ("Zrotation", "Yrotation", "Xrotation"))
            for n, p, o in zip(LAFAN1_NAMES, par, off, strict=True)]


def test_lafan1_profile_is_detected_by_names(tmp_path):
    frames = np.zeros((4, 6 + 3 * 21))
    frames[:, 1] = 96.0
    p = tmp_path / "walk1_subject1.bvh"
    p.write_text(bvh_text(lafan1_skeleton(), frames, end_sites={13: (0, 18, 0)}))
    m = align_ground(load_bvh(p))
    assert m.metadata["skeleton"] == "lafan1" and m.metadata["unit_source"] == "profile:lafan1"
    assert 1.4 < m.height_m < 2.0
    feet = m.joint_pos_w[:, m.foot_indices(), 2]
    assert feet.min() == pytest.approx(0.0, abs=1e-12)


def _extra_value_on_last_line(s):
    return s.rstrip("\n") + " 1.0\n"


def _word_in_frame_3(s):
    lines = s.splitlines()
    lines[63] = "abc " + lines[63].split(" ", 1)[1]
    return "\n".join(lines) + "\n"


# Line numbers refer to the good file: hierarchy on lines 1-58, MOTION on 59, frames on 62-66.
@pytest.mark.parametrize("edit, words", [
    (lambda s: s.replace("MOTION", "MOTOR"), "missing MOTION section"),
    (_extra_value_on_last_line, "line 66: 31 values but the hierarchy declares 30 channels"),
    (lambda s: s.replace("Frames: 5", "Frames: 6"), "Frames says 6 but the file has 5"),
    (lambda s: s.replace("Frame Time: 0.0333333", "Frame Time: 0 # zero"), "line 61: Frame Time must be > 0"),
    (lambda s: s.replace("Zrotation Xrotation Yrotation", "Zrotation Xrotation Wrotation", 1),
     "line 9: unknown channel 'Wrotation'"),
    (lambda s: s.replace("OFFSET 10 -5 0", "OFFSET 10 -5 x"), "line 8: expected OFFSET z"),
    (lambda s: s.replace("JOINT LeftLeg\n    {", "JOINT LeftLeg\n"), "line 12: expected '{'"),
    (lambda s: s.replace("      OFFSET 0 -5 10\n", "      CHANNELS 1 Xrotation\n", 1),
     "line 20: unexpected 'CHANNELS' in an End Site"),
    (_word_in_frame_3, "line 64: 'abc' is not a number"),
    (lambda s: s.replace("HIERARCHY", "HIERARCH"), "line 1: expected HIERARCHY"),
])
def test_bad_bvh_gets_a_line_numbered_error(tmp_path, edit, words):
    good = bvh_text(HUMANOID, humanoid_frames(), frame_time=0.0333333, end_sites=HUMANOID_ENDS)
    p = tmp_path / "bad.bvh"
    p.write_text(edit(good))
    with pytest.raises(HoloError) as e:
        load_bvh(p)
    assert words in str(e.value) and "\n" not in str(e.value)


@requires_shared
def test_cmu_clip_makes_physical_sense():
    m = align_ground(load_bvh(CMU))
    assert m.num_frames == 2752 and m.fps == 120.0
    assert m.duration_s == pytest.approx(2752 / 120.0)
    assert len(m.joint_names) == 31 and m.metadata["skeleton"] == "cmu"
    assert m.metadata["up_axis"] == "+y" and m.metadata["unit_scale_m"] == pytest.approx(0.0564, abs=1e-4)
    assert 1.4 <= m.height_m <= 2.0
    bl = bone_lengths(m)
    assert np.abs(bl - bl[0]).max() < 1e-9
    up = quat_apply(m.joint_quat_w[:, 0], np.array([0.0, 0.0, 1.0]))[:, 2]
    ok = up > 0.9
    assert ok.mean() > 0.8
    hips, head = m.joint_pos_w[:, 0, 2], m.joint_pos_w[:, m.index("Head"), 2]
    assert np.all(head[ok] > hips[ok] + 0.3)
    assert 0.7 < np.median(hips[ok]) < 1.1
    lowest = m.joint_pos_w[:, m.foot_indices(), 2].min(axis=1)
    assert np.percentile(lowest, 10) < 0.03 and lowest.min() > -0.05


@pytest.mark.parametrize("order", ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX", "Y", "ZX"])
def test_every_rotation_order_and_partial_channel_sets(order):
    angles = np.random.default_rng(2).uniform(-170, 170, size=(6, 2, len(order)))
    q = euler_to_quat(np.radians(angles), order)
    for t, j in np.ndindex(6, 2):
        want = np.eye(3)
        for k, axis in enumerate(order):
            want = want @ _axis_matrix(axis, angles[t, j, k])
        np.testing.assert_allclose(quat_to_matrix(q[t, j]), want, atol=1e-12)


def test_unit_detection_prefers_the_profile_only_when_it_gives_a_human_height():
    lafan = parse_bvh(bvh_text(lafan1_skeleton(), np.zeros((1, 69))))
    other = parse_bvh(bvh_text(HUMANOID, np.zeros((1, 30))))
    assert detect_unit(lafan, 165.0) == (0.01, "profile:lafan1")
    assert detect_unit(lafan, 1.65) == (1.0, "height:m")  # LAFAN1 names, exported in metres
    assert detect_unit(other, 1650.0) == (0.001, "height:mm")
    assert detect_unit(other, 66.0) == (0.0254, "height:inch")
    assert detect_unit(other, 30.0)[1] == "height:cmu_asf"
