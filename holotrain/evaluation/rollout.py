"""One clip's rollout: the robot's trajectory, frame-aligned with the reference.

`simulate` runs a controller in the tracking environment's deployment mode (`EnvConfig.deployment()`: nominal
robot, flat floor, no noise, 200 Hz PD with torque limits, decimation 4, start at the reference's frame 0
with its joint and root velocities), so a policy sees exactly the observations it was trained on. The
environment's own training terminations are switched off: the evaluation stops a clip at its end or at the
report's fall criterion (pelvis height more than 0.25 m from the reference's), the same for every
controller. `kinematic` teleports the robot along the reference (every error is zero by construction).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from holodata.core.errors import HoloError
from holodata.core.robot import RobotSpec
from holodata.formats.motion import RobotMotion
from holotrain.env import EnvConfig, MotionListSource, ObservationConfig, TerminationConfig, TrackingEnv
from holotrain.evaluation.controllers import Controller
from holotrain.metrics import SUCCESS_HEIGHT_M


@dataclass(frozen=True)
class Rollout:
    """robot: the robot's trajectory as a motion (T' ≤ T frames at the reference's fps, body states filled);
    ref: the reference cut to the same T' frames (frame t of one is compared with frame t of the other);
    clip_frames: T, the reference's full length."""

    robot: RobotMotion
    ref: RobotMotion
    clip_frames: int


def kinematic(ref: RobotMotion) -> Rollout:
    """The robot placed exactly on the reference at every frame."""
    return Rollout(robot=ref, ref=ref, clip_frames=ref.num_frames)


def deployment_config(noise: bool = False, interface: dict | None = None, collision: str = "full") -> EnvConfig:
    """One environment stepped in the calling thread (clips are spread over processes, not threads);
    `noise` adds the training-time actor observation noise (report's table) to the clean deployment;
    `interface` is the policy's (`EnvConfig.interface`: its action offset and observation terms);
    `collision` other than "full" measures what a training collision model changes."""
    return EnvConfig.deployment(num_envs=1, num_threads=1, terminations=TerminationConfig(enabled=False),
                                obs=ObservationConfig(noise=noise), collision=collision).with_interface(interface)


_ENVS: dict[tuple, TrackingEnv] = {}


def deployment_env(spec: RobotSpec, source: MotionListSource, noise: bool = False,
                   interface: dict | None = None, collision: str = "full") -> TrackingEnv:
    """This process's deployment environment for the robot model, policy interface and collision model, built
    once and reused for every clip.

    Building the MuJoCo model costs more than simulating a short clip. A deployment reset takes its clip as
    `windows`, so the source given at construction is never sampled from.
    """
    key = (str(spec.xml_path), noise, tuple(sorted((interface or {}).items())), collision)
    if key not in _ENVS:
        _ENVS[key] = TrackingEnv(source, deployment_config(noise, interface, collision), spec)
    return _ENVS[key]


def simulate(ref: RobotMotion, controller: Controller, spec: RobotSpec, noise: bool = False,
             collision: str = "full") -> Rollout:
    """Run `controller` along `ref` (body states filled) from frame 0 to the end or a fall.

    The fall frame is included in the rollout. A non-finite state (the simulation blew up) ends it before
    that frame, which the metrics count as a failure there.
    """
    T = ref.num_frames
    source = MotionListSource([ref], spec)
    env = deployment_env(spec, source, noise, controller.interface, collision)
    env.rng = np.random.default_rng(0)  # the same noise draws for a clip whatever ran before it in this process
    if controller.obs_dim not in (None, env.obs_dim):
        raise HoloError(None, f"the policy expects {controller.obs_dim} observations, the environment gives "
                              f"{env.obs_dim}")
    ob = env.reset(windows=source.whole_clips([0]))
    controller.reset(ref, env.default_dof_pos[0], env.action_scale)
    s = env.sim.state()
    qpos = [np.concatenate([s.root_pos_w[0], s.root_quat_w[0], s.dof_pos[0]])]
    ref_z = ref.root_pos_w[:, 2]
    for t in range(T - 1):
        out = env.step(controller.act(ob.obs, t))
        s = out.state
        q = np.concatenate([s.root_pos_w[0], s.root_quat_w[0], s.dof_pos[0]])
        if not np.isfinite(q).all():
            break
        qpos.append(q)
        if abs(q[2] - ref_z[t + 1]) > SUCCESS_HEIGHT_M:
            break
        ob = out
    qpos = np.stack(qpos)
    robot = RobotMotion(fps=ref.fps, root_pos_w=qpos[:, 0:3], root_quat_w=qpos[:, 3:7], dof_pos=qpos[:, 7:],
                        metadata={}).with_bodies(spec)
    return Rollout(robot=robot, ref=ref.sliced(0, len(qpos)), clip_frames=T)
