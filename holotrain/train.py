"""The training run: configuration, the iteration loop, logs, checkpoints, resume, and data parallelism.

A run directory holds
  config.toml          the resolved configuration (feed it back with `--config`)
  metrics.jsonl        one JSON object per iteration (what TensorBoard shows, for scripts)
  tb/                  TensorBoard event files
  checkpoints/last.pt  written atomically after every good iteration
  checkpoints/model_NNNNNN.pt  every `save_every` iterations, kept
  learning_curve.png   episode length, tracking reward and return over iterations, and the periodic
                       evaluation's success rate, MPKPE and MPJPE (end of `holo train`)

Resume continues exactly where the run stopped: the checkpoint holds the weights, normalisers, optimiser
moments, learning-rate scale, iteration and episode statistics, and per process the action-noise RNG, the
environments' whole state (simulations, terrains, timers, episodes, their RNG, the tracked windows) and the
observation the next rollout starts from. A run resumed after iteration k is the same, bit for bit, as one
that was never stopped.

Data parallel: started by `torchrun --nproc_per_node P`, every process steps its own `env.num_envs`
environments with its own seeds, the gradients are averaged across processes before each optimiser step
(gloo on CPU, NCCL on GPU), and rank 0 writes the logs and checkpoints.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist

from holodata.core.config import dataclass_from_dict, read_toml
from holodata.core.errors import HoloError
from holodata.core.files import atomic_write, write_text_atomic
from holotrain import ppo
from holotrain.config import NUM_BODIES, PolicyConfig
from holotrain.env import EnvConfig, RewardConfig, TrackingEnv
from holotrain.env.config import (
    CurriculumConfig,
    ObservationConfig,
    RandomizationConfig,
    SamplingConfig,
    TerminationConfig,
)
from holotrain.env.curriculum import next_level
from holotrain.env.observations import ObsLayout
from holotrain.env.tracking_env import AuxTargets, Observation
from holotrain.policy import Policy

CONFIG_FILE = "config.toml"
METRICS_FILE = "metrics.jsonl"
LAST_CHECKPOINT = "checkpoints/last.pt"
# The reward terms that measure tracking (the rest are regularisers and the alive bonus).
TRACKING_TERMS = ("key_body_pos", "key_body_rot", "key_body_lin_vel", "key_body_ang_vel",
                  "root_lin_vel_ratio", "root_ang_vel_ratio", "five_point")
# Episode statistics are averaged over this many of the most recent finished episodes (as rsl_rl does).
EPISODE_WINDOW = 200


def compact_env() -> EnvConfig:
    """The compact preset's environments: what learns to track within an hour on two CPU cores.

    Each difference from the report's environment was measured on the walking clip (README, "Training"):
    residual actions around the reference plus its inverse-dynamics feedforward (a = 0 is PD replay that
    does not sag under the robot's weight, so the policy learns corrections, not the whole pose); the anchor pose difference in the actor's observation and a reward on the anchor's world
    position (the policy is judged on world-frame body positions, and every report term is root-relative, so
    nothing else tells it it has left the reference's path); a smaller alive bonus, action-rate and
    joint-limit weights (the report's penalties outweigh its tracking terms for an untrained policy: the
    joint-limit count alone cost 1.9 per step against 3.9 of tracking; a bonus of 20 made returns mostly
    survival); no pelvis-drift termination (the report's other terms catch falls); failure-adaptive start
    frames; no terrain (64 environments for an hour cannot learn what 8,192 explore their way out of); and
    the per-episode randomisation (initial-state perturbations, pushes, action delay) on a curriculum that
    starts nominal and ramps to the report's ranges as episodes stop failing. Masses, friction and gains are
    randomised as the report says.
    """
    return EnvConfig(
        num_envs=64,
        action_offset="feedforward",
        obs=ObservationConfig(anchor_in_actor=True),
        rewards=RewardConfig(alive=1.0, action_rate=-0.05, joint_limit=-1.0, anchor_pos=1.0),
        terminations=TerminationConfig(pelvis_drift=math.inf),
        randomization=RandomizationConfig(terrain_height=(0.0, 0.0)),
        curriculum=CurriculumConfig(enabled=True),
        sampling=SamplingConfig(adaptive=True),
    )


@dataclass(frozen=True)
class TrainConfig:
    """Everything a run needs besides the database. `env.num_envs` is per process."""

    preset: str = "compact"
    db: str = ""  # the motion database (a folder made by holodata.pack.writer)
    iterations: int = 1500
    seed: int = 0
    save_every: int = 50
    # Every eval_every iterations (0: never) the current policy is evaluated in deployment mode on
    # eval_windows windows of eval_window_s seconds of `db` (holotrain.evaluation.periodic); the numbers go
    # to metrics.jsonl, TensorBoard and the learning curve. A Trainer given no `db` path skips it.
    eval_every: int = 50
    eval_windows: int = 4
    eval_window_s: float = 10.0
    device: str = "cpu"  # "cuda" puts each process's policy on GPU LOCAL_RANK
    # Intra-op threads of each process. One: the environments' own threads share the cores, and OpenMP
    # workers that spin on a busy core made a compact update 10x slower here than a single thread.
    torch_threads: int = 1
    # Intra-op threads of the PPO update, when the environments' threads are idle (0: as torch_threads).
    update_threads: int = 0
    ppo: ppo.PPOConfig = field(default_factory=ppo.PPOConfig.compact)
    policy: PolicyConfig = field(default_factory=PolicyConfig.compact)
    env: EnvConfig = field(default_factory=compact_env)

    def __post_init__(self):
        # The policy's input widths are not a choice: they follow the environment's observation layout.
        layout = ObsLayout(num_dofs=self.policy.num_actions, num_bodies=NUM_BODIES, horizon=self.env.obs.horizon,
                           anchor=self.env.obs.anchor_in_actor)
        dims = dict(obs_dim=layout.obs_dim, ref_slice=layout.ref_slice, priv_dim=layout.priv_dim)
        if any(getattr(self.policy, k) != v for k, v in dims.items()):
            object.__setattr__(self, "policy", dataclasses.replace(self.policy, **dims))

    @classmethod
    def preset_named(cls, name: str) -> TrainConfig:
        """`paper`: the report's policy, PPO and rewards; `compact`: what learns on a CPU — a small policy
        (`PolicyConfig.compact`), PPO for 64 environments (`PPOConfig.compact`) and the environment of
        `compact_env`."""
        if name == "paper":
            return cls(preset="paper", ppo=ppo.PPOConfig.paper(), policy=PolicyConfig.paper(),
                       env=EnvConfig(num_envs=48, collision="full"))
        if name == "compact":
            return cls()
        raise HoloError(None, f"unknown preset {name!r} (paper or compact)")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def validate(self) -> None:
        """Refuse, with a HoloError, settings that would otherwise fail only after the first rollout; called
        before anything of a run is built or written."""
        problems = []
        if self.env.num_envs < self.ppo.minibatches:  # minibatches split the environments (per process)
            problems.append(f"env.num_envs = {self.env.num_envs} (--envs) cannot fill ppo.minibatches = "
                            f"{self.ppo.minibatches}: use at least {self.ppo.minibatches} environments or fewer "
                            "minibatches")
        for key in ("iterations", "save_every", "torch_threads"):
            if getattr(self, key) < 1:
                problems.append(f"{key} must be at least 1, got {getattr(self, key)}")
        if self.update_threads < 0:
            problems.append(f"update_threads must be 0 (as torch_threads) or more, got {self.update_threads}")
        if self.device not in ("cpu", "cuda"):
            problems.append(f"device must be cpu or cuda, got {self.device!r}")
        if problems:
            raise HoloError(None, "bad training config: " + "; ".join(problems))

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        """Preset defaults overridden by `d` (nested tables for ppo, policy, env); bad keys raise HoloError."""
        try:
            return dataclass_from_dict(cls, d, base=cls.preset_named(d.get("preset", "compact")))
        except (TypeError, ValueError) as e:
            raise HoloError(None, f"bad training config: {e}") from None


def load_config(path: str | os.PathLike | None = None, **overrides) -> TrainConfig:
    """A TOML file (optional) over its preset, then keyword overrides (top-level keys)."""
    return TrainConfig.from_dict({**(read_toml(path) if path is not None else {}), **overrides})


def to_toml(d: dict, prefix: str = "") -> str:
    """TOML text of a nested dict of scalars, strings and lists (what `TrainConfig.to_dict` holds)."""
    def value(v) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, float):
            return "nan" if math.isnan(v) else ("inf" if v == math.inf else "-inf" if v == -math.inf else repr(v))
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, str):
            return json.dumps(v)
        return str(v)

    lines = [f"{k} = {value(v)}" for k, v in d.items() if not isinstance(v, dict)]
    text = "\n".join(lines) + ("\n" if lines else "")
    for k, v in d.items():
        if isinstance(v, dict):
            text += f"\n[{prefix}{k}]\n" + to_toml(v, f"{prefix}{k}.")
    return text


# ---- data parallel ---------------------------------------------------------------------------------


def init_distributed(device: str) -> tuple[int, int]:
    """(rank, world size); joins the torchrun process group when WORLD_SIZE > 1."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        if device == "cuda":
            torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
        dist.init_process_group("nccl" if device == "cuda" else "gloo")
    return (dist.get_rank(), world) if world > 1 else (0, 1)


def broadcast_module(module: torch.nn.Module) -> None:
    """Make every rank hold rank 0's parameters and buffers (normalisers)."""
    if dist.is_initialized():
        for t in list(module.parameters()) + list(module.buffers()):
            dist.broadcast(t.data, 0)


def summed_over_ranks(*counts: int) -> list[int]:
    """Each count summed over the ranks of a data-parallel run (itself in a single process)."""
    if not dist.is_initialized():
        return list(counts)
    t = torch.tensor(counts, dtype=torch.float64)
    dist.all_reduce(t)
    return [int(x) for x in t.tolist()]


def average_normalizers(policy: Policy) -> None:
    """Each rank blends its own rollout into the normalisers; averaging keeps them identical across ranks
    (exact for the mean, the mean of per-rank variances for the variance)."""
    if dist.is_initialized():
        for norm in (policy.normalizer, policy.critic_normalizer):
            for t in (norm.mean, norm.var):
                dist.all_reduce(t)
                t /= dist.get_world_size()


# ---- the run -----------------------------------------------------------------------------------------


def _to_torch(tree):
    """numpy arrays in a nested dict/list become tensors (exact for every dtype), so that the checkpoint
    loads with `weights_only`; the inverse is `_to_numpy`."""
    if isinstance(tree, dict):
        return {k: _to_torch(v) for k, v in tree.items()}
    if isinstance(tree, (list, tuple)):
        return [_to_torch(v) for v in tree]
    return torch.from_numpy(np.ascontiguousarray(tree)) if isinstance(tree, np.ndarray) else tree


def _to_numpy(tree):
    if isinstance(tree, dict):
        return {k: _to_numpy(v) for k, v in tree.items()}
    if isinstance(tree, list):
        return [_to_numpy(v) for v in tree]
    return tree.numpy() if isinstance(tree, torch.Tensor) else tree


class TrainingDiverged(HoloError):
    """A loss became NaN/Inf; the last good checkpoint is left as it was."""


# Memory for whole reference clips with their body states (~1.6 kB per frame: 9 h of 50 fps motion): an
# episode reset then cuts its window instead of running FK over 511 frames (25 ms here, more than the
# step of 64 environments).
REFERENCE_CACHE_BYTES = 2 << 30


def open_source(db: str | os.PathLike, frame_cache_bytes: int = REFERENCE_CACHE_BYTES):
    from holodata.pack.motiondb import MotionDB

    return MotionDB(db, frame_cache_bytes=frame_cache_bytes)


class Trainer:
    """One process of a run: its environments, the (replicated) policy, optimiser and RNG streams."""

    def __init__(self, cfg: TrainConfig, source, run_dir: str | os.PathLike):
        """`source`: the reference motions (`open_source(cfg.db)`, or any `ReferenceSource`)."""
        cfg.validate()
        self.cfg, self.run_dir = cfg, Path(run_dir)
        self.rank, self.world = init_distributed(cfg.device)
        torch.set_num_threads(cfg.torch_threads)
        local = int(os.environ.get("LOCAL_RANK", "0"))
        self.device = torch.device(f"cuda:{local}" if cfg.device == "cuda" else "cpu")
        self.env = TrackingEnv(source, cfg.env, seed=cfg.seed * 1000 + self.rank)
        layout = self.env.layout
        if (layout.obs_dim, layout.ref_slice, layout.priv_dim) != (
                cfg.policy.obs_dim, cfg.policy.ref_slice, cfg.policy.priv_dim):
            raise HoloError(None, f"policy expects obs {cfg.policy.obs_dim}, ref {cfg.policy.ref_slice}, priv "
                                  f"{cfg.policy.priv_dim}; the environment gives {layout.obs_dim}, "
                                  f"{layout.ref_slice}, {layout.priv_dim}")
        torch.manual_seed(cfg.seed)  # the same initial weights on every rank
        self.policy = Policy(cfg.policy).to(self.device)
        self.policy.interface = cfg.env.interface()
        self.optimizer = ppo.make_optimizer(self.policy, cfg.ppo)
        self.generator = torch.Generator().manual_seed(cfg.seed * 1000 + self.rank)
        self.lr_scale = 1.0
        self.obs: Observation | None = None  # where the next rollout starts; None: reset the environments
        self.iteration = 0
        self.episodes = {"length": collections.deque(maxlen=EPISODE_WINDOW),
                         "return": collections.deque(maxlen=EPISODE_WINDOW)}
        self.total_steps = 0
        self._periodic_eval = None  # built at its first use

    # -- checkpoints ------------------------------------------------------------------------------------

    def _process_state(self) -> dict:
        """This process's own part of the run: its noise RNG, environments and next observation."""
        if self.obs is None:
            self.obs = self.env.reset()
        return _to_torch({"torch": self.generator.get_state(), "env": self.env.state_dict(),
                          "obs": dataclasses.asdict(self.obs)})

    def checkpoint(self) -> dict:
        """Plain-typed state of the run (loadable with weights_only); `holotrain.policy.load_policy`
        reads its "config" and "model" entries."""
        processes = [self._process_state()]
        if self.world > 1:
            processes = [None] * self.world
            dist.all_gather_object(processes, self._process_state())
        return {
            "config": dataclasses.asdict(self.cfg.policy),
            "model": self.policy.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "lr_scale": self.lr_scale,
            "iteration": self.iteration,
            "total_steps": self.total_steps,
            "episodes": {k: list(v) for k, v in self.episodes.items()},
            "processes": processes,
            "train_config": self.cfg.to_dict(),
            "interface": self.cfg.env.interface(),
        }

    def save(self) -> Path:
        """Atomic write of checkpoints/last.pt (and a numbered copy every save_every) on rank 0."""
        ckpt = self.checkpoint()
        last = self.run_dir / LAST_CHECKPOINT
        if self.rank == 0:
            paths = [last]
            if self.iteration % self.cfg.save_every == 0:
                paths.append(last.with_name(f"model_{self.iteration:06d}.pt"))
            for path in paths:
                with atomic_write(path) as tmp:
                    torch.save(ckpt, tmp)
        return last

    def load(self, path: str | os.PathLike) -> None:
        """Restore everything `checkpoint` saved; the next `run` continues from the saved observation."""
        try:
            # On the CPU: RNG states must stay there; load_state_dict moves the rest to the policy's device.
            ckpt = torch.load(path, map_location="cpu", weights_only=True)
        except FileNotFoundError:
            raise HoloError(path, "no checkpoint to resume from") from None
        except Exception as e:  # torch raises many types for a file that is not a checkpoint
            raise HoloError(path, f"not a training checkpoint ({type(e).__name__})") from None
        if "optimizer" not in ckpt or "processes" not in ckpt:
            raise HoloError(path, "not a training checkpoint (no optimizer or environment state)")
        if len(ckpt["processes"]) != self.world:
            raise HoloError(path, f"saved by {len(ckpt['processes'])} processes, resumed with {self.world}")
        self.policy.load_state_dict(ckpt["model"])
        self.optimizer.load_state_dict(ckpt["optimizer"])
        self.lr_scale = float(ckpt["lr_scale"])
        self.iteration = int(ckpt["iteration"])
        self.total_steps = int(ckpt["total_steps"])
        for k, v in ckpt["episodes"].items():
            self.episodes[k].clear()
            self.episodes[k].extend(v)
        own = ckpt["processes"][self.rank]
        self.generator.set_state(own["torch"])
        self.env.load_state_dict(_to_numpy(own["env"]))
        obs = _to_numpy(own["obs"])
        self.obs = Observation(obs=obs["obs"], critic_obs=obs["critic_obs"], aux=AuxTargets(**obs["aux"]))

    # -- the loop ---------------------------------------------------------------------------------------

    def _writer(self):
        from torch.utils.tensorboard import SummaryWriter

        return SummaryWriter(str(self.run_dir / "tb"), purge_step=self.iteration + 1)

    def write_config(self) -> None:
        if self.rank == 0:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            header = "# holo train: the resolved configuration of this run (usable as --config)\n"
            write_text_atomic(self.run_dir / CONFIG_FILE, header + to_toml(self.cfg.to_dict()))

    def run(self, iterations: int, on_iteration: Callable[[dict], None] | None = None,
            max_seconds: float | None = None) -> dict:
        """Train until `iterations` in total (counting those before a resume), or until the first iteration
        that ends more than `max_seconds` after the start. Returns the last metrics.

        Raises TrainingDiverged on a NaN/Inf loss, before anything of that iteration is saved.
        """
        start = time.monotonic()
        cfg = self.cfg
        self.write_config()
        writer = self._writer() if self.rank == 0 else None
        broadcast_module(self.policy)
        if self.obs is None:
            self.obs = self.env.reset()
        metrics: dict = {}
        try:
            while self.iteration < iterations and not self._out_of_time(start, max_seconds):
                t0 = time.perf_counter()
                rollout, self.obs, stats = ppo.collect_rollout(self.policy, self.env, self.obs,
                                                               cfg.ppo.rollout_steps, self.generator)
                t1 = time.perf_counter()
                rollout.advantages, rollout.returns = ppo.gae(
                    rollout.rewards * cfg.ppo.reward_scale, rollout.values, rollout.next_values,
                    rollout.terminated, rollout.dones, cfg.ppo.gamma, cfg.ppo.lam)
                explained = ppo.explained_variance(rollout.values, rollout.returns)
                torch.set_num_threads(cfg.update_threads or cfg.torch_threads)
                try:
                    self.lr_scale, losses = ppo.update(self.policy, self.optimizer, rollout, cfg.ppo,
                                                       self.lr_scale, self.generator)
                except ppo.NonFiniteLoss as e:
                    raise TrainingDiverged(
                        None, f"non-finite loss at iteration {self.iteration + 1} ({e}); stopped, the last "
                              f"good checkpoint is {self.run_dir / LAST_CHECKPOINT} "
                              f"(iteration {self.iteration})") from None
                finally:
                    torch.set_num_threads(cfg.torch_threads)
                # The update used the normalisers the rollout was collected with; the new statistics
                # apply from the next rollout on, so the first epoch's ratio is exactly 1. (The first
                # rollout, unnormalised, sets them: reset states alone have zero variance in some terms,
                # e.g. the previous action, which the normaliser would then scale up 300-fold.)
                self.policy.update_normalizers(rollout.obs, rollout.critic_obs)
                average_normalizers(self.policy)
                t2 = time.perf_counter()
                self.iteration += 1
                steps = rollout.rewards.numel() * self.world
                self.total_steps += steps
                self.episodes["length"].extend(stats.lengths.tolist())
                self.episodes["return"].extend(stats.returns.tolist())
                # Every rank moves its level by the same summed counts, so all stay at one level.
                ended, failed = summed_over_ranks(len(stats.lengths), stats.failures)
                self.env.set_curriculum_level(next_level(cfg.env.curriculum, self.env.curriculum_level, ended,
                                                         failed))
                metrics = self._metrics(rollout, stats, losses, explained, t1 - t0, t2 - t1, steps)
                self.save()
                if cfg.eval_every > 0 and self.iteration % cfg.eval_every == 0 and cfg.db and self.rank == 0:
                    metrics.update(self.periodic_eval())
                if writer is not None:
                    self._log(writer, metrics)
                if on_iteration is not None and self.rank == 0:
                    on_iteration(metrics)
        finally:
            if writer is not None:
                writer.close()
        return metrics

    def periodic_eval(self) -> dict:
        """The current policy's deployment-mode evaluation (`holotrain.evaluation.periodic`)."""
        from holotrain.evaluation.periodic import PeriodicEval

        if self._periodic_eval is None:
            self._periodic_eval = PeriodicEval.of_database(self.cfg.db, self.cfg.eval_windows,
                                                           self.cfg.eval_window_s)
        return self._periodic_eval(self.policy)

    def _out_of_time(self, start: float, max_seconds: float | None) -> bool:
        """Rank 0's clock decides, so that every rank stops after the same iteration."""
        late = torch.tensor(float(max_seconds is not None and time.monotonic() - start > max_seconds),
                            device=self.device)
        if self.world > 1:
            dist.broadcast(late, 0)
        return bool(late.item())

    def _metrics(self, rollout, stats, losses, explained, rollout_s, update_s, steps) -> dict:
        weights = self.cfg.env.rewards.weights()
        terms = stats.reward_terms
        mean = {k: float(np.mean(v)) if v else float("nan") for k, v in self.episodes.items()}
        return {
            "iteration": self.iteration,
            "total_steps": self.total_steps,
            "reward_per_step": float(rollout.rewards.mean()),
            "tracking_reward": sum(weights[k] * terms[k] for k in TRACKING_TERMS),
            "episode_length": mean["length"],
            "episode_return": mean["return"],
            "failures": stats.failures,
            "curriculum_level": self.env.curriculum_level,
            "rollout_s": rollout_s,
            "update_s": update_s,
            "steps_per_s": steps / (rollout_s + update_s),
            "explained_variance": explained,
            "action_std": float(self.policy.std.detach().mean()),
            **{f"loss_{k}": v for k, v in losses.items()},
            **{f"term_{k}": v for k, v in terms.items()},
        }

    def _log(self, writer, m: dict) -> None:
        it = m["iteration"]
        for k, v in m.items():
            if k != "iteration" and isinstance(v, (int, float)) and math.isfinite(v):
                group = ("reward" if k.startswith("term_") or "reward" in k else "episode" if k.startswith("episode")
                         or k == "curriculum_level"
                         else "loss" if k.startswith("loss_") else "eval" if k.startswith("eval_") else "perf")
                writer.add_scalar(f"{group}/{k}", v, it)
        with open(self.run_dir / METRICS_FILE, "a", encoding="utf-8") as f:
            f.write(json.dumps(m) + "\n")


def plot_learning_curve(run_dir: str | os.PathLike) -> Path:
    """learning_curve.png in the run directory: mean episode length, tracking reward per step and episode
    return over iterations, from metrics.jsonl; below them, where the run has a periodic evaluation, its
    success rate, MPKPE and MPJPE at the iterations it was measured."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dir = Path(run_dir)
    rows = [json.loads(line) for line in (run_dir / METRICS_FILE).read_text(encoding="utf-8").splitlines()]
    panels = [("episode_length", "mean episode length (steps)"), ("tracking_reward", "tracking reward per step"),
              ("episode_return", "mean episode return")]
    if any("eval_mpkpe_mm" in m for m in rows):
        panels += [("eval_success_rate_pct", "eval success rate (%)"), ("eval_mpkpe_mm", "eval MPKPE (mm)"),
                   ("eval_mpjpe_rad", "eval MPJPE (rad)")]
    fig, axes = plt.subplots(len(panels) // 3, 3, figsize=(12.6, 3.4 * (len(panels) // 3)), squeeze=False)
    for ax, (key, title) in zip(axes.flat, panels, strict=True):
        measured = [m for m in rows if m.get(key) is not None]
        it = [m["iteration"] for m in measured]
        y = np.array([m[key] for m in measured], dtype=np.float64)
        if key.startswith("eval_"):
            ax.plot(it, y, lw=1.2, marker="o", ms=3)  # measured only every eval_every iterations
        else:
            ax.plot(it, y, lw=1.2)
        if key == "eval_success_rate_pct":
            ax.set_ylim(-3, 103)
        # An exploded simulation step can cost a return of -1e11; the axis keeps to the bulk of the run.
        finite = y[np.isfinite(y)]
        if finite.size > 20:
            lo, hi = np.percentile(finite, [5, 95])
            pad = 0.5 * (hi - lo) or 1.0
            if finite.min() < lo - pad or finite.max() > hi + pad:
                ax.set_ylim(lo - pad, hi + pad)
                title += " (outliers cut)"
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("iteration")
        ax.grid(alpha=0.3)
    fig.suptitle(f"{run_dir.name}: {rows[-1]['total_steps']:,} environment steps", fontsize=10)
    fig.tight_layout()
    out = run_dir / "learning_curve.png"
    with atomic_write(out) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return out


def resume_config(run_dir: str | os.PathLike) -> TrainConfig:
    """The configuration a run was started with (its config.toml)."""
    path = Path(run_dir) / CONFIG_FILE
    if not path.is_file():
        raise HoloError(run_dir, f"not a run directory (no {CONFIG_FILE})")
    return load_config(path)
