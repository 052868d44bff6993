"""N MuJoCo G1 simulations stepped in parallel, and their state gathered into batched arrays.

Each environment owns an `MjModel` copy (domain randomisation edits masses, gains, friction, terrain per
environment) and an `MjData`. One control step is one `mj_step(..., nstep=decimation)` call per environment;
chunks of environments run on a thread pool because `mj_step` releases the GIL. The thread pool does
stepping, kinematics, contact forces and the copy into the batch inside one worker call (`mujoco.rollout`
returns only the physics state, so the rest would cost an `mj_setState` plus kinematics per environment on top).
"""

from __future__ import annotations

import copy
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import mujoco
import numpy as np

from holodata.core import rotations as rot
from holotrain.env.frames import cross, to_local


@dataclass
class RobotState:
    """Batched simulated robot state after a control step (N environments, B bodies in MJCF order).

    root_pos_w (N,3) m · root_quat_w (N,4) wxyz · root_lin_vel_w (N,3) m/s world · root_ang_vel_b (N,3)
    rad/s in the pelvis frame · dof_pos, dof_vel, dof_acc (N,29) rad, rad/s, rad/s² · body_pos_w (N,B,3) ·
    body_quat_w (N,B,4) · body_lin_vel_w, body_ang_vel_w (N,B,3) world, at each body's origin ·
    contact_force (N,B) N: magnitude of the external (contact) force on each body.
    """

    root_pos_w: np.ndarray
    root_quat_w: np.ndarray
    root_lin_vel_w: np.ndarray
    root_ang_vel_b: np.ndarray
    dof_pos: np.ndarray
    dof_vel: np.ndarray
    dof_acc: np.ndarray
    body_pos_w: np.ndarray
    body_quat_w: np.ndarray
    body_lin_vel_w: np.ndarray
    body_ang_vel_w: np.ndarray
    contact_force: np.ndarray


# The arrays `_gather` fills, which `state()` reads: saved with the physics so that a restored simulation
# reports exactly what it did (contact forces belong to the last step's contacts, not to a fresh forward pass).
_GATHERED = ("qpos", "qvel", "qacc", "xpos", "xquat", "cvel", "com", "cfrc", "ctrl")
# qpos, qvel, act, warm start, controls, applied forces and time: what the next mj_step depends on.
_INTEGRATION = mujoco.mjtState.mjSTATE_INTEGRATION


class BatchedSim:
    """`num_envs` copies of `model` with their data; `bodies` are the MjModel body ids reported, in order."""

    def __init__(self, model: mujoco.MjModel, num_envs: int, bodies: np.ndarray, decimation: int,
                 num_threads: int = 1):
        self.models = [copy.copy(model) for _ in range(num_envs)]
        self.datas = [mujoco.MjData(m) for m in self.models]
        self.num_envs = num_envs
        self.decimation = decimation
        self.bodies = np.asarray(bodies, dtype=np.int64)
        nb = model.nbody
        self._qpos = np.zeros((num_envs, model.nq))
        self._qvel = np.zeros((num_envs, model.nv))
        self._qacc = np.zeros((num_envs, model.nv))
        self._xpos = np.zeros((num_envs, nb, 3))
        self._xquat = np.zeros((num_envs, nb, 4))
        self._cvel = np.zeros((num_envs, nb, 6))
        self._com = np.zeros((num_envs, nb, 3))
        self._cfrc = np.zeros((num_envs, nb, 6))
        self._ctrl = np.zeros((num_envs, model.nu))
        n = max(1, min(num_threads, num_envs))
        self._chunks = [np.arange(j, num_envs, n) for j in range(n)]
        self._pool = ThreadPoolExecutor(n) if n > 1 else None

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def _gather(self, i: int) -> None:
        m, d = self.models[i], self.datas[i]
        # Contact forces first, while d.contact and d.efc_force still belong to the positions they were
        # solved at; then kinematics and com velocities of the new state (mj_step leaves them one substep old).
        mujoco.mj_rnePostConstraint(m, d)
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_comVel(m, d)
        self._qpos[i] = d.qpos
        self._qvel[i] = d.qvel
        self._qacc[i] = d.qacc
        self._xpos[i] = d.xpos
        self._xquat[i] = d.xquat
        self._cvel[i] = d.cvel
        self._com[i] = d.subtree_com[m.body_rootid]
        self._cfrc[i] = d.cfrc_ext

    def _step_chunk(self, ids: np.ndarray) -> None:
        for i in ids:
            d = self.datas[i]
            d.ctrl[:] = self._ctrl[i]
            mujoco.mj_step(self.models[i], d, nstep=self.decimation)
            self._gather(i)

    def step(self, ctrl: np.ndarray) -> None:
        """Hold position targets `ctrl (N, nu)` for one control step (decimation physics steps)."""
        self._ctrl[:] = ctrl
        if self._pool is None:
            self._step_chunk(self._chunks[0])
        else:
            list(self._pool.map(self._step_chunk, self._chunks))

    def set_state(self, ids: np.ndarray, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Place environments `ids` at `qpos (K, nq)`, `qvel (K, nv)` with cleared warm starts and forces."""
        for k, i in enumerate(ids):
            m, d = self.models[i], self.datas[i]
            mujoco.mj_resetData(m, d)
            d.qpos[:] = qpos[k]
            d.qvel[:] = qvel[k]
            mujoco.mj_forward(m, d)
            self._gather(i)

    def state_dict(self) -> dict[str, np.ndarray]:
        """Each simulation's integration state (N, S) and the gathered batch arrays, as plain arrays."""
        physics = np.empty((self.num_envs, mujoco.mj_stateSize(self.models[0], _INTEGRATION)))
        for i, (m, d) in enumerate(zip(self.models, self.datas, strict=True)):
            mujoco.mj_getState(m, d, physics[i], _INTEGRATION)
        return {"physics": physics, **{k: getattr(self, f"_{k}").copy() for k in _GATHERED}}

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        """Inverse of `state_dict` on simulations of the same model and number."""
        physics = np.asarray(state["physics"], dtype=np.float64)
        size = mujoco.mj_stateSize(self.models[0], _INTEGRATION)
        if physics.shape != (self.num_envs, size):
            raise ValueError(f"simulation state is {physics.shape}, expected {(self.num_envs, size)}")
        for i, (m, d) in enumerate(zip(self.models, self.datas, strict=True)):
            mujoco.mj_setState(m, d, physics[i], _INTEGRATION)
        for k in _GATHERED:
            getattr(self, f"_{k}")[:] = state[k]

    def add_root_velocity(self, ids: np.ndarray, lin_w: np.ndarray, ang_w: np.ndarray) -> None:
        """Add world-frame linear `lin_w (K,3)` and angular `ang_w (K,3)` velocity to the floating base."""
        for k, i in enumerate(ids):
            d = self.datas[i]
            d.qvel[0:3] += lin_w[k]
            # The free joint's angular velocity is expressed in the body frame.
            d.qvel[3:6] += to_local(d.qpos[3:7], ang_w[k])

    def state(self, rows: np.ndarray | None = None) -> RobotState:
        """The batched state of all environments, or of environments `rows` only, after the last `step` or
        `set_state`."""
        b = self.bodies
        # Fancy indexing copies, so the state never changes under its reader when the simulation steps on.
        rows = np.arange(self.num_envs) if rows is None else rows
        bodies = (rows[:, None], b)
        quat = self._xquat[bodies]
        pos = self._xpos[bodies]
        cvel = self._cvel[bodies]
        ang = cvel[..., 0:3]
        # cvel's linear part is the velocity of the point at the subtree centre of mass; move it to the origin.
        lin = cvel[..., 3:6] + cross(ang, pos - self._com[bodies])
        qpos, qvel = self._qpos[rows], self._qvel[rows]
        return RobotState(
            root_pos_w=qpos[:, 0:3],
            root_quat_w=rot.quat_normalize(qpos[:, 3:7]),
            root_lin_vel_w=qvel[:, 0:3],
            root_ang_vel_b=qvel[:, 3:6],
            dof_pos=qpos[:, 7:],
            dof_vel=qvel[:, 6:],
            dof_acc=self._qacc[rows][:, 6:],
            body_pos_w=pos,
            body_quat_w=quat,
            body_lin_vel_w=lin,
            body_ang_vel_w=ang,
            contact_force=np.linalg.norm(self._cfrc[bodies][..., 3:6], axis=-1),
        )
