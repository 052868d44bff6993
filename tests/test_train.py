"""The training run: config files, resume, the NaN guard and a two-iteration `holo train` on the real walking clip."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from holodata.core.errors import HoloError
from holotrain import train
from holotrain.config import PolicyConfig
from holotrain.env import EnvConfig
from holotrain.policy import load_policy
from tests.conftest import SHARED_DATA, requires_shared
from tests.helpers import TINY_TOML, WALK_CSV, assert_same, tiny_config


@pytest.fixture(scope="module")
def walk_source():
    from holodata.ingest.convert import convert_file
    from holotrain.env import MotionListSource

    return MotionListSource([convert_file(WALK_CSV)])


def test_config_toml_round_trip_and_partial_files(tmp_path):
    paper = train.TrainConfig.preset_named("paper")
    (tmp_path / "paper.toml").write_text(train.to_toml(paper.to_dict()))
    assert train.load_config(tmp_path / "paper.toml") == paper
    assert paper.policy == PolicyConfig.paper() and paper.ppo.minibatches == 24
    cfg = tiny_config(tmp_path, iterations=7)
    assert cfg.iterations == 7 and cfg.ppo.rollout_steps == 4 and cfg.policy.critic_hidden == (32, 32)
    assert cfg.ppo.gamma == 0.99 and cfg.env.num_envs == 2
    # The paper preset keeps the report's environment and schedule; compact changes what README lists.
    assert paper.env == EnvConfig(num_envs=48, collision="full") and paper.ppo == train.ppo.PPOConfig()
    assert paper.env.action_offset == "default" and not paper.env.sampling.adaptive
    assert cfg.env.rewards == dataclasses.replace(EnvConfig().rewards, alive=1.0, action_rate=-0.05,
                                                   joint_limit=-1.0, anchor_pos=1.0)
    assert paper.env.rewards.anchor_pos == 0.0 and not paper.env.curriculum.enabled
    assert cfg.env.curriculum.enabled and cfg.env.curriculum.start == 0.0
    assert cfg.env.randomization == dataclasses.replace(EnvConfig().randomization, terrain_height=(0.0, 0.0))
    assert cfg.env.action_offset == "feedforward" and cfg.env.obs.anchor_in_actor and cfg.env.sampling.adaptive
    assert cfg.ppo.kl_every == "epoch" and train.TrainConfig().policy.n_experts == 0 and paper.policy.n_experts == 1024
    # The policy's input widths follow the environment's layout, with or without the actor's anchor term.
    assert cfg.policy.obs_dim == paper.policy.obs_dim + 9 and cfg.policy.ref_slice[0] == 93 + 9


def test_config_refuses_unknown_keys_and_presets(tmp_path):
    (tmp_path / "typo.toml").write_text("[ppo]\nepoch = 5\n")
    with pytest.raises(HoloError, match="unknown config key 'ppo.epoch'"):
        train.load_config(tmp_path / "typo.toml")
    with pytest.raises(HoloError, match="unknown preset 'huge'"):
        train.load_config(None, preset="huge")
    with pytest.raises(HoloError, match="config file not found"):
        train.load_config(tmp_path / "missing.toml")


@requires_shared
def test_resume_continues_exactly_like_an_uninterrupted_run(tmp_path, walk_source):
    # Rough terrain, pushes, delays and noise stay on (the tiny config keeps the training randomisation);
    # a 6-step episode cap makes episodes end and auto-reset across the checkpoint.
    cfg = tiny_config(tmp_path)
    cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, episode_steps=6))
    straight = train.Trainer(cfg, walk_source, tmp_path / "straight")
    straight.run(4)

    first = train.Trainer(cfg, walk_source, tmp_path / "run")
    first.run(2)
    ckpt = tmp_path / "run" / train.LAST_CHECKPOINT
    assert (tmp_path / "run" / "checkpoints" / "model_000002.pt").is_file()
    resumed = train.Trainer(cfg, walk_source, tmp_path / "resumed")
    resumed.load(ckpt)
    assert resumed.iteration == 2 and list(resumed.episodes["length"]) == list(first.episodes["length"])
    for k, v in first.env.sim.state().__dict__.items():
        np.testing.assert_array_equal(getattr(resumed.env.sim.state(), k), v, err_msg=k)
    resumed.run(4)

    assert resumed.iteration == straight.iteration == 4
    assert_same(resumed.policy.state_dict(), straight.policy.state_dict())
    assert_same(resumed.optimizer.state_dict()["state"], straight.optimizer.state_dict()["state"])
    assert resumed.lr_scale == straight.lr_scale
    assert resumed.generator.get_state().equal(straight.generator.get_state())
    assert resumed.env.rng.bit_generator.state == straight.env.rng.bit_generator.state
    assert list(resumed.episodes["return"]) == list(straight.episodes["return"])
    np.testing.assert_array_equal(resumed.obs.critic_obs, straight.obs.critic_obs)
    # The continuation changed the weights, and the checkpoint is also a policy checkpoint.
    assert not torch.equal(resumed.policy.critic[0].weight, first.policy.critic[0].weight)
    assert load_policy(ckpt).cfg == cfg.policy

    # Other motions than those the run was saved with cannot give back its windows.
    from holodata.ingest.convert import convert_file
    from holotrain.env import MotionListSource

    dance = MotionListSource([convert_file(SHARED_DATA / "g1_csv" / "dance1_subject2.csv")])
    with pytest.raises(HoloError, match="reference motions differ"):
        train.Trainer(cfg, dance, tmp_path / "other").load(ckpt)


@requires_shared
def test_nan_loss_stops_and_keeps_the_last_good_checkpoint(tmp_path, walk_source):
    trainer = train.Trainer(tiny_config(tmp_path), walk_source, tmp_path / "run")
    trainer.run(5, max_seconds=0.0)  # a spent time budget trains nothing
    assert trainer.iteration == 0
    trainer.run(1)
    with torch.no_grad():
        trainer.policy.critic[-1].weight.fill_(float("nan"))
    with pytest.raises(train.TrainingDiverged, match="non-finite loss at iteration 2.*last good checkpoint"):
        trainer.run(3)
    ckpt = torch.load(tmp_path / "run" / train.LAST_CHECKPOINT, weights_only=True)
    assert ckpt["iteration"] == 1
    assert all(torch.isfinite(v).all() for v in ckpt["model"].values() if v.is_floating_point())
    lines = (tmp_path / "run" / train.METRICS_FILE).read_text().splitlines()
    assert len(lines) == 1


@requires_shared
def test_holo_train_two_iterations_then_resume(tmp_path, monkeypatch):
    from cli.app import app
    from holodata.formats.holonpz import write_holomotion_npz
    from holodata.ingest.convert import convert_file
    from holodata.pack.writer import pack

    npz = write_holomotion_npz(tmp_path / "walk1_subject1.npz", convert_file(WALK_CSV))
    pack([npz], tmp_path / "db")
    (tmp_path / "tiny.toml").write_text(TINY_TOML)
    run = tmp_path / "run"
    runner = CliRunner()
    # Settings that cannot work are refused before anything is built or written: 1 environment, 2 minibatches.
    run.mkdir()
    (run / "notes.txt").write_text("mine")
    result = runner.invoke(app, ["train", "--db", str(tmp_path / "db"), "--out", str(run), "--config",
                                 str(tmp_path / "tiny.toml"), "--envs", "1"])
    assert result.exit_code == 1 and result.output.count("\n") == 1, result.output
    assert "env.num_envs = 1 (--envs) cannot fill ppo.minibatches = 2" in result.output
    assert [p.name for p in run.iterdir()] == ["notes.txt"]

    monkeypatch.chdir(tmp_path)  # a relative --db, and later a resume from another folder
    result = runner.invoke(app, ["train", "--db", "db", "--out", str(run), "--config",
                                 str(tmp_path / "tiny.toml"), "--iterations", "2", "--envs", "2"])
    assert result.exit_code == 0, result.output
    metrics = [json.loads(line) for line in (run / train.METRICS_FILE).read_text().splitlines()]
    assert [m["iteration"] for m in metrics] == [1, 2]
    assert all(math.isfinite(m["loss_total"]) and m["steps_per_s"] > 0 for m in metrics)
    assert metrics[-1]["total_steps"] == 2 * 2 * 4
    assert list((run / "tb").glob("events.out.tfevents.*")) and (run / "learning_curve.png").stat().st_size > 0
    saved = train.resume_config(run)
    assert saved.db == str((tmp_path / "db").resolve()) and saved.ppo.rollout_steps == 4 and saved.iterations == 2

    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")
    result = runner.invoke(app, ["train", "--resume", str(run), "--iterations", "3", "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert summary["iteration"] == summary["metrics"]["iteration"] == 3 and summary["run"] == str(run)
    assert summary["checkpoint"] == str(run / train.LAST_CHECKPOINT)
    assert torch.load(run / train.LAST_CHECKPOINT, weights_only=True)["iteration"] == 3
    assert len((run / train.METRICS_FILE).read_text().splitlines()) == 3

    result = runner.invoke(app, ["train", "--db", str(tmp_path / "db"), "--out", str(run)])
    assert result.exit_code == 1 and "use --resume" in result.output


def test_holo_train_help_and_bad_input(tmp_path):
    from cli.app import app

    runner = CliRunner()
    result = runner.invoke(app, ["train", "--help"])
    assert result.exit_code == 0 and "Example: holo train --db" in result.output
    result = runner.invoke(app, ["train", "--out", str(tmp_path / "run")])
    assert result.exit_code == 1 and "--db and --out are required" in result.output
    result = runner.invoke(app, ["train", "--db", str(tmp_path / "nodb"), "--out", str(tmp_path / "run")])
    assert result.exit_code == 1 and "database folder not found" in result.output
    result = runner.invoke(app, ["train", "--resume", str(tmp_path)])
    assert result.exit_code == 1 and "not a run directory" in result.output
    # The compact preset's 4 minibatches need 4 environments: refused before the database is even opened.
    result = runner.invoke(app, ["train", "--db", str(tmp_path / "nodb"), "--out", str(tmp_path / "run"),
                                 "--envs", "2"])
    assert result.exit_code == 1 and "cannot fill ppo.minibatches = 4" in result.output
    assert not (tmp_path / "run").exists()
    for bad, problem in (("iterations", "iterations must be at least 1"), ("save_every", "save_every must")):
        with pytest.raises(HoloError, match=problem):
            train.TrainConfig.from_dict({bad: 0}).validate()
