import mujoco
import numpy as np
import pytest

from holodata.core.robot import g1
from holodata.formats.holonpz import read_holomotion_npz, write_holomotion_npz
from holodata.formats.motion import compute_body_states, resample
from holodata.ingest.convert import convert_file
from tests.conftest import SHARED_DATA, requires_shared
from tests.helpers import spinning_motion

CSVS = sorted((SHARED_DATA / "g1_csv").glob("*.csv"))


def test_velocities_from_quaternion_differences():
    rate, vel = np.array([0.3, -0.2, 1.5]), np.array([0.5, 0.1, 0.0])
    m = spinning_motion(rate=rate, vel=vel)
    b = compute_body_states(m)
    # Default (HoloMotion's forward difference): exact up to the last frame, which has no next one and is 0.
    np.testing.assert_allclose(b.body_ang_vel_w[:-1, 0], np.tile(rate, (m.num_frames - 1, 1)), atol=1e-9)
    np.testing.assert_array_equal(b.body_ang_vel_w[-1], 0.0)
    central = compute_body_states(m, ang_vel="central").body_ang_vel_w[:, 0]
    np.testing.assert_allclose(central, np.tile(rate, (m.num_frames, 1)), atol=1e-9)
    np.testing.assert_allclose(b.body_lin_vel_w[:, 0], np.tile(vel, (m.num_frames, 1)), atol=1e-9)
    t = np.arange(m.num_frames) / m.fps
    np.testing.assert_allclose(b.dof_vel[1:-1, 0], 0.1 * np.cos(t[1:-1]), atol=1e-3)


def test_fk_matches_an_independent_mujoco_forward():
    m = spinning_motion(T=20)
    b = compute_body_states(m)
    model = mujoco.MjModel.from_xml_path(str(g1().xml_path))
    data = mujoco.MjData(model)
    for t in (0, 7, 19):
        data.qpos[:] = m.qpos()[t]
        mujoco.mj_forward(model, data)
        np.testing.assert_allclose(b.body_pos_w[t], data.xpos[1:], atol=1e-12)
        np.testing.assert_allclose(np.abs(np.sum(b.body_quat_w[t] * data.xquat[1:], -1)), 1.0, atol=1e-12)


def test_resample_keeps_coincident_frames_and_duration():
    m = spinning_motion(T=31, fps=30.0)
    r = resample(m, 50.0)
    assert r.num_frames == 51  # 1 s at 50 fps, both ends included
    np.testing.assert_allclose(r.dof_pos[::5], m.dof_pos[::3], atol=1e-12)
    np.testing.assert_allclose(np.abs(np.sum(r.root_quat_w[::5] * m.root_quat_w[::3], -1)), 1.0, atol=1e-12)
    # Between samples the rotation follows the great circle: constant angular rate.
    w = compute_body_states(r).body_ang_vel_w[1:-1, 0]
    np.testing.assert_allclose(w, np.tile([0.3, -0.2, 1.5], (len(w), 1)), atol=1e-6)


def test_npz_round_trip_is_byte_identical(tmp_path):
    a = write_holomotion_npz(tmp_path / "clip.npz", spinning_motion())
    loaded = read_holomotion_npz(a)
    # motion_key follows the file name, so write under the same name in another folder.
    b = write_holomotion_npz(tmp_path / "again" / "clip.npz", loaded)
    assert b.read_bytes() == a.read_bytes()
    np.testing.assert_array_equal(read_holomotion_npz(b).bodies.body_pos_w, loaded.bodies.body_pos_w)


@requires_shared
@pytest.mark.parametrize("csv", CSVS, ids=lambda p: p.stem)
def test_real_unitree_csv_converts_and_fk_matches_mujoco(csv, tmp_path):
    m = convert_file(csv)
    raw = np.loadtxt(csv, delimiter=",")
    assert m.fps == 50.0 and m.metadata["fps_source"] == 30.0
    assert m.num_frames == int(np.floor((len(raw) - 1) / 30.0 * 50.0 + 1e-6)) + 1
    np.testing.assert_allclose(m.dof_pos[0], raw[0, 7:])
    np.testing.assert_allclose(m.dof_pos[5], raw[3, 7:], atol=1e-12)  # t = 0.1 s in both
    path = write_holomotion_npz(tmp_path / f"{csv.stem}.npz", m)
    loaded = read_holomotion_npz(path)
    model = mujoco.MjModel.from_xml_path(str(g1().xml_path))
    data = mujoco.MjData(model)
    for t in np.linspace(0, m.num_frames - 1, 5).astype(int):
        data.qpos[:] = loaded.qpos()[t]
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(loaded.bodies.body_pos_w[t], data.xpos[1:], atol=1e-5)  # float32 on disk
