"""`holo train`: sequence-level PPO of the Transformer policy on the MuJoCo G1 tracking environment."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from holodata.core.config import dataclass_from_dict
from holodata.core.errors import HoloError
from holodata.core.files import json_safe

from .common import console, fail, print_json, progress

# Without a terminal (nohup, CI) the progress bar is off; print a line every this many iterations.
LOG_EVERY = 10


def train(
    db: Annotated[Path | None, typer.Option("--db", help="Motion database folder (holodata pack).")] = None,
    out: Annotated[Path | None, typer.Option("--out", help="Run directory for config, logs, checkpoints.")] = None,
    config: Annotated[Path | None, typer.Option("--config", help="TOML file over its preset: "
                                                "top-level keys and ppo, policy, env tables.")] = None,
    preset: Annotated[str | None, typer.Option("--preset", help="compact (CPU, default) or paper.")] = None,
    iterations: Annotated[int | None, typer.Option("--iterations", help="Total iterations of the run.")] = None,
    envs: Annotated[int | None, typer.Option("--envs", help="Environments per process.")] = None,
    seed: Annotated[int | None, typer.Option("--seed", help="Seed of weights, actions and environments.")] = None,
    minutes: Annotated[float | None, typer.Option("--minutes", help="Stop after the iteration that passes "
                                                  "this wall-clock budget.")] = None,
    resume: Annotated[Path | None, typer.Option("--resume", help="Continue this run directory from its "
                                                "last checkpoint.")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", help="No progress output.")] = False,
    json_out: Annotated[bool, typer.Option("--json", help="Print the run's last metrics, checkpoint and "
                                           "curve as JSON.")] = False,
) -> None:
    """Train a tracking policy with sequence-level PPO; every iteration is checkpointed atomically.

    Each of the environments steps T = rollout_steps times with the policy's KV cache, then PPO updates on
    whole (environment, T) segments with one sequence forward per minibatch. A NaN/Inf loss stops the run
    and keeps the last good checkpoint. Data parallel: launch with torchrun (gloo on CPU, NCCL on GPU).

    Example: holo train --db out/db --out runs/walk --iterations 500 --envs 32

    Example: holo train --resume runs/walk --iterations 1000

    Example: holo train --db out/db --out runs/walk --iterations 100000 --minutes 30

    Example: torchrun --nproc_per_node 2 -m holo_cli.app train --db out/db --out runs/walk2
    """
    from holotrain.train import TrainConfig, Trainer, load_config, open_source, resume_config

    try:
        overrides = {k: v for k, v in (("iterations", iterations), ("seed", seed)) if v is not None}
        if resume is not None:
            if config is not None or preset is not None or envs is not None or seed is not None:
                raise HoloError(None, "--resume takes the run's own config; only --iterations and --db may change")
            if out is not None and out.resolve() != resume.resolve():
                raise HoloError(out, "--out must be the resumed run directory (or left out)")
            out = resume
            if db is not None:
                overrides["db"] = str(db.resolve())
            cfg = dataclass_from_dict(TrainConfig, overrides, base=resume_config(resume))
        else:
            if db is None or out is None:
                raise HoloError(None, "--db and --out are required (or --resume RUN_DIR)")
            if (out / "checkpoints").is_dir():
                raise HoloError(out, "already holds a run; use --resume to continue it or pick a new --out")
            if preset is not None:
                overrides["preset"] = preset
            # Absolute, so that the run can be resumed from any working folder.
            cfg = load_config(config, **overrides, db=str(db.resolve()))
            if envs is not None:
                cfg = dataclass_from_dict(TrainConfig, {"env": {"num_envs": envs}}, base=cfg)
        if out.exists() and not out.is_dir():
            raise HoloError(out, "is a file, not a run directory")
        cfg.validate()  # before the database is opened or anything is built or written
        trainer = Trainer(cfg, open_source(cfg.db), out)
        if resume is not None:
            trainer.load(out / "checkpoints" / "last.pt")
        summary = _run(trainer, cfg.iterations, quiet or json_out, None if minutes is None else 60.0 * minutes)
    except HoloError as e:
        fail(e)
    if json_out and trainer.rank == 0:
        print_json(summary)


def _line(m: dict) -> str:
    return (f"reward/step {m['reward_per_step']:+.3f}  tracking {m['tracking_reward']:.3f}  "
            f"ep len {m['episode_length']:.1f}  {m['steps_per_s']:.0f} steps/s")


def _run(trainer, iterations: int, quiet: bool, max_seconds: float | None) -> dict:
    """Train with progress output; returns the run's last metrics, checkpoint and learning curve."""
    tty = sys.stderr.isatty() and not quiet and trainer.rank == 0
    with progress(not tty, info=True) as bar:
        task = bar.add_task("train", total=iterations, completed=trainer.iteration, info="")

        def report(m: dict) -> None:
            bar.update(task, completed=m["iteration"], info=_line(m))
            if not tty and not quiet and (m["iteration"] % LOG_EVERY == 0 or m["iteration"] == iterations):
                console.print(f"iteration {m['iteration']}/{iterations}  {_line(m)}", highlight=False,
                              soft_wrap=True)

        metrics = trainer.run(iterations, report, max_seconds)
    checkpoint = trainer.run_dir / "checkpoints" / "last.pt"
    curve = None
    if trainer.rank == 0:
        from holotrain.train import plot_learning_curve

        curve = plot_learning_curve(trainer.run_dir)
        if not quiet:
            console.print(f"checkpoint: {checkpoint}; curves: {curve}", highlight=False)
    return {"run": str(trainer.run_dir), "iteration": trainer.iteration, "checkpoint": str(checkpoint),
            "learning_curve": None if curve is None else str(curve),
            "metrics": json_safe(metrics)}


def register(app: typer.Typer) -> None:
    app.command("train")(train)
