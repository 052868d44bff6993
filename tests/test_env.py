"""The tracking environment on the real walking clip: reset reproduces the reference, deployment is
deterministic, a PD replay runs and stays finite, and randomisation, delay, time-outs and resets behave."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from holodata.core.errors import HoloError
from holodata.core.robot import g1
from holodata.ingest.convert import convert_file
from holotrain.env import EnvConfig, MotionListSource, TrackingEnv, WeightedSource
from holotrain.env.config import RandomizationConfig, TerminationConfig
from holotrain.env.terrain import HFIELD
from tests.conftest import SHARED_DATA, requires_shared

WALK = SHARED_DATA / "g1_csv" / "walk1_subject1.csv"
pytestmark = requires_shared


@pytest.fixture(scope="module")
def walk():
    m = convert_file(WALK)
    # 8 s of the clip keeps FK and the tests short.
    return m.replace(root_pos_w=m.root_pos_w[:400], root_quat_w=m.root_quat_w[:400], dof_pos=m.dof_pos[:400])


@pytest.fixture(scope="module")
def source(walk):
    return MotionListSource([walk, walk.replace(dof_pos=walk.dof_pos[:120], root_pos_w=walk.root_pos_w[:120],
                                                root_quat_w=walk.root_quat_w[:120])])


def pd_replay_action(env: TrackingEnv) -> np.ndarray:
    """a = (q_ref(next frame) − q0)/s: joint targets on the reference, the trivial open-loop tracker."""
    w = env.windows
    f = np.minimum(env.step_count + 1, w.valid_length - 1)
    return (w.dof_pos[np.arange(env.num_envs), f] - env.default_dof_pos) / env.action_scale


def test_sources_cut_and_pad_windows(source):
    w = source.sample_windows(6, 200, np.random.default_rng(0))
    assert w["dof_pos"].shape == (6, 200, 29) and w["body_quat_w"].shape == (6, 200, 30, 4)
    short = w["clip_index"] == 1
    assert np.all(w["valid_length"][short] == 120) and np.all(w["valid_length"][~short] == 200)
    whole = source.whole_clips([0, 1])
    assert whole["dof_pos"].shape[1] == 400 and whole["valid_length"].tolist() == [400, 120]
    np.testing.assert_array_equal(whole["dof_pos"][1, 119], whole["dof_pos"][1, 399])  # padded by holding


def test_reset_reproduces_the_reference_pose(source):
    env = TrackingEnv(source, EnvConfig.deployment(num_envs=2))
    whole = source.whole_clips([0, 1])
    out = env.reset(whole)
    s = env.sim.state()
    np.testing.assert_allclose(s.body_pos_w, whole["body_pos_w"][:, 0], atol=1e-6)
    np.testing.assert_allclose(np.abs(np.sum(s.body_quat_w * whole["body_quat_w"][:, 0], -1)), 1.0, atol=1e-6)
    np.testing.assert_allclose(s.dof_vel, whole["dof_vel"][:, 0], atol=1e-9)
    np.testing.assert_allclose(s.body_lin_vel_w[:, 0], whole["body_lin_vel_w"][:, 0, 0], atol=1e-9)
    np.testing.assert_allclose(s.body_ang_vel_w[:, 0], whole["body_ang_vel_w"][:, 0, 0], atol=1e-9)
    lay = env.layout.terms
    a, b = lay["joint_pos"]
    np.testing.assert_allclose(out.obs[:, a:b], whole["dof_pos"][:, 0] - g1().default_dof_pos, atol=1e-9)
    a, b = lay["ref_joint_pos"]
    np.testing.assert_allclose(out.obs[:, a:a + 29], whole["dof_pos"][:, 0], atol=1e-9)  # frame t first
    np.testing.assert_allclose(out.obs[:, a + 29 * 10:b], whole["dof_pos"][:, 10], atol=1e-9)
    # The reference at its own start: the privileged anchor difference is zero.
    np.testing.assert_allclose(out.critic_obs[:, env.obs_dim:env.obs_dim + 3], 0.0, atol=1e-6)
    np.testing.assert_allclose(out.critic_obs[:, :env.obs_dim], out.obs)  # no noise in deployment
    np.testing.assert_allclose(out.aux.ref_key_body_pos, out.aux.robot_key_body_pos, atol=1e-6)
    env.close()


def test_body_velocities_match_mujoco(source):
    env = TrackingEnv(source, EnvConfig.deployment(num_envs=1))
    env.reset(source.whole_clips([0]))
    for _ in range(5):
        env.step(pd_replay_action(env))
    s = env.sim.state()
    m, d = env.sim.models[0], env.sim.datas[0]
    v = np.zeros(6)
    for k, name in enumerate(env.spec.body_names):
        # XBODY: at the body frame origin (BODY would be its centre of mass).
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_XBODY, m.body(name).id, v, 0)
        np.testing.assert_allclose(s.body_ang_vel_w[0, k], v[:3], atol=1e-9)
        np.testing.assert_allclose(s.body_lin_vel_w[0, k], v[3:], atol=1e-9)
    np.testing.assert_allclose(s.body_lin_vel_w[0, 0], d.qvel[:3], atol=1e-9)
    env.close()


def test_pd_replay_on_the_walking_clip_runs_and_stays_finite(source):
    env = TrackingEnv(source, EnvConfig.deployment(num_envs=1))
    env.reset(source.whole_clips([0]))
    rewards, kb = [], []
    for _ in range(120):
        out = env.step(pd_replay_action(env))
        for arr in (out.obs, out.critic_obs, out.reward, out.aux.base_lin_vel, out.aux.robot_key_body_pos):
            assert np.all(np.isfinite(arr))
        rewards.append(out.reward[0])
        kb.append(out.reward_terms["key_body_pos"][0])
    # Joint targets on the reference keep the key bodies near it while the robot is up (the first second).
    assert np.mean(kb[:50]) > 0.8
    assert np.all(np.isfinite(rewards))
    env.close()


def test_deployment_is_deterministic(source):
    def run():
        env = TrackingEnv(source, EnvConfig.deployment(num_envs=2), seed=123)
        out = env.reset(source.whole_clips([0, 1]))
        obs, rew, dones = [out.obs], [], 0
        rng = np.random.default_rng(7)
        for _ in range(130):  # past clip 1's end (119 steps): its episode ends and restarts at frame 0
            out = env.step(pd_replay_action(env) + 0.1 * rng.normal(size=(2, 29)))
            obs.append(out.obs)
            rew.append(out.reward)
            dones += int(out.done.sum())
        env.close()
        return np.array(obs), np.array(rew), dones

    a, ra, dones = run()
    b, rb, _ = run()
    assert dones >= 1
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(ra, rb)


def test_clip_end_is_a_time_out_and_restarts_the_clip(source):
    env = TrackingEnv(source, EnvConfig.deployment(num_envs=1, terminations=TerminationConfig(enabled=False)))
    first = env.reset(source.whole_clips([1]))
    for k in range(119):
        out = env.step(pd_replay_action(env))
        assert out.truncated[0] == (k == 118) and not out.terminated[0]
    assert out.episode_length[0] == 119
    np.testing.assert_allclose(out.obs, first.obs, atol=1e-9)  # back at frame 0 of the same clip
    assert not np.allclose(out.final_obs, out.obs)
    assert env.step_count[0] == 0
    env.close()


def test_failure_is_a_termination_not_a_time_out(source):
    env = TrackingEnv(source, EnvConfig.deployment(num_envs=1))
    env.reset(source.whole_clips([0]))
    out = None
    for _ in range(100):
        out = env.step(np.full((1, 29), 5.0))  # every joint driven far off: the robot falls
        if out.done[0]:
            break
    assert out.terminated[0] and not out.truncated[0]
    assert any(v[0] for v in out.failure_terms.values())
    env.close()


def test_training_mode_randomises_and_times_out(source):
    cfg = EnvConfig(num_envs=4, episode_steps=6, num_threads=2, terminations=TerminationConfig(enabled=False))
    env = TrackingEnv(source, cfg, seed=0)
    out = env.reset()
    nominal = env.model
    kp = np.array([m.actuator_gainprm[:, 0] for m in env.sim.models])
    np.testing.assert_allclose(kp / nominal.actuator_gainprm[:, 0], env.physics.kp_scale)
    np.testing.assert_allclose(np.array([-m.actuator_biasprm[:, 2] for m in env.sim.models])
                               / -nominal.actuator_biasprm[:, 2], env.physics.kd_scale)
    friction = [m.geom_friction[0, 0] for m in env.sim.models]
    assert len(set(friction)) == 4
    torso = nominal.body("torso_link").id
    np.testing.assert_allclose(env.sim.models[0].body_ipos[torso] - nominal.body_ipos[torso],
                               env.physics.torso_com[0])
    heights = env.sim.models[0].hfield_data
    assert nominal.hfield(HFIELD).id == 0 and heights.max() > 0.0
    assert set(env.delay.tolist()) <= {0, 1, 2}
    assert not np.allclose(out.obs, out.critic_obs[:, :env.obs_dim])  # actor noise
    for _ in range(6):
        out = env.step(pd_replay_action(env))
    assert out.truncated.all() and not out.terminated.any()
    assert np.all(env.step_count == 0) and np.all(out.episode_length == 6)
    env.close()


def test_action_delay_holds_old_targets(source):
    cfg = EnvConfig(num_envs=1, num_threads=1, randomization=RandomizationConfig(terrain_height=(0.0, 0.0)))
    env = TrackingEnv(source, cfg, seed=0)
    env.reset()
    env.delay[:] = 2
    # Until the first action arrives, the targets are the reference's frame-0 joint angles (not q0).
    first = env.windows.dof_pos[0, 0]
    acts = [np.full((1, 29), v) for v in (0.1, 0.2, 0.3)]
    expect = [first, first, env.default_dof_pos[0] + env.action_scale * 0.1]
    for a, e in zip(acts, expect, strict=True):
        env.step(a)
        np.testing.assert_allclose(env.sim.datas[0].ctrl, e)
    env.close()


def test_reset_holds_the_reference_action(source):
    """The first step's action-rate penalty is zero for the action that commands the reference: the previous
    action at a reset reproduces frame 0 (before, it was 0, which made the reference action cost 67 there)."""
    for offset in ("default", "reference"):
        cfg = EnvConfig(num_envs=2, num_threads=1, action_offset=offset, randomization=RandomizationConfig(
            enabled=False))
        env = TrackingEnv(source, cfg, seed=0)
        env.reset()
        w = env.windows
        if offset == "default":
            action = (w.dof_pos[:, 0] - env.default_dof_pos) / env.action_scale
        else:
            action = np.zeros((2, 29))
        out = env.step(action)
        np.testing.assert_allclose(out.reward_terms["action_rate"], 0.0, atol=1e-9)
        env.close()


def test_residual_actions_command_the_next_reference_frame(source):
    cfg = EnvConfig(num_envs=1, num_threads=1, action_offset="reference",
                    randomization=RandomizationConfig(enabled=False))
    env = TrackingEnv(source, cfg, seed=0)
    env.reset()
    a = np.full((1, 29), 0.1)
    env.step(a)
    np.testing.assert_allclose(env.sim.datas[0].ctrl, env.windows.dof_pos[0, 1] + env.action_scale * 0.1)
    env.close()


def test_windows_at_another_rate_are_refused(walk):
    slow = MotionListSource([walk.replace(fps=30.0)])
    env = TrackingEnv(slow, EnvConfig(num_envs=1, num_threads=1))
    with pytest.raises(HoloError, match="30 fps"):
        env.reset()
    env.close()


def test_a_packed_motiondb_plugs_in_as_the_reference_source(walk, tmp_path):
    from holodata.formats.holonpz import write_holomotion_npz
    from holodata.pack.motiondb import MotionDB
    from holodata.pack.writer import pack

    npz = [write_holomotion_npz(tmp_path / f"walk{i}.npz", walk.with_bodies()) for i in range(2)]
    pack(npz, tmp_path / "db", with_bodies=True)
    with MotionDB(tmp_path / "db") as db:
        only_second = WeightedSource(db, clip_weights=[0.0, 1.0])
        assert np.all(only_second.sample_windows(8, 50, np.random.default_rng(0))["clip_index"] == 1)
        env = TrackingEnv(db, EnvConfig(num_envs=2, episode_steps=40, num_threads=1), seed=3)
        env.reset()
        s = env.sim.state()
        # Episodes start on the database's frames (up to float32 storage and the initial perturbation).
        start = env.windows.start
        assert np.all(np.abs(s.dof_pos - walk.dof_pos[start]) <= 0.1 + 1e-5)
        np.testing.assert_allclose(env.windows.dof_pos[:, 0], walk.dof_pos[start], atol=1e-5)
        for _ in range(10):
            out = env.step(pd_replay_action(env))
            assert np.all(np.isfinite(out.obs)) and np.all(np.isfinite(out.reward))
        env.close()


def test_pushes_add_world_frame_root_velocity():
    from holodata.core import rotations as rot
    from holodata.core.robot import build_sim_model
    from holotrain.env.sim import BatchedSim

    spec = g1()
    model = build_sim_model(spec)
    sim = BatchedSim(model, 1, [model.body(b).id for b in spec.body_names], decimation=4)
    qpos = np.zeros((1, model.nq))
    qpos[0, 2] = 1.0
    qpos[0, 3:7] = rot.quat_mul(rot.quat_from_axis("z", 1.0), rot.quat_from_axis("x", 0.5))  # yawed, rolled
    qpos[0, 7:] = spec.default_dof_pos
    sim.set_state(np.array([0]), qpos, np.zeros((1, model.nv)))
    sim.add_root_velocity(np.array([0]), np.array([[0.5, 0.0, 0.0]]), np.array([[0.0, 0.0, 0.78]]))
    sim.set_state(np.array([0]), sim.datas[0].qpos[None].copy(), sim.datas[0].qvel[None].copy())
    s = sim.state()
    np.testing.assert_allclose(s.root_lin_vel_w[0], [0.5, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(s.body_ang_vel_w[0, 0], [0.0, 0.0, 0.78], atol=1e-12)
    sim.close()


def test_terrain_model_keeps_the_sim_model_dynamics_and_bounds_its_heights():
    from holodata.core.robot import build_sim_model
    from holotrain.env.terrain import build_terrain_model, set_terrain

    spec = g1()
    flat = build_sim_model(spec)
    rough = build_terrain_model(spec, 0.005, cell=0.1, half_extent=4.0, max_height=0.04)
    for name in ("actuator_gainprm", "actuator_biasprm", "actuator_forcerange", "actuator_trnid", "dof_armature",
                 "body_mass"):
        np.testing.assert_array_equal(getattr(rough, name), getattr(flat, name), err_msg=name)
    assert rough.opt.timestep == flat.opt.timestep and rough.opt.integrator == flat.opt.integrator
    set_terrain(rough, np.random.default_rng(0), 0.03, np.array([1.0, -2.0]))
    h = rough.hfield(HFIELD)
    z = rough.hfield_data * h.size[2] + rough.geom(HFIELD).pos[2]
    assert z.min() >= -0.015 - 1e-6 and z.max() <= 0.015 + 1e-6 and z.max() - z.min() > 0.025
    np.testing.assert_allclose(rough.geom(HFIELD).pos[:2], [1.0, -2.0])
    # The robot dropped onto it lands on the height field, not on the plane beneath.
    d = mujoco.MjData(rough)
    d.qpos[:3] = [1.0, -2.0, spec.default_root_height + 0.05]
    d.qpos[3] = 1.0
    d.qpos[7:] = spec.default_dof_pos
    d.ctrl[:] = spec.default_dof_pos
    mujoco.mj_step(rough, d, nstep=60)
    field = rough.geom(HFIELD).id
    assert d.ncon > 0
    assert field in set(d.contact.geom1[:d.ncon].tolist()) | set(d.contact.geom2[:d.ncon].tolist())
