"""The motion-tracking task on N MuJoCo G1s: reference windows in, observations, rewards and dones out.

One control step (50 Hz): the policy's normalised action a_t (N, 29) becomes the joint targets
q_tar = q0 + s ⊙ a_{t−d} (d the per-episode action delay; with `action_offset="reference"` the offset is the
reference's next joint angles q̂_{t+1} instead of the default pose q0, with "feedforward" q̂_{t+1} plus the
inverse-dynamics offset of `holotrain.env.feedforward`), held for `decimation` physics steps of the PD
actuators τ = kp(q_tar − q) − kd q̇; then the reference advances one frame and rewards, failures and time-outs
are evaluated against it. Environments that are done are reset inside `step` (auto-reset); the observation
they return is the new episode's first, and the last one of the finished episode is in `final_obs`.

Training: episodes start at the first frame of a window sampled from the reference source (a random frame of
a random clip, or where the policy fails with `SamplingConfig.adaptive`), with all domain randomisation.
At a reset the previous action (observed, and penalised by the action-rate term) and the delay buffer hold
the action that reproduces the reference's frame-0 joint angles, so the first step does not punish a policy
for commanding the reference. Deployment (`EnvConfig.deployment()`, used by evaluation):
`reset(windows=source.whole_clips([...]))` starts at frame 0 of whole clips and every episode runs to the
clip's last frame or a failure; a finished environment restarts its own clip from frame 0, and nothing is
random, so two runs with the same actions are identical.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from holodata.core.errors import HoloError
from holodata.core.robot import FIVE_POINT_BODIES, PELVIS, TERMINATION_BODIES, TORSO, RobotSpec, build_sim_model, g1
from holotrain.env import randomization as dr
from holotrain.env.config import EnvConfig
from holotrain.env.curriculum import at_level
from holotrain.env.feedforward import InverseDynamics
from holotrain.env.frames import to_local
from holotrain.env.observations import ObsLayout, anchor_obs, privileged_obs, proprio_obs, reference_obs
from holotrain.env.reference import ReferenceFrame, ReferenceSource, ReferenceWindows
from holotrain.env.rewards import RewardBodies, compute_rewards, root_relative_pos
from holotrain.env.sampling import AdaptiveSampler
from holotrain.env.sim import BatchedSim, RobotState
from holotrain.env.terminations import compute_failures
from holotrain.env.terrain import build_terrain_model, set_terrain


@dataclass(frozen=True)
class AuxTargets:
    """Targets of the policy's auxiliary heads for the observation they come with (N environments).

    base_lin_vel (N, 3) m/s: robot pelvis linear velocity in the pelvis frame ·
    contacts (N, F) float 0/1: contact of each `spec.foot_bodies` link (force above the reward's F_th) ·
    ref_key_body_pos, robot_key_body_pos (N, K, 3) m: `spec.key_bodies` positions in the pelvis frame of
    the reference (current frame) and of the robot.
    """

    base_lin_vel: np.ndarray
    contacts: np.ndarray
    ref_key_body_pos: np.ndarray
    robot_key_body_pos: np.ndarray


@dataclass(frozen=True)
class Observation:
    """obs (N, obs_dim): the actor's input, noisy in training · critic_obs (N, critic_dim): clean obs then
    the privileged terms · aux: auxiliary-loss targets for this step. Layout in `TrackingEnv.layout`."""

    obs: np.ndarray
    critic_obs: np.ndarray
    aux: AuxTargets


@dataclass(frozen=True)
class StepOutput:
    """What one control step returns (N environments).

    obs, critic_obs, aux: for the next action (after auto-reset for environments that are done) ·
    reward (N,): Σ w_i r_i · terminated (N,) bool: failure (no bootstrapping) · truncated (N,) bool: time-out
    or end of the reference (bootstrap from `final_critic_obs`) · final_obs, final_critic_obs: the observation
    the step reached before any reset (equal to obs, critic_obs where not done) · reward_terms,
    failure_terms: unweighted reward terms (N,) and failure flags (N,) by name · episode_return,
    episode_length (N,): of the episode that ended this step (meaningful where done) · state, ref: the robot
    state and reference frame the step reached (before any reset), for evaluation metrics.
    """

    obs: np.ndarray
    critic_obs: np.ndarray
    aux: AuxTargets
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    final_obs: np.ndarray
    final_critic_obs: np.ndarray
    reward_terms: dict[str, np.ndarray]
    failure_terms: dict[str, np.ndarray]
    episode_return: np.ndarray
    episode_length: np.ndarray
    state: RobotState
    ref: ReferenceFrame

    @property
    def done(self) -> np.ndarray:
        return self.terminated | self.truncated


class TrackingEnv:
    """N G1 environments tracking reference motions from `source` (anything with `sample_windows`)."""

    def __init__(self, source: ReferenceSource, cfg: EnvConfig | None = None, spec: RobotSpec | None = None,
                 seed: int = 0):
        self.cfg = cfg = cfg or EnvConfig()
        self.spec = spec = spec or g1()
        self.source = source
        self.rng = np.random.default_rng(seed)
        n, nj = cfg.num_envs, spec.num_dofs
        self.num_envs = n
        self.num_actions = nj
        self.layout = ObsLayout(num_dofs=nj, num_bodies=spec.num_bodies, horizon=cfg.obs.horizon,
                                anchor=cfg.obs.anchor_in_actor)
        self._noise = self.layout.noise_scale(cfg.obs) if cfg.obs.noise else None

        rcfg = cfg.randomization
        self.physics = dr.sample_physics(rcfg, n, nj, self.rng)
        rough = rcfg.enabled and rcfg.terrain_height[1] > 0
        if rough:
            model = build_terrain_model(spec, cfg.sim_dt, rcfg.terrain_cell, rcfg.terrain_half_extent,
                                        rcfg.terrain_height[1], cfg.collision)
        else:
            model = build_sim_model(spec, timestep=cfg.sim_dt, collision=cfg.collision)
        self.model = model
        bodies = np.array([model.body(b).id for b in spec.body_names])
        self.sim = BatchedSim(model, n, bodies, cfg.decimation, cfg.num_threads)
        self._rough = rough
        pelvis, torso = model.body(PELVIS).id, model.body(TORSO).id
        if rcfg.enabled:
            for i, m in enumerate(self.sim.models):
                dr.apply_physics(m, model, self.physics, i, pelvis, torso)

        self.default_dof_pos = spec.default_dof_pos[None] + self.physics.default_dof_offset  # (N, 29)
        self.action_scale = spec.action_scale
        self._anchor = spec.body_index(cfg.obs.anchor_body)
        self._height_bodies = spec.body_indices(TERMINATION_BODIES)
        self._key = spec.body_indices(spec.key_bodies)
        self._feet = spec.body_indices(spec.foot_bodies)
        mid, half = 0.5 * (spec.dof_lower + spec.dof_upper), 0.5 * (spec.dof_upper - spec.dof_lower)
        f = cfg.rewards.joint_limit_factor
        allowed = np.zeros(spec.num_bodies, dtype=bool)
        allowed[self._feet] = True
        self._reward_bodies = RewardBodies(
            key=self._key, five_point=spec.body_indices(FIVE_POINT_BODIES), torso=spec.body_index(TORSO),
            anchor=self._anchor, allowed_contacts=allowed, dof_lower=mid - f * half, dof_upper=mid + f * half)
        self._offsets = np.arange(cfg.obs.horizon + 1)

        # Per-episode ranges at the curriculum's level (the configured ones without a curriculum).
        self.curriculum_level = cfg.curriculum.start if cfg.curriculum.enabled else 1.0
        self._episode_rand = at_level(rcfg, self.curriculum_level)
        max_delay = rcfg.action_delay[1] if rcfg.enabled else 0
        self.actions = np.zeros((n, max_delay + 1, nj))  # actions[:, d] = a_{t−d}
        self.prev_action = np.zeros((n, nj))
        self.delay = np.zeros(n, dtype=np.int64)
        self.push_in = np.zeros(n, dtype=np.int64)
        self.step_count = np.zeros(n, dtype=np.int64)
        self.episode_return = np.zeros(n)
        self.terrain_seed = np.zeros(n, dtype=np.int64)
        self.windows: ReferenceWindows | None = None
        # Inverse-dynamics offsets per clip, computed on a clip's first window (feedforward actions only).
        self._inverse = InverseDynamics(spec) if cfg.action_offset == "feedforward" else None
        self._clip_offsets: dict[int, np.ndarray] = {}
        self.sampler: AdaptiveSampler | None = None
        if cfg.sampling.adaptive and not cfg.fixed_windows:
            self.sampler = AdaptiveSampler(source, source.clip_lengths, self.window_length,
                                           1.0 / cfg.control_dt, cfg.sampling)

    # ----------------------------------------------------------------------------------------------------
    @property
    def obs_dim(self) -> int:
        return self.layout.obs_dim

    @property
    def critic_dim(self) -> int:
        return self.layout.critic_dim

    @property
    def ref_slice(self) -> tuple[int, int]:
        return self.layout.ref_slice

    @property
    def window_length(self) -> int:
        """Frames requested per sampled training window: the episode, its last frame and the look-ahead."""
        return self.cfg.episode_steps + 1 + self.cfg.obs.horizon

    def close(self) -> None:
        self.sim.close()

    def set_curriculum_level(self, level: float) -> None:
        """Scale the per-episode randomisation by `level` ∈ [0, 1] from the next reset or push on."""
        self.curriculum_level = float(level)
        self._episode_rand = at_level(self.cfg.randomization, self.curriculum_level)

    def _sample(self, num: int) -> ReferenceWindows:
        source = self.sampler if self.sampler is not None else self.source
        return self._windows(source.sample_windows(num, self.window_length, self.rng))

    def _windows(self, w: dict) -> ReferenceWindows:
        fps = float(w["fps"])
        if abs(fps * self.cfg.control_dt - 1.0) > 1e-6:
            raise HoloError(None, f"reference windows are at {fps:g} fps but the policy runs at "
                                  f"{1.0 / self.cfg.control_dt:g} Hz")
        windows = ReferenceWindows.from_dict(w, self.spec.num_bodies, self.spec.num_dofs)
        if self._inverse is not None:
            windows.dof_ff = self._feedforward(windows, fps)
        return windows

    def _feedforward(self, w: ReferenceWindows, fps: float) -> np.ndarray:
        """(N, T, 29) inverse-dynamics offsets along windows `w`, held past each window's valid part."""
        for c in np.unique(w.clip_index):
            if int(c) not in self._clip_offsets:
                whole = self.source.windows(np.array([c]), np.array([0]), int(self.source.clip_lengths[c]))
                clip = {k: np.asarray(v)[0] for k, v in whole.items() if np.ndim(v) > 1}
                self._clip_offsets[int(c)] = self._inverse.offsets(clip, fps)
        length = w.dof_pos.shape[1]
        frames = w.start[:, None] + np.minimum(np.arange(length)[None, :], (w.valid_length - 1)[:, None])
        out = np.empty((len(w.start), length, self.num_actions))
        for i, (c, f) in enumerate(zip(w.clip_index, frames, strict=True)):
            out[i] = self._clip_offsets[int(c)][f]
        return out

    def _timeout_step(self) -> np.ndarray:
        last = self.windows.valid_length - 1
        return last if self.cfg.fixed_windows else np.minimum(self.cfg.episode_steps, last)

    # ----------------------------------------------------------------------------------------------------
    def reset(self, windows: dict | None = None) -> Observation:
        """Start every environment afresh: at frame 0 of `windows` (one per environment, the `sample_windows`
        format) or, if None, of freshly sampled ones. Returns the first observation."""
        n = self.num_envs
        if windows is None:
            self.windows = self._sample(n)
        else:
            self.windows = self._windows(windows)
            num, length = self.windows.dof_pos.shape[:2]
            if num != n:
                raise HoloError(None, f"reset got {num} windows for {n} environments")
            if not self.cfg.fixed_windows and length != self.window_length:
                # Auto-resets draw windows of window_length frames into the same arrays.
                raise HoloError(None, f"training windows must have {self.window_length} frames, got {length}")
        self._reset_envs(np.arange(n))
        return self._observe(self.sim.state(), np.arange(n))

    def _reset_envs(self, ids: np.ndarray) -> None:
        """Put environments `ids` at the first frame of their current window, perturbed as configured."""
        w, rcfg = self.windows, self._episode_rand
        k = len(ids)
        quat = w.root_quat_w[ids, 0]
        qpos = np.concatenate([w.root_pos_w[ids, 0], quat, w.dof_pos[ids, 0]], axis=-1)
        qvel = np.concatenate([w.body_lin_vel_w[ids, 0, 0], to_local(quat, w.body_ang_vel_w[ids, 0, 0]),
                               w.dof_vel[ids, 0]], axis=-1)
        qpos, qvel = dr.perturb_initial_state(rcfg, qpos, qvel, self.spec.dof_lower, self.spec.dof_upper,
                                              self.rng)
        if self._rough:
            # A seed per terrain, so that a saved environment state restores its terrain from one number.
            self.terrain_seed[ids] = self.rng.integers(0, 2**63 - 1, size=k)
            self._draw_terrains(ids)
        self.sim.set_state(ids, qpos, qvel)
        if self.cfg.action_offset != "default":
            held = 0.0  # a = 0 commands the reference itself
        else:
            held = (w.dof_pos[ids, 0] - self.default_dof_pos[ids]) / self.action_scale
        self.actions[ids] = held[:, None] if np.ndim(held) else held
        self.prev_action[ids] = held
        self.delay[ids] = dr.sample_delays(rcfg, k, self.rng)
        self.push_in[ids] = dr.sample_push_steps(rcfg, k, self.cfg.control_dt, self.rng)
        self.step_count[ids] = 0
        self.episode_return[ids] = 0.0

    def _draw_terrains(self, ids: np.ndarray) -> None:
        """The height fields of environments `ids` from their seeds, centred under their windows' start."""
        for i in ids:
            set_terrain(self.sim.models[i], np.random.default_rng(self.terrain_seed[i]),
                        self.physics.terrain_amplitude[i], self.windows.root_pos_w[i, 0, :2])

    # ----------------------------------------------------------------------------------------------------
    _EPISODE_ARRAYS = ("actions", "prev_action", "delay", "push_in", "step_count", "episode_return", "terrain_seed")

    def state_dict(self) -> dict:
        """Everything the environments' future depends on, as plain arrays: simulations, terrain seeds,
        action and push timers, episode counters, the RNG stream and which windows are tracked (clip and start
        frame; `load_state_dict` cuts them again from the source). Call after `reset`."""
        if self.windows is None:
            raise RuntimeError("call reset() before state_dict()")
        w = self.windows
        sampler = {} if self.sampler is None else {"sampler": self.sampler.state_dict()}
        return {"sim": self.sim.state_dict(), "rng": self.rng.bit_generator.state, **sampler,
                "clip_index": w.clip_index.copy(), "start": w.start.copy(), "window_length": w.dof_pos.shape[1],
                "window_sums": _window_sums(w), "curriculum_level": self.curriculum_level,
                **{k: getattr(self, k).copy() for k in self._EPISODE_ARRAYS}}

    def load_state_dict(self, state: dict) -> None:
        """Continue from `state_dict()` of an environment built with the same source, config and seed: the
        following steps equal those the saved environment would have taken."""
        if len(state["step_count"]) != self.num_envs:
            raise HoloError(None, f"environment state is for {len(state['step_count'])} environments, "
                                  f"this run has {self.num_envs}")
        changed = HoloError(None, "the reference motions differ from those the environment state was saved "
                                  "with, so its windows cannot be restored")
        try:
            windows = self._windows(self.source.windows(state["clip_index"], state["start"],
                                                        int(state["window_length"])))
        except (IndexError, HoloError):
            raise changed from None
        if not np.array_equal(_window_sums(windows), state["window_sums"]):
            raise changed
        self.windows = windows
        self.sim.load_state_dict(state["sim"])
        for k in self._EPISODE_ARRAYS:
            getattr(self, k)[...] = state[k]
        if self._rough:
            self._draw_terrains(np.arange(self.num_envs))
        self.rng.bit_generator.state = state["rng"]
        self.set_curriculum_level(float(state.get("curriculum_level", self.curriculum_level)))
        if self.sampler is not None:
            self.sampler.load_state_dict(state["sampler"])

    # ----------------------------------------------------------------------------------------------------
    def _observe(self, state: RobotState, rows: np.ndarray) -> Observation:
        """Observations of environments `rows`, whose state is `state` (already restricted to them)."""
        w = self.windows
        frames = w.frames(rows, self.step_count[rows], self._offsets)
        ref = w.at(rows, frames[:, 0])
        anchor = anchor_obs(state, ref, self._anchor)
        actor_anchor = [anchor] if self.layout.anchor else []
        clean = np.concatenate([proprio_obs(state, self.default_dof_pos[rows], self.prev_action[rows]),
                                *actor_anchor, reference_obs(w, rows, frames)], axis=-1)
        critic = np.concatenate([clean, privileged_obs(state, ref, self._anchor, anchor)], axis=-1)
        obs = clean
        if self._noise is not None:
            obs = clean + self.rng.uniform(-1.0, 1.0, clean.shape) * self._noise
        aux = AuxTargets(
            base_lin_vel=to_local(state.root_quat_w, state.root_lin_vel_w),
            contacts=(state.contact_force[:, self._feet] > self.cfg.rewards.contact_force_threshold).astype(
                np.float64),
            ref_key_body_pos=root_relative_pos(ref.body_pos_w[:, self._key], ref.body_pos_w[:, 0],
                                               ref.body_quat_w[:, 0]),
            robot_key_body_pos=root_relative_pos(state.body_pos_w[:, self._key], state.body_pos_w[:, 0],
                                                 state.body_quat_w[:, 0]),
        )
        return Observation(obs=obs, critic_obs=critic, aux=aux)

    def step(self, action: np.ndarray) -> StepOutput:
        """Apply normalised actions (N, 29) for one control step; auto-reset environments that are done."""
        if self.windows is None:
            raise RuntimeError("call reset() before step()")
        action = np.asarray(action, dtype=np.float64).reshape(self.num_envs, self.num_actions)
        n = self.num_envs
        self.actions[:, 1:] = self.actions[:, :-1]  # in place (numpy buffers the overlap): a_{t−d} → slot d + 1
        self.actions[:, 0] = action
        applied = self.actions[np.arange(n), self.delay]
        rows = np.arange(n)
        if self.cfg.action_offset != "default":
            nxt = np.minimum(self.step_count + 1, self.windows.valid_length - 1)
            offset = self.windows.dof_pos[rows, nxt]
            if self.windows.dof_ff is not None:
                offset = offset + self.windows.dof_ff[rows, nxt]
        else:
            offset = self.default_dof_pos
        target = offset + self.action_scale * applied

        self.push_in -= 1
        pushed = np.flatnonzero(self.push_in <= 0)
        if pushed.size:
            lin, ang = dr.sample_push(self._episode_rand, pushed.size, self.rng)
            self.sim.add_root_velocity(pushed, lin, ang)
            self.push_in[pushed] = dr.sample_push_steps(self._episode_rand, pushed.size,
                                                        self.cfg.control_dt, self.rng)

        self.sim.step(target)
        self.step_count += 1
        state = self.sim.state()
        ref = self.windows.at(rows, np.minimum(self.step_count, self.windows.valid_length - 1))
        reward, terms = compute_rewards(self.cfg.rewards, self._reward_bodies, state, ref, action,
                                        self.prev_action)
        failed, failure_terms = compute_failures(self.cfg.terminations, self._height_bodies, state, ref)
        # An exploded simulation (non-finite or absurd state) is a failure, never a time-out to bootstrap from,
        # and its penalties (joint acceleration ~1e11) would swamp every other return in the batch.
        exploded = ~np.isfinite(reward) | failure_terms["unstable"]
        failed |= exploded
        reward = np.where(exploded, 0.0, reward)
        truncated = (self.step_count >= self._timeout_step()) & ~failed
        if self.sampler is not None:
            self.sampler.record(self.windows.clip_index, self.windows.start + self.step_count, failed)
        self.prev_action = action.copy()
        self.episode_return += reward
        final = self._observe(state, rows)
        done = np.flatnonzero(failed | truncated)
        episode_return, episode_length = self.episode_return.copy(), self.step_count.copy()
        nxt = final
        if done.size:
            if not self.cfg.fixed_windows:
                self.windows.write(done, self._sample(done.size))
            self._reset_envs(done)
            nxt = _merge_rows(final, self._observe(self.sim.state(done), done), done)
        return StepOutput(
            obs=nxt.obs, critic_obs=nxt.critic_obs, aux=nxt.aux, reward=reward, terminated=failed,
            truncated=truncated, final_obs=final.obs, final_critic_obs=final.critic_obs, reward_terms=terms,
            failure_terms=failure_terms, episode_return=episode_return, episode_length=episode_length,
            state=state, ref=ref)


def _window_sums(w: ReferenceWindows) -> np.ndarray:
    """(N,) a fingerprint of each window's root and joint trajectories: equal only for the same frames."""
    return w.root_pos_w.sum(axis=(1, 2)) + w.dof_pos.sum(axis=(1, 2))


def _merge_rows(base: Observation, new: Observation, rows: np.ndarray) -> Observation:
    """`base` with its rows `rows` replaced by `new` (the observations of just-reset environments, in order)."""
    def pick(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        out = a.copy()
        out[rows] = b
        return out

    aux = AuxTargets(**{k: pick(getattr(base.aux, k), getattr(new.aux, k)) for k in AuxTargets.__dataclass_fields__})
    return Observation(obs=pick(base.obs, new.obs), critic_obs=pick(base.critic_obs, new.critic_obs), aux=aux)
