"""The environment's batched fast paths against straightforward computations of the same terms (no simulation
except for the state gather)."""

from __future__ import annotations

import numpy as np

from holodata.core import rotations as rot
from holodata.core.robot import build_sim_model, g1
from holotrain.env import rewards as R
from holotrain.env.frames import rotation_columns
from holotrain.env.observations import privileged_obs, reference_obs
from holotrain.env.reference import ReferenceFrame, ReferenceWindows
from holotrain.env.sim import BatchedSim, RobotState

N, B, J = 3, 30, 29


def _quats(rng, shape):
    return rot.quat_normalize(rng.normal(size=shape + (4,)))


def _state(rng) -> RobotState:
    return RobotState(
        root_pos_w=rng.normal(size=(N, 3)), root_quat_w=_quats(rng, (N,)), root_lin_vel_w=rng.normal(size=(N, 3)),
        root_ang_vel_b=rng.normal(size=(N, 3)), dof_pos=rng.normal(size=(N, J)), dof_vel=rng.normal(size=(N, J)),
        dof_acc=rng.normal(size=(N, J)), body_pos_w=rng.normal(size=(N, B, 3)), body_quat_w=_quats(rng, (N, B)),
        body_lin_vel_w=rng.normal(size=(N, B, 3)), body_ang_vel_w=rng.normal(size=(N, B, 3)),
        contact_force=rng.uniform(0, 5, size=(N, B)))


def _ref(rng) -> ReferenceFrame:
    return ReferenceFrame(dof_pos=rng.normal(size=(N, J)), dof_vel=rng.normal(size=(N, J)),
                          body_pos_w=rng.normal(size=(N, B, 3)), body_quat_w=_quats(rng, (N, B)),
                          body_lin_vel_w=rng.normal(size=(N, B, 3)), body_ang_vel_w=rng.normal(size=(N, B, 3)))


def _yaw_matrix(q):
    h = rot.quat_yaw(q)
    c, s = np.cos(h), np.sin(h)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_rotation_columns_are_the_matrix_columns():
    q = _quats(np.random.default_rng(0), (4, 5))
    m = rot.quat_to_matrix(q)
    np.testing.assert_allclose(rotation_columns(q), np.stack([m[..., :, 0], m[..., :, 1]], axis=-2), atol=1e-15)


def test_privileged_obs_equals_its_terms_computed_one_by_one():
    rng = np.random.default_rng(1)
    state, ref, anchor = _state(rng), _ref(rng), 15
    out = privileged_obs(state, ref, anchor)
    assert out.shape == (N, 9 + 15 + 15 * B)
    for n in range(N):
        m, m_ref = rot.quat_to_matrix(state.body_quat_w[n]), rot.quat_to_matrix(ref.body_quat_w[n])
        rz_t = _yaw_matrix(state.root_quat_w[n]).T
        rel = m[anchor].T @ m_ref[anchor]
        rows = [m[anchor].T @ (ref.body_pos_w[n, anchor] - state.body_pos_w[n, anchor]), rel[:, 0], rel[:, 1]]
        for pos, mat, lin, ang in [(ref.body_pos_w[n, 0], m_ref[0], ref.body_lin_vel_w[n, 0],
                                    ref.body_ang_vel_w[n, 0])] + [
                (state.body_pos_w[n, b], m[b], state.body_lin_vel_w[n, b], state.body_ang_vel_w[n, b])
                for b in range(B)]:
            heading_mat = rz_t @ mat
            rows += [rz_t @ (pos - state.root_pos_w[n]), heading_mat[:, 0], heading_mat[:, 1], rz_t @ lin,
                     rz_t @ ang]
        np.testing.assert_allclose(out[n], np.concatenate(rows), atol=1e-12)


def test_reference_obs_equals_its_terms_computed_frame_by_frame():
    rng = np.random.default_rng(2)
    T = 20
    w = ReferenceWindows(
        dof_pos=rng.normal(size=(N, T, J)), dof_vel=rng.normal(size=(N, T, J)), root_pos_w=rng.normal(size=(N, T, 3)),
        root_quat_w=_quats(rng, (N, T)), body_pos_w=rng.normal(size=(N, T, B, 3)),
        body_quat_w=_quats(rng, (N, T, B)), body_lin_vel_w=rng.normal(size=(N, T, B, 3)),
        body_ang_vel_w=rng.normal(size=(N, T, B, 3)), valid_length=np.full(N, T), clip_index=np.zeros(N, int),
        start=np.zeros(N, int))
    rows = np.array([2, 0])
    frames = np.array([[3, 4, 5], [17, 18, 19]])
    out = reference_obs(w, rows, frames)
    for i, n in enumerate(rows):
        mats = [rot.quat_to_matrix(w.body_quat_w[n, f, 0]) for f in frames[i]]
        terms = [[m.T @ [0.0, 0.0, -1.0] for m in mats],
                 [m.T @ w.body_lin_vel_w[n, f, 0] for m, f in zip(mats, frames[i], strict=True)],
                 [m.T @ w.body_ang_vel_w[n, f, 0] for m, f in zip(mats, frames[i], strict=True)],
                 [w.dof_pos[n, f] for f in frames[i]], [[w.body_pos_w[n, f, 0, 2]] for f in frames[i]]]
        np.testing.assert_allclose(out[i], np.concatenate([np.ravel(t) for t in terms]), atol=1e-12)


def test_root_frame_terms_of_robot_and_reference_in_one_batch():
    """Stacking the robot and the reference on a leading axis gives each side's own result."""
    rng = np.random.default_rng(3)
    pos, quat = rng.normal(size=(2, N, B, 3)), _quats(rng, (2, N, B))
    key, points = np.array([0, 4, 9, 15, 22]), np.array([15, 22, 28, 5, 11])
    both_pos = R.root_relative_pos(pos[:, :, key], pos[:, :, 0], quat[:, :, 0])
    both_quat = R.root_relative_quat(quat[:, :, key], quat[:, :, 0])
    both_five = R.five_point_local(pos, quat, 0, points, 15, 0.3)
    for side in range(2):
        p, q = pos[side], quat[side]
        m = rot.quat_to_matrix(q[:, 0])
        np.testing.assert_allclose(both_pos[side], np.einsum("nji,nkj->nki", m, p[:, key] - p[:, None, 0]),
                                   atol=1e-12)
        np.testing.assert_allclose(both_quat[side], R.root_relative_quat(q[:, key], q[:, 0]))
        np.testing.assert_allclose(both_five[side], R.five_point_local(p, q, 0, points, 15, 0.3))
        torso = p[:, 15] + np.einsum("nij,j->ni", rot.quat_to_matrix(q[:, 15]), [0.0, 0.0, 0.3])
        np.testing.assert_allclose(both_five[side, :, 0], np.einsum("nji,nj->ni", m, torso - p[:, 0]), atol=1e-12)


def test_state_of_some_environments_is_those_rows_of_the_whole_state():
    spec = g1()
    sim = BatchedSim(build_sim_model(spec), 4, np.arange(1, spec.num_bodies + 1), decimation=2)
    rng = np.random.default_rng(4)
    qpos = np.tile(np.concatenate([[0.0, 0.0, spec.default_root_height, 1.0, 0.0, 0.0, 0.0], spec.default_dof_pos]),
                   (4, 1))
    qpos[:, 7:] += rng.uniform(-0.1, 0.1, size=(4, J))
    sim.set_state(np.arange(4), qpos, rng.normal(scale=0.3, size=(4, 35)))
    sim.step(qpos[:, 7:])
    whole, rows = sim.state(), np.array([3, 1])
    part = sim.state(rows)
    for k, v in whole.__dict__.items():
        np.testing.assert_array_equal(getattr(part, k), v[rows], err_msg=k)
    sim.step(qpos[:, 7:] + 0.1)  # the states already returned are copies, not views of the simulation
    np.testing.assert_array_equal(part.body_pos_w, whole.body_pos_w[rows])
