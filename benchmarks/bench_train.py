"""Training throughput, figure (a): tracking-environment control steps/s against bare `mj_step` on the same models.

    python benchmarks/bench_train.py [--envs 32] [--steps 100] [--threads 2] [--repeats 3] [--env-only] [--json]

Bare stepping is measured four ways on copies of the training environment's own N models (its collision
model, terrain and randomised physics; 50 Hz control = 4 physics steps), replaying what the environment
simulated: each control step starts every simulation from the state the environment's step started from
(recorded in a first run, resets and pushes included) and holds the same joint targets. The methods: one
`mj_step` call per physics step, one `nstep=4` call per control step, a thread pool of `--threads` over
environment chunks (`nstep=4`), and `mujoco.rollout` with one model per environment. The environment number
is `TrackingEnv` in the compact preset's training setting (`holotrain.train.compact_env`: its randomisation
at the curriculum's first level, observation noise, windows read from the clip packed into a database and
opened as `holo train` opens it) and in the deployment setting, both driven by PD replay of the walking clip
(a = 0 under residual actions; auto-resets included).
All figures are control steps/s of the N environments together (1 control step = 4 physics steps);
`mj_step_equiv_per_s` is the best bare method, so `env_steps_per_s / mj_step_equiv_per_s` is the share of raw
simulation speed the environment keeps. Methods are timed in turns, best of `--repeats`.

`breakdown_ms` splits one training control step (all N environments) into its phases, timed by wrapping
them in a separate run: physics (stepping and the worker threads' state copies), state (the batched
`RobotState`), observations, rewards and terminations, resets (new windows, terrain, initial states and the
first observation of the reset environments) and the rest of `step`; `policy_forward` is the compact
policy's action and value for the N observations (one torch thread, as `holo train` runs), which a training
step adds to the environment's.

Figures (b) sequence vs sliding-window PPO update throughput (`seq_ppo_speedup`) and (c) one iteration's
`rollout_s` / `update_s` come from `bench_train_ppo.py` (see there); `--env-only` leaves them out.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import mujoco
import numpy as np
from mujoco import rollout

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from holodata.core.robot import g1  # noqa: E402
from holodata.formats.motion import RobotMotion  # noqa: E402
from holotrain.env import EnvConfig, MotionListSource, TrackingEnv, tracking_env  # noqa: E402
from holotrain.train import compact_env  # noqa: E402

WALK = Path(__file__).resolve().parents[2] / "shared" / "data" / "g1_csv" / "walk1_subject1.csv"
DECIMATION = 4


INTEGRATION = mujoco.mjtState.mjSTATE_INTEGRATION
FULLPHYSICS = mujoco.mjtState.mjSTATE_FULLPHYSICS


def record_physics(env: TrackingEnv, steps: int) -> dict[str, np.ndarray]:
    """What the physics of `steps` control steps of `env` (PD replay from a reset, auto-resets included)
    started from: per step and environment the integration state (steps, N, S), the same as full physics
    state for `mujoco.rollout` (steps, N, S'), and the joint targets held (steps, N, nu)."""
    prepare, control_step = env_runner(env)
    prepare()
    sim, k = env.sim, [0]
    rec = {"integration": np.empty((steps, env.num_envs, mujoco.mj_stateSize(sim.models[0], INTEGRATION))),
           "fullphysics": np.empty((steps, env.num_envs, mujoco.mj_stateSize(sim.models[0], FULLPHYSICS))),
           "ctrl": np.empty((steps, env.num_envs, sim.models[0].nu))}
    step = sim.step

    def recording(ctrl):
        for i, (m, d) in enumerate(zip(sim.models, sim.datas, strict=True)):
            mujoco.mj_getState(m, d, rec["integration"][k[0], i], INTEGRATION)
            mujoco.mj_getState(m, d, rec["fullphysics"][k[0], i], FULLPHYSICS)
        rec["ctrl"][k[0]] = ctrl
        k[0] += 1
        step(ctrl)

    sim.step = recording
    try:
        for _ in range(steps):
            control_step()
    finally:
        del sim.step
    return rec


def bare_runners(env_models: list[mujoco.MjModel], physics: dict[str, np.ndarray], threads: int,
                 pool: ThreadPoolExecutor, roll: rollout.Rollout) -> dict:
    """name → (prepare, control_step) for bare simulations of copies of `env_models` replaying the recorded
    `physics` (`record_physics`): control step k starts every simulation from the environment's state before
    its step k and holds its targets, so bare stepping simulates what the environment simulated (resets and
    pushes included) and nothing else. One entry per stepping method."""
    models = [copy.copy(m) for m in env_models]
    datas = [mujoco.MjData(m) for m in models]
    n, states, ctrls = len(models), physics["integration"], physics["ctrl"]
    k = [0]

    def prepare():
        k[0] = 0

    def load(i):
        mujoco.mj_setState(models[i], datas[i], states[k[0], i], INTEGRATION)
        datas[i].ctrl[:] = ctrls[k[0], i]

    def per_physics_step():
        for i in range(n):
            load(i)
            for _ in range(DECIMATION):
                mujoco.mj_step(models[i], datas[i])
        k[0] += 1

    def nstep():
        for i in range(n):
            load(i)
            mujoco.mj_step(models[i], datas[i], nstep=DECIMATION)
        k[0] += 1

    chunks = [range(j, n, threads) for j in range(threads)]

    def chunk(ids):
        for i in ids:
            load(i)
            mujoco.mj_step(models[i], datas[i], nstep=DECIMATION)

    def threaded():
        list(pool.map(chunk, chunks))
        k[0] += 1

    scratch = [mujoco.MjData(models[0]) for _ in range(threads)]
    ctrl4 = np.repeat(ctrls[:, :, None], DECIMATION, axis=2)

    def rollout_step():
        roll.rollout(models, scratch, physics["fullphysics"][k[0]], ctrl4[k[0]])
        k[0] += 1

    return {
        "bare_loop_1_step_per_call": (prepare, per_physics_step),
        "bare_loop_nstep4": (prepare, nstep),
        f"bare_threads{threads}_nstep4": (prepare, threaded),
        f"bare_rollout{threads}_nstep4": (prepare, rollout_step),
    }


def reference_motion() -> RobotMotion:
    """The walking clip when ../shared is there, else 20 s of standing in the default pose."""
    if WALK.is_file():
        from holodata.ingest.convert import convert_file

        return convert_file(WALK)
    spec = g1()
    T = 1000
    pos = np.tile([0.0, 0.0, spec.default_root_height], (T, 1))
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (T, 1))
    return RobotMotion(50.0, pos, quat, np.tile(spec.default_dof_pos, (T, 1)))


def training_source(motion: RobotMotion, folder: Path):
    """`motion` packed into a database in `folder` and opened as `holo train` opens its database."""
    from holodata.formats.holonpz import write_holomotion_npz
    from holodata.pack.writer import pack
    from holotrain.train import open_source

    npz = write_holomotion_npz(folder / "clip.npz", motion, g1())
    pack([npz], folder / "db")
    return open_source(folder / "db")


def env_runner(env: TrackingEnv):
    """(prepare, control_step) of `TrackingEnv` under PD replay of the reference (auto-resets included)."""
    rows = np.arange(env.num_envs)
    residual = env.cfg.action_offset != "default"  # a = 0 commands the reference's next frame

    def step():
        if residual:
            env.step(np.zeros((env.num_envs, env.num_actions)))
            return
        w = env.windows
        f = np.minimum(env.step_count + 1, w.valid_length - 1)
        env.step((w.dof_pos[rows, f] - env.default_dof_pos) / env.action_scale)

    return env.reset, step


def measure(runners: dict, n: int, steps: int, repeats: int) -> dict[str, float]:
    """Control steps/s (all N environments together) of each runner: the best of `repeats` runs, taken in
    turns so that load from other jobs on the machine hits every method alike."""
    best = dict.fromkeys(runners, 0.0)
    for _ in range(repeats):
        for name, (prepare, step) in runners.items():
            prepare()
            t = time.perf_counter()
            for _ in range(steps):
                step()
            best[name] = max(best[name], n * steps / (time.perf_counter() - t))
    return best


PHASES = ("physics", "state", "observations", "rewards_terminations", "resets", "other")


def step_breakdown(env: TrackingEnv, steps: int) -> dict[str, float]:
    """ms per control step of each phase of `env.step` (PD replay, auto-resets included; see the module doc).

    Each phase is timed by wrapping the method or function the step calls for it; inside the reset branch
    the state and observation of the reset environments count as resets. `other` is the rest of the step.
    """
    prepare, control_step = env_runner(env)
    prepare()
    spent = dict.fromkeys(PHASES, 0.0)
    observed = [0]  # observation calls in this step: the first is the step's, a second the reset rows'

    def timed(fn, phase):
        def run(*args, **kwargs):
            t = time.perf_counter()
            out = fn(*args, **kwargs)
            spent[phase(*args, **kwargs) if callable(phase) else phase] += time.perf_counter() - t
            return out
        return run

    def observe_phase(*args, **kwargs):
        observed[0] += 1
        return "observations" if observed[0] == 1 else "resets"

    sim_state = env.sim.state
    env.sim.step = timed(env.sim.step, "physics")
    env.sim.state = timed(sim_state, lambda rows=None: "state" if rows is None else "resets")
    env._observe = timed(env._observe, observe_phase)
    env._sample = timed(env._sample, "resets")
    env._reset_envs = timed(env._reset_envs, "resets")
    env.windows.write = timed(env.windows.write, "resets")
    patched = {name: getattr(tracking_env, name) for name in ("compute_rewards", "compute_failures", "_merge_rows")}
    tracking_env.compute_rewards = timed(patched["compute_rewards"], "rewards_terminations")
    tracking_env.compute_failures = timed(patched["compute_failures"], "rewards_terminations")
    tracking_env._merge_rows = timed(patched["_merge_rows"], "resets")
    try:
        total = 0.0
        for _ in range(steps):
            observed[0] = 0
            t = time.perf_counter()
            control_step()
            total += time.perf_counter() - t
    finally:
        for name, fn in patched.items():
            setattr(tracking_env, name, fn)
        for name in ("_observe", "_sample", "_reset_envs"):
            delattr(env, name)
        del env.sim.step, env.sim.state, env.windows.write
    spent["other"] = total - sum(spent.values())
    return {k: 1e3 * v / steps for k, v in spent.items()}


def policy_forward_ms(env: TrackingEnv, steps: int) -> float:
    """ms per control step of the compact policy's action mean (one KV-cache token) and value for the
    environment's N observations, with one torch thread as `holo train` runs; the cache starts empty every
    32 steps, as each rollout of the compact preset does."""
    import torch

    from holotrain.config import PolicyConfig
    from holotrain.policy import Policy

    torch.set_num_threads(1)
    layout = env.layout
    policy = Policy(PolicyConfig.compact(obs_dim=layout.obs_dim, ref_slice=layout.ref_slice,
                                         priv_dim=layout.priv_dim))
    first = env.reset()
    obs = torch.as_tensor(first.obs, dtype=torch.float32)
    critic = torch.as_tensor(first.critic_obs, dtype=torch.float32)
    total = 0.0
    with torch.no_grad():
        for i in range(steps + 1):
            if i % 32 == 0:
                cache = policy.new_cache(env.num_envs)
            t = time.perf_counter()
            policy.step(obs, cache)
            policy.value(critic)
            if i:  # the first call warms up
                total += time.perf_counter() - t
    return 1e3 * total / steps


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", type=int, default=32)
    p.add_argument("--steps", type=int, default=100, help="control steps per measurement")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=3, help="best of this many runs per figure")
    p.add_argument("--env-only", action="store_true", help="leave out the PPO figures (b) and (c)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)

    motion = reference_motion()
    n = args.envs
    tmp = tempfile.TemporaryDirectory(prefix="bench_train_")
    # The training environment reads its windows from a packed database, as `holo train` does.
    train = TrackingEnv(training_source(motion, Path(tmp.name)),
                        compact_env().replace(num_envs=n, num_threads=args.threads), seed=0)
    deploy = TrackingEnv(MotionListSource([motion]), EnvConfig.deployment(num_envs=n, num_threads=args.threads),
                         seed=0)
    physics = record_physics(train, args.steps)
    with ThreadPoolExecutor(args.threads) as pool, rollout.Rollout(nthread=args.threads) as roll:
        runners = bare_runners(train.sim.models, physics, args.threads, pool, roll)
        runners["env_train"] = env_runner(train)
        runners["env_deploy"] = env_runner(deploy)
        rates = measure(runners, n, args.steps, args.repeats)
    breakdown = step_breakdown(train, args.steps * args.repeats)
    forward = policy_forward_ms(train, args.steps)
    train.close()
    deploy.close()
    tmp.cleanup()
    bare = {k: v for k, v in rates.items() if k.startswith("bare_")}
    equiv = max(bare.values())
    res = {"env_steps_per_s": rates["env_train"], "env_deploy_steps_per_s": rates["env_deploy"],
           "mj_step_equiv_per_s": equiv, "env_vs_bare": rates["env_train"] / equiv,
           **{f"{k}_control_steps_per_s": v for k, v in bare.items()},
           "collision": train.cfg.collision, "breakdown_ms": breakdown, "policy_forward_ms": forward}
    ppo_res = {}
    if not args.env_only:
        # (b) sequence vs sliding-window PPO update and (c) one iteration's rollout/update split.
        import bench_train_ppo

        ppo_res = {**bench_train_ppo.ppo_speedup(), **bench_train_ppo.iteration_split()}
        res.update(ppo_res)
    if args.json:
        print(json.dumps(res))
        return 0
    print(f"(a) environment throughput: {n} G1 environments ({train.cfg.collision} collision), {args.threads} "
          f"threads, {args.steps} control steps of 4 physics steps, best of {args.repeats}")
    for k, v in bare.items():
        print(f"    {k:<28s} {v:8.0f} control steps/s ({DECIMATION * v:8.0f} physics steps/s)")
    print(f"    {'TrackingEnv, training':<28s} {rates['env_train']:8.0f} control steps/s "
          f"({100 * rates['env_train'] / equiv:.0f}% of the best bare stepping)")
    print(f"    {'TrackingEnv, deployment':<28s} {rates['env_deploy']:8.0f} control steps/s "
          f"({100 * rates['env_deploy'] / equiv:.0f}%)")
    print(f"    one training control step of {n} environments, ms: "
          + ", ".join(f"{k} {v:.2f}" for k, v in breakdown.items()) + f"; policy forward {forward:.2f}")
    if ppo_res:
        bench_train_ppo.print_figures(ppo_res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
