"""The training collision model ("minimal": the robot against the ground only) against the full robot."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from benchmarks.bench_collision import window_metrics
from holodata.core.errors import HoloError
from holodata.core.robot import build_sim_model, g1
from holotrain.env import EnvConfig
from holotrain.train import TrainConfig
from tests.conftest import SHARED_DATA, requires_shared

# The stated tolerance of the training collision model: over pd-replay windows of real clips, the mean
# MPKPE, MPJPE and root velocity error within 3 % of the full model's and the mean evaluated frames (the
# failure frame, as every pd-replay window falls) within 2 frames. Measured with every window of the three
# clips (benchmarks/bench_collision.py): at most 0.4 % and 0.5 frames; with only the soles colliding, the
# fall-and-get-up clip was 20 % and 15 frames off.
REL_TOL = 0.03
FRAMES_TOL = 2.0


def _contacts(model: mujoco.MjModel, qpos: np.ndarray) -> list[tuple[str, str]]:
    """(body, body) of every contact at `qpos`, each pair sorted by name; the floor's body is `world`."""
    d = mujoco.MjData(model)
    d.qpos[:] = qpos
    mujoco.mj_forward(model, d)
    return [tuple(sorted(model.body(model.geom_bodyid[g]).name for g in c.geom)) for c in d.contact]


def _default_qpos(height: float | None = None, **joints: float) -> np.ndarray:
    spec = g1()
    q = np.concatenate([[0.0, 0.0, spec.default_root_height if height is None else height, 1.0, 0.0, 0.0, 0.0],
                        spec.default_dof_pos])
    for name, value in joints.items():
        q[7 + spec.joint_names.index(f"{name}_joint")] = value
    return q


def test_minimal_model_collides_the_robot_with_the_ground_only():
    full, minimal = build_sim_model(collision="full"), build_sim_model(collision="minimal")
    # The left arm pressed into the torso: the full robot's upper arm and elbow touch it, the minimal's pass.
    arm_in = _default_qpos(left_shoulder_roll=-0.3, left_elbow=0.0)
    assert any("world" not in pair for pair in _contacts(full, arm_in))
    assert _contacts(minimal, arm_in) == []
    # Sunk to 0.3 m, knees and shins reach the floor: ground contact is the same in both models.
    low = _default_qpos(height=0.3)
    ground = sorted(p for p in _contacts(full, low) if "world" in p)
    assert {b for p in ground for b in p} - {"world", "left_ankle_roll_link", "right_ankle_roll_link"}
    assert sorted(_contacts(minimal, low)) == ground


def test_minimal_model_stands_on_its_sole_spheres():
    spec = g1()
    model = build_sim_model(spec, collision="minimal")
    d = mujoco.MjData(model)
    d.qpos[:] = _default_qpos()
    d.ctrl[:] = spec.default_dof_pos
    mujoco.mj_step(model, d, nstep=50)  # 0.25 s: settled on the soles
    feet = {model.body(b).id for b in spec.foot_bodies}
    floor = model.geom("floor").id
    pairs = [tuple(sorted(c.geom)) for c in d.contact]
    assert len(pairs) == 8  # four sole spheres per foot
    assert all(a == floor and model.geom_bodyid[b] in feet and model.geom_type[b] == mujoco.mjtGeom.mjGEOM_SPHERE
               for a, b in pairs)


def test_training_collides_minimally_and_evaluation_fully():
    assert EnvConfig().collision == "minimal"
    assert EnvConfig.deployment().collision == "full"
    assert TrainConfig.preset_named("compact").env.collision == "minimal"
    assert TrainConfig.preset_named("paper").env.collision == "full"


def test_unknown_collision_model_is_refused():
    with pytest.raises(HoloError, match="unknown collision model 'none'"):
        build_sim_model(collision="none")


@requires_shared
@pytest.mark.parametrize("clip", ["walk1_subject1", "fallAndGetUp3_subject1"])
def test_pd_replay_metrics_agree_under_both_collision_models(clip):
    from holodata.ingest.convert import convert_file

    motion = convert_file(SHARED_DATA / "g1_csv" / f"{clip}.csv")
    starts = range(0, motion.num_frames - 100, 500)  # 2 s windows every 10 s
    full = window_metrics(motion, starts, 100, "full")
    minimal = window_metrics(motion, starts, 100, "minimal")
    for k in ("mpkpe_mm", "mpjpe_rad", "root_vel_err_mm_per_frame"):
        assert abs(minimal[k] - full[k]) <= REL_TOL * full[k], (k, full, minimal)
    assert abs(minimal["frames"] - full["frames"]) <= FRAMES_TOL, (full, minimal)
