"""`holo eval --window`: clips cut into consecutive windows, each evaluated from its own first frame as a row."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from typer.testing import CliRunner

from cli.app import app
from holodata.core.npzio import load_npz
from holodata.core.robot import g1
from holodata.formats.holonpz import write_holomotion_npz
from holodata.ingest.convert import convert_file
from holodata.pack.writer import pack
from holotrain.config import PolicyConfig
from holotrain.evaluation.clips import find_clips, window_clips
from holotrain.evaluation.runner import EvalSettings, evaluate, evaluate_clip
from holotrain.policy import Policy, save_policy
from tests.conftest import SHARED_DATA, requires_shared
from tests.helpers import policy_files

pytestmark = requires_shared
runner = CliRunner()
WALK = SHARED_DATA / "g1_csv" / "walk1_subject1.csv"
METRIC_KEYS = ("frames", "failure_frame", "success", "mpkpe_mm", "mpjpe_rad", "root_vel_err_mm_per_frame",
               "mpkpe_local_mm", "mpkpe_pa_mm")


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    """The walking clip (13,066 frames at 50 fps) as an NPZ, packed as it is and packed with body states."""
    root = tmp_path_factory.mktemp("walk")
    npz = write_holomotion_npz(root / "npz" / "walk1_subject1.npz", convert_file(WALK))
    pack([npz], root / "db", validate=False)
    pack([npz], root / "db_bodies", validate=False, with_bodies=True)
    return root


def sliced_npz(src, dst, start: int, frames: int):
    """The NPZ's stored arrays, frames start..start+frames−1, written as a clip of their own (numpy only)."""
    z = load_npz(src)
    meta = json.loads(str(z["metadata"]))
    meta.update(num_frames=frames, clip_length=frames, valid_prefix_len=frames, wallclock_len=frames / 50.0)
    arrays = {k: v[start:start + frames] for k, v in z.items() if k != "metadata"}
    dst.parent.mkdir(parents=True, exist_ok=True)
    np.savez(dst, metadata=np.array(json.dumps(meta)), **arrays)
    return dst


def test_a_packed_clip_gives_one_row_per_window_named_by_its_start(walk, tmp_path):
    out = tmp_path / "eval"
    res = runner.invoke(app, ["eval", "--policy", "kinematic", "--motions", str(walk / "db"), "--window", "10",
                              "--out", str(out), "--no-dump", "--json"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    rows = pq.read_table(out / "clips.parquet").to_pylist()
    # 13,066 frames: 26 windows of 500 frames and a last one of 66 (1.32 s, kept).
    assert [r["clip"] for r in rows] == [f"walk1_subject1@{10 * k}.0" for k in range(27)]
    assert [r["clip_frames"] for r in rows] == [500] * 26 + [66]
    assert all(r["success"] and r["frames"] == r["clip_frames"] for r in rows)
    assert summary["clips"] == 27 and summary["macro"]["clips"] == 27
    assert summary["macro"]["frames"] == 13066 and summary["macro"]["success_rate_pct"] == 100.0


def test_the_last_window_is_kept_from_one_second_and_a_short_clip_is_its_own_window(walk, tmp_path):
    spec = g1()
    clip = find_clips(walk / "db")[0]
    # 653-frame windows leave 6 frames (0.12 s): dropped; 10.5 s leaves 466 frames: kept.
    assert [(c.start, c.frames) for c in window_clips([clip], 13.06, spec)] == [(653 * k, 653) for k in range(20)]
    kept = window_clips([clip], 10.5, spec)
    assert len(kept) == 25 and (kept[-1].start, kept[-1].frames, kept[-1].name) == (12600, 466, clip.name + "@252.0")
    piece = sliced_npz(walk / "npz" / "walk1_subject1.npz", tmp_path / "piece.npz", 100, 30)
    only = window_clips(find_clips(piece), 10, spec)
    assert [(c.name, c.start, c.frames) for c in only] == [("piece@0.0", 0, 30)]


@pytest.mark.parametrize("policy", ["pd-replay", "checkpoint"])
def test_a_window_scores_exactly_like_its_frames_sliced_out_as_their_own_clip(walk, tmp_path, policy):
    if policy == "checkpoint":
        torch.manual_seed(3)
        policy = str(tmp_path / "policy.pt")
        save_policy(Policy(PolicyConfig.compact()).eval(), policy)
    settings = EvalSettings(policy, out=None)
    start, frames = 3 * 500, 500
    own = sliced_npz(walk / "npz" / "walk1_subject1.npz", tmp_path / "own" / "part.npz", start, frames)
    expected = evaluate_clip(find_clips(own)[0], settings)
    assert expected["clip_frames"] == frames
    # Window 3 of the database that stores body states, and of the NPZ: its start state is the whole clip's.
    for motions in (walk / "db_bodies", walk / "npz"):
        windows = window_clips(find_clips(motions), 10, g1())
        assert (windows[3].start, windows[3].frames) == (start, frames)
        row = evaluate_clip(windows[3], settings)
        assert row["clip"] == "walk1_subject1@30.0" and row["clip_frames"] == frames
        # Equal up to float32 storage of the database's body states (differences below 1e-7 relative).
        assert {k: row[k] for k in METRIC_KEYS} == pytest.approx({k: expected[k] for k in METRIC_KEYS},
                                                                 rel=1e-6), motions.name


def test_onnx_windows_match_the_checkpoint_windows(walk, tmp_path):
    ckpt, onnx_path = policy_files(tmp_path, seed=4)
    windows = window_clips(find_clips(walk / "db"), 10, g1())[5:8]
    by_torch = evaluate(windows, EvalSettings(str(ckpt), out=None))
    by_onnx = evaluate(windows, EvalSettings(str(onnx_path), out=None))
    assert not by_torch.errors and not by_onnx.errors
    assert [r["clip"] for r in by_onnx.rows] == ["walk1_subject1@50.0", "walk1_subject1@60.0", "walk1_subject1@70.0"]
    for a, b in zip(by_torch.rows, by_onnx.rows, strict=True):
        assert a["frames"] == b["frames"]
        assert b["mpkpe_mm"] == pytest.approx(a["mpkpe_mm"], rel=1e-5)  # float32 rounding only
