"""The periodic deployment-mode evaluation of `holo train`: holo eval's numbers, logged, plotted, harmless."""

from __future__ import annotations

import dataclasses
import json

import matplotlib.image as mpimg
import pytest

from holotrain import train
from holotrain.evaluation import report
from holotrain.evaluation.periodic import EVAL_METRICS, spread_windows
from holotrain.evaluation.runner import EvalSettings, evaluate
from tests.conftest import requires_shared
from tests.helpers import WALK_CSV, assert_same, tiny_config

pytestmark = requires_shared


@pytest.fixture(scope="module")
def db(tmp_path_factory):
    from holodata.formats.holonpz import write_holomotion_npz
    from holodata.ingest.convert import convert_file
    from holodata.pack.writer import pack

    root = tmp_path_factory.mktemp("walkdb")
    npz = write_holomotion_npz(root / "walk1_subject1.npz", convert_file(WALK_CSV))
    pack([npz], root / "db", validate=False)
    return root / "db"


def test_periodic_eval_reports_holo_evals_numbers_and_leaves_training_bit_exact(tmp_path, db):
    cfg = tiny_config(tmp_path, db=str(db), eval_every=1, eval_windows=2, eval_window_s=2.0)
    evaluated = train.Trainer(cfg, train.open_source(db), tmp_path / "evaluated")
    evaluated.run(2)
    plain = train.Trainer(dataclasses.replace(cfg, eval_every=0), train.open_source(db), tmp_path / "plain")
    plain.run(2)

    # Training is the same bit for bit: weights, optimiser, every RNG stream, the next observation.
    assert_same(evaluated.policy.state_dict(), plain.policy.state_dict())
    assert_same(evaluated.optimizer.state_dict()["state"], plain.optimizer.state_dict()["state"])
    assert evaluated.generator.get_state().equal(plain.generator.get_state())
    assert evaluated.env.rng.bit_generator.state == plain.env.rng.bit_generator.state
    assert (evaluated.obs.critic_obs == plain.obs.critic_obs).all()

    rows = [json.loads(line) for line in (tmp_path / "evaluated" / train.METRICS_FILE).read_text().splitlines()]
    assert [r["eval_windows"] for r in rows] == [2, 2] and all(r["eval_s"] > 0 for r in rows)
    assert not any(k.startswith("eval_") for line in (tmp_path / "plain" / train.METRICS_FILE).read_text()
                   .splitlines() for k in json.loads(line))
    # The iteration-2 numbers are holo eval's macro row for the same windows of that iteration's checkpoint.
    windows = spread_windows(db, 2, 2.0)
    assert [w.name for w in windows] == ["walk1_subject1@0.0", "walk1_subject1@130.0"]
    ckpt = tmp_path / "evaluated" / "checkpoints" / "model_000002.pt"
    macro = next(d for d in evaluate(windows, EvalSettings(str(ckpt), out=None)).datasets
                 if d["dataset"] == report.MACRO)
    assert {k: rows[-1][f"eval_{k}"] for k in EVAL_METRICS} == {k: macro[k] for k in EVAL_METRICS}

    # TensorBoard holds the same numbers (as float32), and the learning curve gets a row of eval panels.
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(tmp_path / "evaluated" / "tb")).Reload()
    for k in ("eval_success_rate_pct", "eval_mpkpe_mm", "eval_mpjpe_rad"):
        logged = [(e.step, e.value) for e in events.Scalars(f"eval/{k}")]
        assert logged == [(r["iteration"], pytest.approx(r[k], rel=1e-6)) for r in rows], k
    heights = [mpimg.imread(train.plot_learning_curve(tmp_path / run)).shape[0] for run in ("plain", "evaluated")]
    assert heights[1] == 2 * heights[0]
