"""Reward, termination, observation-layout and randomisation terms of holotrain.env on constructed states
with known answers (no simulation)."""

from __future__ import annotations

import json

import numpy as np

from holodata.core import rotations as rot
from holotrain.env import rewards as R
from holotrain.env import terminations as T
from holotrain.env.config import EnvConfig, ObservationConfig, RandomizationConfig, RewardConfig, TerminationConfig
from holotrain.env.frames import heading_to_local, projected_gravity, rot6d, rotate, rotation_columns, to_local
from holotrain.env.observations import ObsLayout
from holotrain.env.randomization import perturb_initial_state, restitution_to_damping_ratio, sample_physics
from holotrain.env.reference import ReferenceFrame
from holotrain.env.sim import RobotState

ID = np.array([1.0, 0.0, 0.0, 0.0])


def yaw(a):
    return rot.quat_from_axis("z", np.asarray(a, dtype=float))


def test_frame_transforms_match_the_rotation_matrix():
    rng = np.random.default_rng(0)
    q = rot.quat_normalize(rng.normal(size=(5, 4)))
    v = rng.normal(size=(5, 3))
    m = rot.quat_to_matrix(q)
    np.testing.assert_allclose(rotate(q, v), np.einsum("nij,nj->ni", m, v), atol=1e-12)
    np.testing.assert_allclose(to_local(q, v), np.einsum("nji,nj->ni", m, v), atol=1e-12)
    np.testing.assert_allclose(rot6d(q), np.concatenate([m[:, :, 0], m[:, :, 1]], -1), atol=1e-12)
    np.testing.assert_allclose(projected_gravity(ID[None]), [[0, 0, -1]])
    # Pitched forward by 90°, gravity points along the body's +x... (R_yᵀ(π/2)·(0,0,−1) = (1, 0, 0)).
    np.testing.assert_allclose(projected_gravity(rot.quat_from_axis("y", np.pi / 2)[None]), [[1, 0, 0]],
                               atol=1e-12)
    heading = rng.uniform(-3, 3, size=5)
    hq = yaw(heading)
    vb = rng.normal(size=(5, 7, 3))
    np.testing.assert_allclose(heading_to_local(heading, vb), to_local(hq[:, None], vb), atol=1e-12)
    qb = rot.quat_normalize(rng.normal(size=(5, 7, 4)))
    np.testing.assert_allclose(heading_to_local(heading, rotation_columns(qb)).reshape(5, 7, 6),
                               rot6d(rot.quat_mul(rot.quat_conj(hq)[:, None], qb)), atol=1e-12)


def test_root_relative_positions_and_rotations():
    root_q = yaw([np.pi / 2])
    p = R.root_relative_pos(np.array([[[0.0, 1.0, 0.5]]]), np.zeros((1, 3)), root_q)
    np.testing.assert_allclose(p, [[[1.0, 0.0, 0.5]]], atol=1e-12)
    q = R.root_relative_quat(yaw([[np.pi / 2 + 0.3]]), root_q)
    np.testing.assert_allclose(rot.quat_angle_between(q, yaw([[0.3]])), 0.0, atol=1e-7)


def test_tracking_kernels_at_known_errors():
    n, b = 2, 4
    p = np.zeros((n, b, 3))
    assert R.alive(3).tolist() == [1.0, 1.0, 1.0]
    np.testing.assert_allclose(R.key_body_pos(p, p, 0.3), 1.0)
    np.testing.assert_allclose(R.key_body_pos(p + [0.3, 0, 0], p, 0.3), np.exp(-1.0))
    # Error 0.3 m on half the bodies: mean squared error 0.045 → exp(−0.5).
    half = p.copy()
    half[:, :2, 2] = 0.3
    np.testing.assert_allclose(R.key_body_pos(half, p, 0.3), np.exp(-0.5))
    q = np.broadcast_to(ID, (n, 2, 4)).copy()
    q2 = q.copy()
    q2[:, 0] = rot.quat_from_axis("x", 0.4)
    np.testing.assert_allclose(R.key_body_rot(q2, q, 0.4), np.exp(-0.5))
    np.testing.assert_allclose(R.key_body_rot(-q, q, 0.4), 1.0)  # q and −q are one rotation
    np.testing.assert_allclose(R.key_body_vel(p + [0, 1.0, 0], p, 1.0), np.exp(-1.0))
    np.testing.assert_allclose(R.key_body_vel(p + [0, 0, 3.14], p, 3.14), np.exp(-1.0))


def test_velocity_ratio():
    v, ref = np.array([[1.0, 0.0, 0.0]]), np.array([[0.9, 0.0, 0.0]])
    np.testing.assert_allclose(R.velocity_ratio(v, ref, 0.1), 0.1)
    np.testing.assert_allclose(R.root_vel_ratio(v, ref, 0.1, 1.0), np.exp(-0.01))
    # A standing reference: the error is measured against ε alone.
    np.testing.assert_allclose(R.root_vel_ratio(np.array([[0.1, 0, 0]]), np.zeros((1, 3)), 0.1, 1.0),
                               np.exp(-1.0))


def test_five_point_torso_offset_follows_torso_tilt():
    bodies = np.zeros((1, 3, 3))
    bodies[0, 1] = [0.0, 0.0, 0.1]  # torso above the pelvis (body 0)
    bodies[0, 2] = [0.0, 0.2, -0.5]
    quats = np.broadcast_to(ID, (1, 3, 4)).copy()
    pts = np.array([1, 2])
    upright = R.five_point_local(bodies, quats, 0, pts, torso=1, torso_offset=0.3)
    np.testing.assert_allclose(upright[0], [[0, 0, 0.4], [0, 0.2, -0.5]], atol=1e-12)
    quats[0, 1] = rot.quat_from_axis("y", np.pi / 2)  # torso pitched 90°: its z axis is world +x
    pitched = R.five_point_local(bodies, quats, 0, pts, torso=1, torso_offset=0.3)
    np.testing.assert_allclose(pitched[0, 0], [0.3, 0, 0.1], atol=1e-12)
    local = np.zeros((1, 5, 3))
    np.testing.assert_allclose(R.five_point(local + [0, 0, 0.1], local, 0.1), np.exp(-1.0))


def test_penalty_terms():
    np.testing.assert_allclose(R.action_rate(np.array([[1.0, 2.0, 0.0]]), np.zeros((1, 3))), 5.0)
    np.testing.assert_allclose(R.joint_acc(np.array([[3.0, 4.0]])), 25.0)
    lo, hi = np.array([-1.0, -1.0, 0.0]), np.array([1.0, 1.0, 2.0])
    assert R.joint_limit(np.array([[0.0, 1.0, 2.0], [-1.5, 1.2, 3.0]]), lo, hi).tolist() == [0.0, 3.0]
    allowed = np.array([False, True, True, False])
    force = np.array([[5.0, 100.0, 100.0, 0.5], [1.0, 0.0, 0.0, 2.0]])
    assert R.undesired_contacts(force, allowed, 1.0).tolist() == [1.0, 1.0]


def _state_and_ref(nb=30, nj=29):
    """A standing pose as both robot state and reference, bodies spread out so that frames matter."""
    rng = np.random.default_rng(1)
    pos = rng.normal(size=(1, nb, 3)) * 0.3 + [0, 0, 0.8]
    quat = rot.quat_normalize(rng.normal(size=(1, nb, 4)))
    lin, ang = rng.normal(size=(1, nb, 3)), rng.normal(size=(1, nb, 3))
    dof = np.zeros((1, nj))
    state = RobotState(root_pos_w=pos[:, 0], root_quat_w=quat[:, 0], root_lin_vel_w=lin[:, 0],
                       root_ang_vel_b=to_local(quat[:, 0], ang[:, 0]), dof_pos=dof.copy(), dof_vel=dof.copy(),
                       dof_acc=dof.copy(),
                       body_pos_w=pos, body_quat_w=quat, body_lin_vel_w=lin, body_ang_vel_w=ang,
                       contact_force=np.zeros((1, nb)))
    ref = ReferenceFrame(dof_pos=dof.copy(), dof_vel=dof.copy(), body_pos_w=pos.copy(), body_quat_w=quat.copy(),
                         body_lin_vel_w=lin.copy(), body_ang_vel_w=ang.copy())
    return state, ref


def _bodies(nb=30, nj=29):
    allowed = np.zeros(nb, dtype=bool)
    allowed[[6, 12]] = True
    return R.RewardBodies(key=np.arange(14), five_point=np.array([15, 6, 12, 22, 29]), torso=15,
                          anchor=15, allowed_contacts=allowed, dof_lower=-np.ones(nj), dof_upper=np.ones(nj))


def test_perfect_tracking_earns_every_tracking_weight():
    cfg = RewardConfig()
    state, ref = _state_and_ref()
    a = np.full((1, 29), 0.3)
    total, terms = R.compute_rewards(cfg, _bodies(), state, ref, a, a)
    for name in ("alive", "key_body_pos", "key_body_rot", "key_body_lin_vel", "key_body_ang_vel",
                 "root_lin_vel_ratio", "root_ang_vel_ratio", "five_point", "anchor_pos"):
        np.testing.assert_allclose(terms[name], 1.0, err_msg=name)
    for name in ("action_rate", "joint_acc", "joint_limit", "undesired_contacts"):
        np.testing.assert_allclose(terms[name], 0.0, err_msg=name)
    np.testing.assert_allclose(total, 0.1 + 6 * 1.0 + 2.0)


def test_weights_apply_to_penalties():
    cfg = RewardConfig()
    state, ref = _state_and_ref()
    state.contact_force[0, 3] = 10.0  # one undesired contact
    state.dof_pos[0, 0] = 2.0  # one joint past its limit
    prev = np.zeros((1, 29))
    a = prev.copy()
    a[0, 0] = 1.0  # action rate 1
    total, terms = R.compute_rewards(cfg, _bodies(), state, ref, a, prev)
    assert terms["undesired_contacts"][0] == 1.0 and terms["joint_limit"][0] == 1.0
    np.testing.assert_allclose(total, 8.1 - 0.1 - 10.0 - 0.2)
    # A whole-body offset moves nothing root-relative: the key-body terms stay at 1.
    shifted = RobotState(**{**state.__dict__, "body_pos_w": state.body_pos_w + [1.0, 2.0, 0.0]})
    _, terms = R.compute_rewards(cfg, _bodies(), shifted, ref, a, a)
    np.testing.assert_allclose(terms["key_body_pos"], 1.0)
    np.testing.assert_allclose(terms["five_point"], 1.0)
    # Only the world-frame anchor term sees it: exp(−‖(1, 2, 0)‖² / 0.3²).
    np.testing.assert_allclose(terms["anchor_pos"], np.exp(-5.0 / 0.09))
    _, near = R.compute_rewards(RewardConfig(), _bodies(), RobotState(
        **{**state.__dict__, "body_pos_w": state.body_pos_w + [0.3, 0.0, 0.0]}), ref, a, a)
    np.testing.assert_allclose(near["anchor_pos"], np.exp(-1.0))


def test_gravity_termination_threshold():
    # ‖g − ĝ‖ = 2 sin(θ/2) for a tilt θ: 0.8 is reached at θ = 2 asin(0.4) ≈ 0.8230 rad.
    ref = np.broadcast_to(ID, (2, 4))
    tilt = rot.quat_from_axis("x", np.array([0.80, 0.85]))
    assert T.gravity_deviation(tilt, ref, 0.8).tolist() == [False, True]
    # Yaw alone does not change the projected gravity.
    assert not T.gravity_deviation(yaw([2.0]), ref[:1], 0.8)[0]


def test_height_and_drift_terminations():
    z_ref = np.zeros((3, 5))
    z = z_ref.copy()
    z[1, 3] = 0.24
    z[2, 4] = -0.26
    assert T.key_body_height(z, z_ref, 0.25).tolist() == [False, False, True]
    p_ref = np.zeros((3, 3))
    p = np.array([[0.2, 0.0, 0.0], [0.15, 0.0, 0.2], [0.0, 0.26, 0.0]])  # 0.2, 0.25, 0.26 m
    assert T.pelvis_drift(p, p_ref, 0.25).tolist() == [False, False, True]


def test_compute_failures_and_disabling():
    state, ref = _state_and_ref()
    state.body_pos_w[0, 0, 2] += 0.3  # pelvis 30 cm too high: height and drift fail, gravity does not
    hb = np.array([0, 6, 12, 22, 29])
    failed, terms = T.compute_failures(TerminationConfig(), hb, state, ref)
    assert failed[0] and terms["key_body_height"][0] and terms["pelvis_drift"][0] and not terms["gravity"][0]
    failed, terms = T.compute_failures(TerminationConfig(enabled=False), hb, state, ref)
    assert not failed[0] and not any(v[0] for v in terms.values())


def test_an_exploded_simulation_always_fails():
    state, ref = _state_and_ref()
    hb = np.array([0, 6, 12, 22, 29])
    assert T.simulation_unstable(np.array([[99.0] * 29, [0.0] * 28 + [101.0], [np.nan] * 29]), 100.0).tolist() \
        == [False, True, True]
    state.dof_vel[0, 3] = 5e4  # what a blown-up step looks like, in an otherwise perfect pose
    failed, terms = T.compute_failures(TerminationConfig(enabled=False), hb, state, ref)
    assert failed[0] and terms["unstable"][0] and not terms["gravity"][0]


def test_observation_layout():
    lay = ObsLayout(num_dofs=29, num_bodies=30, horizon=10)
    assert (lay.proprio_dim, lay.ref_dim, lay.obs_dim, lay.priv_dim) == (93, 429, 522, 474)
    assert lay.ref_slice == (93, 522) and lay.critic_dim == 996
    terms = lay.terms
    assert terms["ref_gravity"][0] == lay.ref_slice[0] and terms["ref_height"][1] == lay.obs_dim
    widths = [b - a for a, b in terms.values()]
    assert sum(widths) == lay.obs_dim and all(w > 0 for w in widths)
    scale = lay.noise_scale(ObservationConfig())
    a, b = terms["prev_action"]
    assert np.all(scale[a:b] == 0.0)
    a, b = terms["joint_vel"]
    assert np.all(scale[a:b] == 0.5)
    a, b = terms["ref_joint_pos"]
    assert np.all(scale[a:b] == 0.05)


def test_restitution_mapping():
    assert restitution_to_damping_ratio(np.array([0.0]))[0] == 1.0
    for e in (0.1, 0.5):
        z = restitution_to_damping_ratio(np.array([e]))[0]
        np.testing.assert_allclose(np.exp(-z * np.pi / np.sqrt(1 - z * z)), e)


def test_physics_draws_are_in_range_and_nominal_when_disabled():
    cfg = RandomizationConfig()
    p = sample_physics(cfg, 200, 29, np.random.default_rng(0))
    assert np.all((p.kp_scale >= 0.9) & (p.kp_scale <= 1.1)) and np.all(np.abs(p.default_dof_offset) <= 0.01)
    assert np.all((p.friction >= 0.3) & (p.friction <= 1.6)) and np.all(p.terrain_amplitude <= 0.04)
    assert np.all((p.pelvis_mass >= -1.0) & (p.pelvis_mass <= 2.0)) and np.all(np.abs(p.torso_com[:, 0]) <= 0.075)
    assert p.kp_scale.std() > 0.03  # actually drawn, not constant
    off = sample_physics(RandomizationConfig(enabled=False), 3, 29, np.random.default_rng(0))
    assert np.all(off.kp_scale == 1.0) and np.all(off.friction == 1.0) and np.all(off.terrain_amplitude == 0)


def test_initial_state_perturbation_bounds():
    cfg = RandomizationConfig()
    n = 500
    qpos = np.zeros((n, 36))
    qpos[:, 3] = 1.0
    qvel = np.zeros((n, 35))
    lo, hi = -np.full(29, 0.05), np.full(29, 1.0)
    p, v = perturb_initial_state(cfg, qpos, qvel, lo, hi, np.random.default_rng(0))
    assert np.all(np.abs(p[:, :2]) <= 0.05) and np.all(np.abs(p[:, 2]) <= 0.01)
    assert np.all(p[:, 7:] >= lo) and np.all(p[:, 7:] <= hi) and p[:, 7:].max() > 0.09
    assert np.all(np.abs(v[:, :2]) <= 0.5) and np.all(np.abs(v[:, 2]) <= 0.2) and np.all(v[:, 3:] == 0)
    yaw_ = rot.quat_yaw(p[:, 3:7])
    assert np.all(np.abs(yaw_) <= 0.2 + 1e-9) and np.abs(yaw_).max() > 0.15
    np.testing.assert_allclose(np.linalg.norm(p[:, 3:7], axis=1), 1.0)
    same = perturb_initial_state(RandomizationConfig(enabled=False), qpos, qvel, lo, hi, None)
    assert same[0] is qpos and same[1] is qvel


def test_config_round_trips_through_json():
    cfg = EnvConfig.deployment(num_envs=3)
    back = EnvConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert back == cfg and back.randomization.pd_gain_scale == (0.9, 1.1)
    assert not back.randomization.enabled and not back.obs.noise and back.fixed_windows
