"""`holo eval` on real clips: the kinematic and pd-replay baselines, ONNX vs PyTorch, workers, suites, outputs."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest
import torch
from typer.testing import CliRunner

from cli.app import app
from holodata.catalog.clips import clip_row, write_catalog
from holodata.core.errors import HoloError
from holodata.core.npzio import load_npz
from holodata.core.robot import g1
from holodata.formats.holonpz import motion_from_arrays, read_holomotion_npz, write_holomotion_npz
from holodata.ingest.convert import convert_file
from holodata.pack.writer import pack
from holotrain.config import PolicyConfig
from holotrain.evaluation import report
from holotrain.evaluation.clips import EvalClip, find_clips, suite_clips
from holotrain.evaluation.runner import EvalSettings, evaluate, evaluate_clip, render_videos, write_outputs
from holotrain.policy import Policy, save_policy
from tests.conftest import SHARED_DATA, requires_shared
from tests.helpers import policy_files

pytestmark = requires_shared
runner = CliRunner()
WALK = SHARED_DATA / "g1_csv" / "walk1_subject1.csv"
METRIC_KEYS = ("mpkpe_mm", "mpjpe_rad", "root_vel_err_mm_per_frame", "mpkpe_local_mm", "mpkpe_pa_mm")


def short(motion, start, frames):
    s = slice(start, start + frames)
    return motion.replace(root_pos_w=motion.root_pos_w[s], root_quat_w=motion.root_quat_w[s],
                          dof_pos=motion.dof_pos[s], bodies=None)


@pytest.fixture(scope="module")
def clips(tmp_path_factory):
    """The whole walking clip, and two 1 s pieces of it tagged as two datasets."""
    root = tmp_path_factory.mktemp("clips")
    walk = convert_file(WALK)
    write_holomotion_npz(root / "walk" / "walk1_subject1.npz", walk)
    for i, name in enumerate(("omomo", "twist2")):
        piece = short(walk, 500 * (i + 1), 50).replace(metadata={"source_dataset": name})
        write_holomotion_npz(root / "short" / f"{name}_piece.npz", piece)
    return root


def test_kinematic_baseline_has_zero_error_and_full_success_through_the_cli(clips, tmp_path):
    out = tmp_path / "eval"
    res = runner.invoke(app, ["eval", "--policy", "kinematic", "--motions", str(clips / "walk"), "--out",
                              str(out), "--json"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    assert summary["clips"] == 1 and summary["macro"]["success_rate_pct"] == 100.0
    row = pq.read_table(out / "clips.parquet").to_pylist()[0]
    assert row["clip"] == "walk1_subject1" and row["dataset"] == "walk"
    assert row["frames"] == row["clip_frames"] == read_holomotion_npz(clips / "walk" / "walk1_subject1.npz") \
        .num_frames
    assert row["success"] and row["failure_frame"] is None and row["video"] is None
    for key in METRIC_KEYS:
        assert row[key] == pytest.approx(0.0, abs=1e-6), key
    assert pacsv.read_csv(out / "clips.csv").column_names[:9] == [
        "clip", "dataset", "clip_frames", "frames", "mpkpe_mm", "mpjpe_rad", "root_vel_err_mm_per_frame",
        "success", "failure_frame"]
    assert [d["dataset"] for d in pq.read_table(out / "datasets.parquet").to_pylist()] == ["walk", "macro"]
    assert {p.name for p in (out / "plots").glob("*.png")} == {f"{k}.png" for k, _ in report.METRICS}
    dump = load_npz(out / row["rollout"])
    np.testing.assert_array_equal(dump["robot_global_translation"], dump["ref_global_translation"])


def test_pd_replay_on_the_walking_clip_falls_with_finite_metrics_dump_and_video(clips, tmp_path):
    clip = find_clips(clips / "walk")[0]
    settings = EvalSettings("pd-replay", out=tmp_path, video_seconds=0.2)
    result = evaluate([clip], settings)
    row = result.rows[0]
    assert row["video"] is None and [v.path for _, v in result.videos] == ["videos/walk/walk1_subject1.mp4"]
    write_outputs(result, settings, tmp_path)
    assert render_videos(result, settings, tmp_path) is None  # a backend works here (conftest: MUJOCO_GL=egl)
    assert pq.read_table(tmp_path / "clips.parquet").column("video").to_pylist() == [row["video"]]
    # The peers' PD gains cannot hold a walking G1 up without a policy: it falls within seconds.
    assert not row["success"] and 0 < row["failure_frame"] < 500
    assert row["frames"] == row["failure_frame"] + 1 < row["clip_frames"]
    for key in METRIC_KEYS:
        assert np.isfinite(row[key]) and row[key] > 0, key
    assert (tmp_path / row["video"]).stat().st_size > 0
    z = load_npz(tmp_path / row["rollout"])
    spec = g1()
    robot = motion_from_arrays(tmp_path / row["rollout"], z, spec, prefix="robot")
    ref = read_holomotion_npz(tmp_path / row["rollout"])
    assert robot.num_frames == ref.num_frames == row["frames"]
    # Frame 0 is the reference's start state; at the failure frame the pelvis is > 0.25 m off in height.
    np.testing.assert_allclose(robot.root_pos_w[0], ref.root_pos_w[0], atol=1e-6)
    assert abs(robot.root_pos_w[-1, 2] - ref.root_pos_w[-1, 2]) > 0.25
    meta = json.loads(str(z["metadata"]))
    assert meta["eval"]["failure_frame"] == row["failure_frame"] and meta["eval"]["policy"] == "pd-replay"


def test_onnx_and_pytorch_versions_of_one_policy_give_the_same_metrics(clips, tmp_path):
    ckpt, onnx_path = policy_files(tmp_path, seed=0)
    clip = [c for c in find_clips(clips / "short") if c.dataset == "omomo"][0]
    rows = [evaluate_clip(clip, EvalSettings(str(p), out=None)) for p in (ckpt, onnx_path)]
    assert rows[0]["frames"] == rows[1]["frames"] and rows[0]["failure_frame"] == rows[1]["failure_frame"]
    for key in METRIC_KEYS:
        assert rows[1][key] == pytest.approx(rows[0][key], rel=1e-5), key  # float32 rounding only


def test_a_policy_for_another_observation_layout_is_refused(clips, tmp_path):
    ckpt = tmp_path / "other.pt"
    save_policy(Policy(PolicyConfig.compact(obs_dim=100, ref_slice=(93, 100))), ckpt)
    clip = find_clips(clips / "short")[0]
    with pytest.raises(HoloError, match="expects 100 observations"):
        evaluate_clip(clip, EvalSettings(str(ckpt), out=None))


def test_observation_noise_is_off_by_default_and_reproducible_when_asked(clips, tmp_path):
    torch.manual_seed(1)
    ckpt = tmp_path / "policy.pt"
    save_policy(Policy(PolicyConfig.compact()).eval(), ckpt)
    clip = [c for c in find_clips(clips / "short") if c.dataset == "omomo"][0]
    clean, noisy, again = (evaluate_clip(clip, EvalSettings(str(ckpt), out=None, noise=n))
                           for n in (False, True, True))
    assert noisy["mpjpe_rad"] != clean["mpjpe_rad"]
    assert {k: noisy[k] for k in METRIC_KEYS} == {k: again[k] for k in METRIC_KEYS}


def test_worker_processes_give_the_in_process_results(clips):
    found = find_clips(clips / "short")
    settings = EvalSettings("pd-replay", out=None)
    pooled = evaluate(found, settings, workers=2)
    local = evaluate(found, settings, workers=1)
    assert not pooled.errors and [r["clip"] for r in pooled.rows] == [c.name for c in found]
    for a, b in zip(pooled.rows, local.rows, strict=True):
        assert {k: a[k] for k in METRIC_KEYS} == {k: b[k] for k in METRIC_KEYS}


def test_npz_clips_are_named_by_path_and_take_their_dataset_from_metadata_catalog_or_folder(clips, tmp_path):
    found = {c.name: c.dataset for c in find_clips(clips)}
    assert found == {"short/omomo_piece": "omomo", "short/twist2_piece": "twist2", "walk/walk1_subject1": "walk"}
    run = tmp_path / "run"
    (run / "robot").mkdir(parents=True)
    shutil.copy(clips / "walk" / "walk1_subject1.npz", run / "robot")
    row = clip_row(clip_id="walk1_subject1", source_dataset="lafan1", licence="l", source_file=WALK,
                   importer="convert")
    write_catalog(rows=[row], path=run / "catalog.parquet")
    assert [(c.name, c.dataset) for c in find_clips(run / "robot")] == [("walk1_subject1", "lafan1")]


def test_a_motion_database_gives_each_clip_its_source_dataset(clips, tmp_path):
    db = tmp_path / "db"
    pack(sorted((clips / "short").glob("*.npz")), db, validate=False)
    found = find_clips(db)
    assert sorted((c.name, c.dataset) for c in found) == [("omomo_piece", "omomo"), ("twist2_piece", "twist2")]
    result = evaluate(found, EvalSettings("kinematic", out=None))
    assert [d["dataset"] for d in result.datasets] == ["omomo", "twist2", "macro"]
    assert all(r["mpkpe_mm"] == pytest.approx(0.0, abs=1e-3) and r["frames"] == 50 for r in result.rows)


def test_a_bad_clip_is_recorded_not_fatal(clips, tmp_path):
    bad = tmp_path / "broken.npz"
    bad.write_bytes(b"not a zip")
    found = [EvalClip("broken", "x", bad), *find_clips(clips / "short")]
    result = evaluate(found, EvalSettings("kinematic", out=None))
    assert len(result.rows) == 2 and result.errors[0][0] == "x/broken"


def test_suite_resolves_local_copies_and_reports_a_missing_dataset(clips, tmp_path, monkeypatch):
    cat = tmp_path / "catalogs"
    cat.mkdir()
    fields = 'component = "evaluation"\nrole = "r"\ncapture_device = "d"\nlicence = "l"\nurl = ""\n' \
             'access = "a"\nexpected_hours = 1.0\nformat = "f"\n'
    (cat / "evaluation.toml").write_text(
        'suite = "evaluation"\n'
        f'[[source]]\nid = "omomo"\nname = "OMOMO"\n{fields}'
        f'[[source]]\nid = "twist2"\nname = "Twist2"\n{fields}'
        f'[[source]]\nid = "tiktokdance"\nname = "TikTokDance"\n{fields}')
    # Clips found in --motions by their source_dataset metadata; TikTokDance has none.
    sel = suite_clips("evaluation", clips / "short", cat)
    assert sorted(c.dataset for c in sel.clips) == ["OMOMO", "Twist2"]
    assert [m[0] for m in sel.missing] == ["TikTokDance"]
    # Local copies: only OMOMO's is set; the others are missing, and the run goes on.
    monkeypatch.setenv("HOLO_SOURCE_OMOMO", str(clips / "short"))
    out = tmp_path / "eval"
    res = runner.invoke(app, ["eval", "--policy", "kinematic", "--suite", "evaluation", "--catalogs", str(cat),
                              "--out", str(out), "--render", "none", "--no-dump", "--json"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    assert [d["dataset"] for d in summary["datasets"]] == ["OMOMO"] and summary["clips"] == 2
    assert sorted(m["dataset"] for m in summary["missing_datasets"]) == ["TikTokDance", "Twist2"]


def test_a_one_frame_clip_is_refused_not_a_success_and_summary_json_stays_strict(clips, tmp_path):
    one = tmp_path / "one"
    walk = read_holomotion_npz(clips / "walk" / "walk1_subject1.npz")
    write_holomotion_npz(one / "still.npz", short(walk, 0, 1))
    write_holomotion_npz(one / "piece.npz", short(walk, 0, 2))
    res = runner.invoke(app, ["eval", "--policy", "pd-replay", "--motions", str(one), "--out", str(tmp_path / "o"),
                              "--json"])
    assert res.exit_code == 1, res.output  # a clip that cannot be evaluated is bad input
    summary = json.loads((tmp_path / "o" / "summary.json").read_text(), parse_constant=pytest.fail)
    [failed] = summary["failed_clips"]
    assert failed["clip"].endswith("/still") and "has 1 frame at 50 fps" in failed["error"]
    assert summary["clips"] == 1 and summary["macro"]["root_vel_err_mm_per_frame"] is not None


def test_dataset_means_pool_frames_and_the_macro_average_weighs_datasets_not_clips():
    def row(dataset, mpkpe, success, frames=10, vel=1.0):
        return {"dataset": dataset, "frames": frames, "mpkpe_mm": mpkpe, "mpjpe_rad": 0.1,
                "root_vel_err_mm_per_frame": vel, "success": success, "mpkpe_local_mm": 1.0,
                "mpkpe_pa_mm": float("nan")}

    rows = [row("a", 100.0, True), row("b", 10.0, True), row("b", 20.0, False),
            row("b", 30.0, False, frames=20, vel=3.0), row("b", 0.0, False, frames=1, vel=float("nan"))]
    a, b, macro = report.dataset_rows(rows)
    assert (a["clips"], b["clips"], macro["clips"]) == (1, 4, 5) and b["frames"] == 41
    assert b["mpkpe_mm"] == pytest.approx((10 * 10 + 20 * 10 + 30 * 20 + 0 * 1) / 41)
    assert b["root_vel_err_mm_per_frame"] == pytest.approx((9 + 9 + 3 * 19) / 37)  # per pair of frames
    assert b["success_rate_pct"] == pytest.approx(25.0)
    assert macro["mpkpe_mm"] == pytest.approx((100.0 + b["mpkpe_mm"]) / 2)  # not the pooled or clip mean
    assert macro["success_rate_pct"] == pytest.approx((100.0 + 25.0) / 2)
    assert np.isnan(macro["mpkpe_pa_mm"])


def test_bad_policy_and_missing_motions_are_one_line_errors(clips, tmp_path):
    res = runner.invoke(app, ["eval", "--policy", str(tmp_path / "nope.pt"), "--motions", str(clips / "walk"),
                              "--out", str(tmp_path / "o")])
    assert res.exit_code == 1 and "nope.pt" in res.output and "Traceback" not in res.output
    res = runner.invoke(app, ["eval", "--policy", "kinematic", "--motions", str(tmp_path / "none"),
                              "--out", str(tmp_path / "o")])
    assert res.exit_code == 1 and "not found" in res.output


def test_an_unreadable_clip_in_the_folder_is_reported_and_the_rest_evaluated(tmp_path):
    from tests.helpers import spinning_motion

    folder = tmp_path / "clips"
    write_holomotion_npz(folder / "good.npz", spinning_motion(T=30))
    (folder / "broken.npz").write_bytes(b"not a zip")
    res = runner.invoke(app, ["eval", "--policy", "kinematic", "--motions", str(folder), "--out",
                              str(tmp_path / "out"), "--render", "none", "--json"])
    assert res.exit_code == 1 and "Traceback" not in res.output
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert len(summary["failed_clips"]) == 1 and summary["failed_clips"][0]["clip"].endswith("broken")
    assert "not a readable NPZ" in summary["failed_clips"][0]["error"]
    rows = pq.read_table(tmp_path / "out" / "clips.parquet").to_pylist()
    assert len(rows) == 1 and rows[0]["clip"] == "good" and rows[0]["mpkpe_mm"] == 0.0


def test_the_same_evaluation_writes_the_same_bytes(tmp_path):
    from tests.helpers import spinning_motion

    write_holomotion_npz(tmp_path / "clips" / "spin.npz", spinning_motion(T=30))
    outs = [tmp_path / name for name in ("a", "b")]
    for out in outs:
        res = runner.invoke(app, ["eval", "--policy", "kinematic", "--motions", str(tmp_path / "clips"), "--out",
                                  str(out), "--render", "none", "--json"])
        assert res.exit_code == 0, res.output
        assert json.loads(res.stdout.strip().splitlines()[-1])["seconds"] > 0  # timings are reported, not written
    for name in ("clips.parquet", "clips.csv", "datasets.parquet", "datasets.csv", "summary.json",
                 "rollouts/clips/spin.npz"):
        assert (outs[0] / name).read_bytes() == (outs[1] / name).read_bytes(), name


def test_clip_names_in_any_script_keep_their_own_dumps(tmp_path):
    from tests.helpers import spinning_motion

    names = {"走路 walk": 30, "跑步 walk": 40, "a b": 20, "a_b": 25}
    for name, frames in names.items():
        write_holomotion_npz(tmp_path / "clips" / f"{name}.npz", spinning_motion(T=frames))
    res = runner.invoke(app, ["eval", "--policy", "kinematic", "--motions", str(tmp_path / "clips"), "--out",
                              str(tmp_path / "out"), "--render", "none"])
    assert res.exit_code == 0, res.output
    rows = pq.read_table(tmp_path / "out" / "clips.parquet").to_pylist()
    dumps = {r["clip"]: r["rollout"] for r in rows}
    assert len(set(dumps.values())) == 4 and dumps["走路 walk"] == "rollouts/clips/走路_walk.npz"
    for clip, dump in dumps.items():
        assert np.load(tmp_path / "out" / dump)["ref_dof_pos"].shape[0] == names[clip]
