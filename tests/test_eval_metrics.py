"""Metric functions on constructed arrays whose answers are worked out by hand."""

import numpy as np
import pytest

from holodata.core import rotations as rot
from holotrain import metrics as M

# Four bodies, pelvis (body 0) at the origin, not coplanar (so Procrustes has a unique answer).
BODIES = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 3.0]])


def frames(x, T=3):
    return np.tile(np.asarray(x, dtype=np.float64)[None], (T,) + (1,) * np.ndim(x))


def test_body_position_error_is_the_mean_distance_over_bodies():
    ref = frames(BODIES)
    pos = ref.copy()
    pos[:, 1] += [3.0, 4.0, 0.0]  # 5 m off
    pos[:, 2] += [0.0, 0.0, -2.0]  # 2 m off
    np.testing.assert_allclose(M.body_position_error(pos, ref), [7.0 / 4] * 3)


def test_root_relative_error_ignores_a_rigid_move_of_the_whole_robot_but_not_a_limb():
    ref = frames(BODIES)
    yaw = rot.quat_from_axis("z", np.array(np.pi / 2))
    quat_ref = frames([1.0, 0.0, 0.0, 0.0])
    quat = frames(yaw)
    moved = rot.quat_apply(np.broadcast_to(yaw, (3, 4, 4)), ref) + [5.0, -1.0, 0.2]
    np.testing.assert_allclose(M.root_relative_error(moved, quat, ref, quat_ref), 0.0, atol=1e-12)
    assert M.body_position_error(moved, ref)[0] > 1.0
    # In the pelvis frame, body 1 at (1,0,0) becomes (1,0,1): 1 m off on one of four bodies.
    moved[:, 1] += rot.quat_apply(yaw, np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(M.root_relative_error(moved, quat, ref, quat_ref), 0.25, atol=1e-12)


def test_procrustes_removes_scale_rotation_and_translation_but_not_a_mirror():
    ref = frames(BODIES)
    q = rot.quat_from_rotvec(np.array([0.3, -1.1, 0.7]))
    pos = 2.5 * rot.quat_apply(np.broadcast_to(q, (3, 4, 4)), ref) + [1.0, 2.0, -3.0]
    np.testing.assert_allclose(M.procrustes_align(pos, ref), ref, atol=1e-9)
    np.testing.assert_allclose(M.procrustes_error(pos, ref), 0.0, atol=1e-9)
    mirrored = ref * [1.0, 1.0, -1.0]  # a reflection is not a rotation: some error must remain
    assert np.all(M.procrustes_error(mirrored, ref) > 0.1)


def test_procrustes_of_collinear_points_shifted_sideways():
    # Reference on the x axis; the robot is the same segment shifted and stretched ×2: after alignment
    # (scale ½, translation) it lies on the reference exactly.
    ref = frames([[-1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    pos = 2.0 * ref + [0.0, 4.0, 0.0]
    np.testing.assert_allclose(M.procrustes_error(pos, ref), 0.0, atol=1e-9)


def test_joint_error_is_the_mean_absolute_angle_difference():
    ref = np.zeros((2, 3))
    q = np.array([[0.1, -0.3, 0.0], [0.0, 0.0, 0.6]])
    np.testing.assert_allclose(M.joint_error(q, ref), [0.4 / 3, 0.2])


def test_root_velocity_error_is_per_frame_displacement():
    ref = np.zeros((4, 3))
    offset = np.tile([0.5, 0.0, 0.0], (4, 1))  # a constant offset moves nothing
    np.testing.assert_allclose(M.root_velocity_error(offset, ref), 0.0)
    drift = np.arange(4)[:, None] * np.array([0.003, 0.004, 0.0])  # 5 mm per frame
    np.testing.assert_allclose(M.root_velocity_error(drift, ref), [0.005] * 3)


def test_height_failure_frame_uses_the_strict_threshold():
    ref = np.full(5, 0.8)
    assert M.height_failure_frame(np.array([0.8, 0.7, 0.5, 0.56, 0.3]), ref) == 2
    assert M.height_failure_frame(np.array([0.8, 1.05, 0.6, 0.6, 0.8]), ref) is None  # 0.25 is inside
    assert M.height_failure_frame(np.array([0.8, 0.8, 0.8, 0.8, 1.1]), ref) == 4


def clip_arrays(T):
    pos = frames(BODIES, T) + [0.0, 0.0, 0.8]
    quat = frames(frames([1.0, 0.0, 0.0, 0.0], 4), T)
    return pos, quat, np.zeros((T, 29))


def test_clip_metrics_in_report_units():
    T = 5
    ref_pos, ref_quat, ref_q = clip_arrays(T)
    pos = ref_pos + [0.01, 0.0, 0.0]  # every body 10 mm off, no velocity error
    pos[:, :, 0] += 0.002 * np.arange(T)[:, None]  # plus a drift of 2 mm per frame
    q = ref_q + 0.05
    m = M.clip_metrics(pos, ref_quat, q, ref_pos, ref_quat, ref_q, clip_frames=T)
    assert m.frames == T and m.success and m.failure_frame is None
    np.testing.assert_allclose(m.mpkpe_mm, 10.0 + 2.0 * np.mean(np.arange(T)))
    np.testing.assert_allclose(m.mpkpe_local_mm, 0.0, atol=1e-9)
    np.testing.assert_allclose(m.mpkpe_pa_mm, 0.0, atol=1e-9)
    np.testing.assert_allclose(m.mpjpe_rad, 0.05)
    np.testing.assert_allclose(m.root_vel_err_mm_per_frame, 2.0)


def test_clip_metrics_failure_frame_and_truncated_rollouts():
    T = 6
    ref_pos, ref_quat, ref_q = clip_arrays(T)
    fallen = ref_pos[:4].copy()
    fallen[3, :, 2] -= 0.4  # the whole robot 0.4 m low at frame 3: the rollout stopped there
    m = M.clip_metrics(fallen, ref_quat[:4], ref_q[:4], ref_pos[:4], ref_quat[:4], ref_q[:4], clip_frames=T)
    assert not m.success and m.failure_frame == 3 and m.frames == 4
    np.testing.assert_allclose(m.mpkpe_mm, 400.0 / 4)
    # Stopped early for another reason: success needs the whole clip, so it fails at the first missing frame.
    m = M.clip_metrics(ref_pos[:4], ref_quat[:4], ref_q[:4], ref_pos[:4], ref_quat[:4], ref_q[:4],
                       clip_frames=T)
    assert not m.success and m.failure_frame == 4
    with pytest.raises(ValueError):
        M.clip_metrics(ref_pos, ref_quat, ref_q, ref_pos[:4], ref_quat[:4], ref_q[:4], clip_frames=T)
