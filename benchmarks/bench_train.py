"""Training throughput, figure (a): tracking-environment control steps/s against bare `mj_step` on the same model.

    python benchmarks/bench_train.py [--envs 32] [--steps 100] [--threads 2] [--repeats 3] [--json]

Bare stepping is measured four ways on N copies of the G1 sim model (50 Hz control = 4 physics steps),
started at the same reference states the environment starts from and holding their joint targets:
one `mj_step` call per physics step, one `nstep=4` call per control step, a thread pool over environment
chunks (`nstep=4`), and `mujoco.rollout` with one model per environment. The environment number is
`TrackingEnv` with the full training randomisation (rough terrain, pushes, delays, noise) and with the
deployment setting, both driven by PD replay of the walking clip (auto-resets included).
All figures are control steps/s of the N environments together (1 control step = 4 physics steps);
`mj_step_equiv_per_s` is the best bare method, so `env_steps_per_s / mj_step_equiv_per_s` is the share of raw
simulation speed the environment keeps. Methods are timed in turns, best of `--repeats`.

Figures (b) sequence vs sliding-window PPO update throughput (`seq_ppo_speedup`) and (c) one iteration's
`rollout_s` / `update_s` come from `bench_train_ppo.py` (see there).
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import mujoco
import numpy as np
from mujoco import rollout

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from holodata.core.robot import build_sim_model, g1  # noqa: E402
from holodata.formats.motion import RobotMotion  # noqa: E402
from holotrain.env import EnvConfig, MotionListSource, TrackingEnv  # noqa: E402
from holotrain.env.frames import to_local  # noqa: E402

WALK = Path(__file__).resolve().parents[2] / "shared" / "data" / "g1_csv" / "walk1_subject1.csv"
DECIMATION = 4


def _at_reference(models, datas, start):
    """Every simulation back at its reference start state (qpos, qvel) holding that frame's joint targets."""
    qpos, qvel = start
    for i, (m, d) in enumerate(zip(models, datas, strict=True)):
        mujoco.mj_resetData(m, d)
        d.qpos[:] = qpos[i]
        d.qvel[:] = qvel[i]
        d.ctrl[:] = qpos[i, 7:]


def bare_runners(start: tuple[np.ndarray, np.ndarray], threads: int, pool: ThreadPoolExecutor,
                 roll: rollout.Rollout) -> dict:
    """name → (prepare, control_step) for N bare G1 simulations started at the reference states `start`
    (qpos (N, 36), qvel (N, 35)), one per stepping method."""
    n = start[0].shape[0]
    model = build_sim_model(g1())
    models = [copy.copy(model) for _ in range(n)]
    datas = [mujoco.MjData(m) for m in models]
    prepare = lambda: _at_reference(models, datas, start)  # noqa: E731

    def per_physics_step():
        for m, d in zip(models, datas, strict=True):
            for _ in range(DECIMATION):
                mujoco.mj_step(m, d)

    def nstep():
        for m, d in zip(models, datas, strict=True):
            mujoco.mj_step(m, d, nstep=DECIMATION)

    chunks = [range(j, n, threads) for j in range(threads)]

    def chunk(ids):
        for i in ids:
            mujoco.mj_step(models[i], datas[i], nstep=DECIMATION)

    kind = mujoco.mjtState.mjSTATE_FULLPHYSICS
    ctrl = np.repeat(start[0][:, None, 7:], DECIMATION, axis=1)
    scratch = [mujoco.MjData(model) for _ in range(threads)]
    state = np.empty((n, mujoco.mj_stateSize(model, kind)))

    def prepare_rollout():
        prepare()
        for i, d in enumerate(datas):
            mujoco.mj_getState(models[i], d, state[i], kind)

    def rollout_step():
        states, _ = roll.rollout(models, scratch, state, ctrl)
        state[:] = states[:, -1]

    return {
        "bare_loop_1_step_per_call": (prepare, per_physics_step),
        "bare_loop_nstep4": (prepare, nstep),
        f"bare_threads{threads}_nstep4": (prepare, lambda: list(pool.map(chunk, chunks))),
        f"bare_rollout{threads}_nstep4": (prepare_rollout, rollout_step),
    }


def start_states(source: MotionListSource, n: int) -> tuple[np.ndarray, np.ndarray]:
    """qpos (N, 36) and qvel (N, 35) at the first frames of N sampled reference windows."""
    w = source.sample_windows(n, 1, np.random.default_rng(0))
    quat = w["root_quat_w"][:, 0]
    qpos = np.concatenate([w["root_pos_w"][:, 0], quat, w["dof_pos"][:, 0]], axis=-1)
    ang_b = to_local(quat, w["body_ang_vel_w"][:, 0, 0])
    qvel = np.concatenate([w["body_lin_vel_w"][:, 0, 0], ang_b, w["dof_vel"][:, 0]], axis=-1)
    return qpos, qvel


def reference_source() -> MotionListSource:
    """The walking clip when ../shared is there, else 20 s of standing in the default pose."""
    if WALK.is_file():
        from holodata.ingest.convert import convert_file

        return MotionListSource([convert_file(WALK)])
    spec = g1()
    T = 1000
    pos = np.tile([0.0, 0.0, spec.default_root_height], (T, 1))
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (T, 1))
    return MotionListSource([RobotMotion(50.0, pos, quat, np.tile(spec.default_dof_pos, (T, 1)))])


def env_runner(env: TrackingEnv):
    """(prepare, control_step) of `TrackingEnv` under PD replay of the reference (auto-resets included)."""
    rows = np.arange(env.num_envs)

    def step():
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


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", type=int, default=32)
    p.add_argument("--steps", type=int, default=100, help="control steps per measurement")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=3, help="best of this many runs per figure")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)

    source = reference_source()
    n = args.envs
    train = TrackingEnv(source, EnvConfig(num_envs=n, num_threads=args.threads), seed=0)
    deploy = TrackingEnv(source, EnvConfig.deployment(num_envs=n, num_threads=args.threads), seed=0)
    with ThreadPoolExecutor(args.threads) as pool, rollout.Rollout(nthread=args.threads) as roll:
        runners = bare_runners(start_states(source, n), args.threads, pool, roll)
        runners["env_train"] = env_runner(train)
        runners["env_deploy"] = env_runner(deploy)
        rates = measure(runners, n, args.steps, args.repeats)
    train.close()
    deploy.close()
    bare = {k: v for k, v in rates.items() if k.startswith("bare_")}
    equiv = max(bare.values())
    res = {"env_steps_per_s": rates["env_train"], "env_deploy_steps_per_s": rates["env_deploy"],
           "mj_step_equiv_per_s": equiv, "env_vs_bare": rates["env_train"] / equiv,
           **{f"{k}_control_steps_per_s": v for k, v in bare.items()}}
    # (b) sequence vs sliding-window PPO update and (c) one iteration's rollout/update split.
    import bench_train_ppo

    ppo_res = {**bench_train_ppo.ppo_speedup(), **bench_train_ppo.iteration_split()}
    res.update(ppo_res)
    if args.json:
        print(json.dumps(res))
        return 0
    print(f"(a) environment throughput: {n} G1 environments, {args.threads} threads, {args.steps} control steps "
          f"of 4 physics steps, best of {args.repeats}")
    for k, v in bare.items():
        print(f"    {k:<28s} {v:8.0f} control steps/s ({DECIMATION * v:8.0f} physics steps/s)")
    print(f"    {'TrackingEnv, training':<28s} {rates['env_train']:8.0f} control steps/s "
          f"({100 * rates['env_train'] / equiv:.0f}% of the best bare stepping)")
    print(f"    {'TrackingEnv, deployment':<28s} {rates['env_deploy']:8.0f} control steps/s "
          f"({100 * rates['env_deploy'] / equiv:.0f}%)")
    bench_train_ppo.print_figures(ppo_res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
