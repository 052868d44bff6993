import mujoco
import numpy as np
import pytest

from holodata.core.errors import HoloError
from holodata.core.robot import G1_JOINT_NAMES, build_kinematic_model, build_sim_model, g1

# The peers' G1 table (HoloMotion, mjlab): kp, kd, effort, action scale per motor.
TABLE = {
    "left_hip_pitch_joint": (40.18, 2.558, 88, 0.548),
    "left_knee_joint": (99.10, 6.309, 139, 0.351),
    "left_ankle_roll_joint": (28.50, 1.814, 50, 0.439),
    "waist_pitch_joint": (28.50, 1.814, 50, 0.439),
    "waist_yaw_joint": (40.18, 2.558, 88, 0.548),
    "right_elbow_joint": (14.25, 0.907, 25, 0.439),
    "right_wrist_roll_joint": (14.25, 0.907, 25, 0.439),
    "right_wrist_yaw_joint": (16.78, 1.068, 5, 0.075),
}


def test_joint_order_and_gains_match_the_table():
    s = g1()
    assert s.joint_names == G1_JOINT_NAMES and s.num_dofs == 29 and s.num_bodies == 30
    assert s.body_names[0] == "pelvis"
    for name, (kp, kd, effort, scale) in TABLE.items():
        j = s.joint_names.index(name)
        assert s.kp[j] == pytest.approx(kp, abs=0.01)
        assert s.kd[j] == pytest.approx(kd, abs=0.001)
        assert s.effort_limit[j] == effort
        assert s.action_scale[j] == pytest.approx(scale, abs=0.001)


def test_the_spec_is_built_once_per_process_however_it_is_asked_for():
    # Every stage asks for it, some as g1(), some passing their robot_xml (None by default): one model load
    # (~0.2 s and tens of MB per worker process), not one per spelling.
    assert g1() is g1(None) is g1(robot_xml=None)


def test_default_pose_stands_on_the_floor():
    s = g1()
    assert s.default_dof_pos[s.joint_names.index("left_knee_joint")] == pytest.approx(0.669)
    assert s.default_dof_pos[s.joint_names.index("right_shoulder_roll_joint")] == pytest.approx(-0.2)
    assert 0.70 < s.default_root_height < 0.80
    assert len(s.foot_geoms) == 8


def test_sim_model_replaces_menagerie_actuators_with_pd_gains():
    s = g1()
    m = build_sim_model(s)
    assert m.opt.timestep == 0.005 and m.nu == 29
    np.testing.assert_allclose(m.actuator_gainprm[:, 0], s.kp)
    np.testing.assert_allclose(m.actuator_biasprm[:, 1], -s.kp)
    np.testing.assert_allclose(m.actuator_biasprm[:, 2], -s.kd)
    np.testing.assert_allclose(m.actuator_forcerange[:, 1], s.effort_limit)
    np.testing.assert_allclose(m.dof_armature[6:], s.armature)
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor") >= 0
    # PD law: one step from rest with a 0.1 rad target offset gives tau = kp * 0.1 (no velocity yet).
    d = mujoco.MjData(m)
    d.qpos[2], d.qpos[3] = 1.0, 1.0
    d.ctrl[:] = d.qpos[7:] + 0.1
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.actuator_force, np.minimum(s.kp * 0.1, s.effort_limit), rtol=1e-9)


def test_sim_model_keeps_the_collision_geometry_and_dynamics_at_a_fifth_of_the_memory():
    full, sim = build_kinematic_model(g1()), build_sim_model(g1())
    assert sim.nbuffer < full.nbuffer / 4
    assert all(sim.geom_contype[i] or sim.geom_conaffinity[i] for i in range(sim.ngeom))
    for b in range(full.nbody):
        name = full.body(b).name
        np.testing.assert_allclose(sim.body(name).mass, full.body(b).mass)
        np.testing.assert_allclose(sim.body(name).inertia, full.body(b).inertia)
    # Every pair of colliding geoms is as far apart in both models (the hull vertices keep their placement).
    # The sim model's geoms are the full model's colliding ones, in the same order.
    colliding = [i for i in range(full.ngeom) if full.geom_contype[i] or full.geom_conaffinity[i]]
    assert sim.ngeom == len(colliding) and list(sim.geom_bodyid) == list(full.geom_bodyid[colliding])
    pairs = [(k, j) for k in range(sim.ngeom) for j in range(k + 1, sim.ngeom)]
    rng = np.random.default_rng(0)
    df, ds = mujoco.MjData(full), mujoco.MjData(sim)
    for _ in range(3):
        q = full.qpos0.copy()
        q[7:] = rng.uniform(full.jnt_range[1:, 0], full.jnt_range[1:, 1])
        for m, d in ((full, df), (sim, ds)):
            d.qpos[:] = q
            mujoco.mj_kinematics(m, d)
        for a, b in pairs:
            dist_full = mujoco.mj_geomDistance(full, df, colliding[a], colliding[b], 0.3, None)
            dist_sim = mujoco.mj_geomDistance(sim, ds, a, b, 0.3, None)
            assert dist_sim == pytest.approx(dist_full, abs=2e-4), (a, b)


def test_models_build_from_an_mjcf_without_actuators(tmp_path):
    s = g1()
    xml = s.xml_path.read_text()
    cut = lambda text, tag: text[: text.index(f"<{tag}>")] + text[text.index(f"</{tag}>") + len(tag) + 3:]  # noqa: E731
    xml = cut(cut(xml, "actuator"), "keyframe")
    xml = xml.replace('meshdir="assets"', f'meshdir="{s.xml_path.parent / "assets"}"')
    bare = tmp_path / "g1_bare.xml"
    bare.write_text(xml)
    s2 = g1(str(bare))
    assert mujoco.MjModel.from_xml_path(str(bare)).nu == 0
    assert build_kinematic_model(s2).nu == 0
    assert build_sim_model(s2).nu == 29


def test_wrong_robot_xml_is_refused(tmp_path):
    bad = tmp_path / "arm.xml"
    bad.write_text('<mujoco><worldbody><body><joint name="j" type="hinge"/><geom size="0.1"/></body>'
                   "</worldbody></mujoco>")
    with pytest.raises(HoloError, match="29 hinge joints"):
        g1(str(bad))
    with pytest.raises(HoloError, match="not found"):
        g1(str(tmp_path / "missing.xml"))
