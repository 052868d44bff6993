"""What HoloMotion's own code sees in what holo writes: velocity conventions, clip names, shard opening flags
and per-clip provenance. References are computed here from the stored arrays, without holo's math."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from holodata.core import rotations as rot
from holodata.core.errors import HoloError
from holodata.core.robot import g1
from holodata.formats.holonpz import write_holomotion_npz
from holodata.formats.motion import RobotMotion, compute_body_states
from holodata.pack.motiondb import MotionDB
from holodata.pack.writer import pack
from tests.helpers import holomotion_db

FPS = 50.0


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of w x y z quaternions, written out."""
    aw, ax, ay, az = (a[..., i] for i in range(4))
    bw, bx, by, bz = (b[..., i] for i in range(4))
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def forward_ang_vel(quat_wxyz: np.ndarray, dt: float) -> np.ndarray:
    """HoloMotion's loader's convention: axis·angle of q[t+1]·q[t]⁻¹ (shortest arc) over dt, 0 on the last
    frame."""
    q = quat_wxyz / np.linalg.norm(quat_wxyz, axis=-1, keepdims=True)
    rel = _qmul(q[1:], q[:-1] * np.array([1.0, -1.0, -1.0, -1.0]))
    rel = np.where(rel[..., :1] < 0, -rel, rel)
    s = np.linalg.norm(rel[..., 1:], axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, rel[..., :1])
    out = np.zeros(q.shape[:-1] + (3,))
    out[:-1] = rel[..., 1:] / np.maximum(s, 1e-300) * angle / dt
    return out


def central(x: np.ndarray, dt: float) -> np.ndarray:
    """(x[t+1] − x[t−1]) / 2dt, one-sided at the ends (HoloMotion's loader for positions and joints)."""
    out = np.empty_like(x, dtype=np.float64)
    out[1:-1] = (x[2:] - x[:-2]) / (2 * dt)
    out[0], out[-1] = (x[1] - x[0]) / dt, (x[-1] - x[-2]) / dt
    return out


def twisting_motion(T: int = 120) -> RobotMotion:
    """Root turning at a changing rate, every joint moving at its own frequency, so the two angular velocity
    conventions differ on every body."""
    spec = g1()
    t = np.arange(T) / FPS
    rotvec = np.stack([0.6 * np.sin(3 * t), 0.8 * t ** 2, np.cos(2 * t) - 1], axis=1)
    freq = 1.0 + np.arange(spec.num_dofs) / spec.num_dofs
    dof = spec.default_dof_pos + 0.3 * np.sin(freq * 2 * np.pi * t[:, None])
    return RobotMotion(FPS, np.array([0.0, 0.0, 0.8]) + 0.1 * t[:, None], rot.quat_from_rotvec(rotvec), dof)


def stored(db: Path, name: str) -> np.ndarray:
    import h5py

    with h5py.File(db / "shards" / "holomotion_000.h5", "r") as h:
        return h[name][:]


def test_angular_velocity_defaults_to_holomotions_forward_difference(tmp_path):
    m = twisting_motion()
    dt = 1 / FPS
    b = compute_body_states(m)
    ref = forward_ang_vel(b.body_quat_w, dt)
    assert np.abs(ref - compute_body_states(m, ang_vel="central").body_ang_vel_w).max() > 0.05  # they differ
    np.testing.assert_allclose(b.body_ang_vel_w, ref, atol=1e-9)
    # Linear and joint velocities are central differences, as in HoloMotion's loader.
    np.testing.assert_allclose(b.body_lin_vel_w, central(b.body_pos_w, dt), atol=1e-9)
    np.testing.assert_allclose(b.dof_vel, central(m.dof_pos, dt), atol=1e-9)

    # NPZ writing: the stored arrays, and the metadata naming the convention.
    npz = write_holomotion_npz(tmp_path / "clips" / "twist.npz", m)
    with np.load(npz) as z:
        quat = z["ref_global_rotation_quat"].astype(np.float64)[..., [3, 0, 1, 2]]
        np.testing.assert_allclose(z["ref_global_angular_velocity"], forward_ang_vel(quat, dt), atol=1e-4)
        assert json.loads(str(z["metadata"]))["ang_vel_convention"] == "forward"

    # Packing with bodies a clip written in the other convention: the database stores the forward one.
    old = write_holomotion_npz(tmp_path / "old" / "twist.npz", m, ang_vel="central")
    db = tmp_path / "db"
    pack([old], db, with_bodies=True, validate=False)
    quat = stored(db, "ref_global_rotation_quat").astype(np.float64)[..., [3, 0, 1, 2]]
    np.testing.assert_allclose(stored(db, "ref_global_angular_velocity"), forward_ang_vel(quat, dt), atol=1e-4)
    with MotionDB(db) as d:
        assert d.clips[0].metadata["ang_vel_convention"] == "forward"
        np.testing.assert_allclose(d.clip(0).bodies.body_ang_vel_w, forward_ang_vel(quat, dt), atol=1e-4)


def test_motiondb_fk_and_stored_bodies_follow_the_chosen_convention(tmp_path):
    m = twisting_motion()
    dt = 1 / FPS
    npz = write_holomotion_npz(tmp_path / "clips" / "twist.npz", m)
    bare, central_db = tmp_path / "bare", tmp_path / "central"
    pack([npz], bare, validate=False)
    pack([npz], central_db, with_bodies=True, validate=False, ang_vel="central")
    starts = np.array([0, 17, 120 - 30])
    for path in (bare, central_db):  # FK of root and joints; stored central velocities derived again
        with MotionDB(path) as d:
            whole = d.windows(np.array([0]), np.array([0]), 120)
            ref = forward_ang_vel(whole["body_quat_w"][0].astype(np.float64), dt)
            np.testing.assert_allclose(whole["body_ang_vel_w"][0], ref, atol=1e-4)
            w = d.windows(np.zeros(3, dtype=np.int64), starts, 30)
            for i, s in enumerate(starts):  # a window's last frame differences to the clip's next frame
                np.testing.assert_allclose(w["body_ang_vel_w"][i], ref[s:s + 30], atol=1e-4)
    omega = stored(central_db, "ref_global_angular_velocity")
    with MotionDB(central_db, ang_vel="central") as d:
        np.testing.assert_array_equal(d.clip(0).bodies.body_ang_vel_w, omega)
    with pytest.raises(ValueError, match="convention must be one of forward, central"):
        rot.angular_velocity_world(m.root_quat_w, dt, "backward")
    with pytest.raises(HoloError, match="convention must be one of forward, central, got 'backward'"):
        MotionDB(bare, ang_vel="backward")


def test_one_process_opens_a_shard_through_holomotions_flags_and_motiondb(tmp_path):
    import h5py

    npz = write_holomotion_npz(tmp_path / "clips" / "twist.npz", twisting_motion(40))
    db = tmp_path / "db"
    pack([npz], db, validate=False)
    shard = db / "shards" / "holomotion_000.h5"
    # HoloMotion's h5_dataloader opens shards read-only with libver="latest", swmr=True.
    with h5py.File(shard, "r", libver="latest", swmr=True) as theirs:
        with MotionDB(db) as ours:
            np.testing.assert_array_equal(ours.clip_arrays(0)["ref_dof_pos"], theirs["ref_dof_pos"][:])
    with MotionDB(db) as ours:  # and the other way round
        ours.clip_arrays(0)
        with h5py.File(shard, "r", libver="latest", swmr=True) as theirs:
            np.testing.assert_array_equal(theirs["ref_root_pos"][:], ours.clip_arrays(0)["ref_root_pos"])
        # A pack over the open database still recognises its shard (nothing rewritten).
        assert pack([npz], db, validate=False).up_to_date


def test_clips_are_found_by_manifest_key_or_metadata_motion_key(tmp_path):
    root = tmp_path / "hm"
    holomotion_db(root, {"lafan/walk1_subject1": 60, "lafan/dance": 60, "cmu/dance": 60, "cmu/run": 60})
    with MotionDB(root) as db:
        assert [c.motion_key for c in db.clips] == ["lafan_walk1_subject1", "lafan_dance", "cmu_dance", "cmu_run"]
        assert db.clip_info("walk1_subject1").motion_key == "lafan_walk1_subject1"  # the metadata's name
        assert db.clip_info("lafan_walk1_subject1").index == 0  # the manifest's
        assert db.clip("run").num_frames == 60
        assert db.clip_info("cmu_dance").index == 2
        with pytest.raises(HoloError) as e:
            db.clip("dance")
        assert str(e.value) == (f"{root}: 'dance' is the motion_key of 2 clips (lafan_dance, cmu_dance); name one "
                                "by its manifest key")
        with pytest.raises(HoloError, match="no clip named 'jump'"):
            db.clip("jump")
