"""The resumable pipeline: `holo demo` end to end, caching, and recovery from kill -9."""

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import astuple
from pathlib import Path

import h5py
import numpy as np
import pyarrow.parquet as pq
from typer.testing import CliRunner

from cli.app import app
from holodata.pipeline import ClipOutcome, RunSummary
from tests.conftest import SHARED_DATA, requires_shared

runner = CliRunner()
REPO = Path(__file__).resolve().parents[1]


def demo_json(out: Path, *extra) -> dict:
    result = runner.invoke(app, ["demo", "--out", str(out), "--json", *extra])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout.strip().splitlines()[-1])


def db_state(run: Path) -> dict:
    """Every file of the database and the catalog with its bytes (neither holds a timestamp or a timing)."""
    files = {str(p.relative_to(run)): p.read_bytes() for p in sorted((run / "db").rglob("*")) if p.is_file()}
    return {"db": files, "catalog": (run / "catalog.parquet").read_bytes()}


def test_demo_runs_every_stage_and_a_rerun_changes_nothing(tmp_path):
    summary = demo_json(tmp_path / "run")
    clip = summary["clips"][0]
    assert clip["ok"] and clip["stages_run"] == ["import", "retarget", "validate", "score"]
    assert summary["packed"] == ["procedural__procedural_walk"]
    rows = pq.read_table(tmp_path / "run" / "catalog.parquet").to_pylist()
    assert rows[0]["source_dataset"] == "Procedural" and rows[0]["decision"] in ("accept", "warn")
    assert rows[0]["artifact_retarget_sha256"] and rows[0]["artifact_db_shard_sha256"]
    before = db_state(tmp_path / "run")
    again = demo_json(tmp_path / "run")
    assert again["clips"][0]["stages_run"] == []
    assert db_state(tmp_path / "run") == before


def test_a_changed_stage_parameter_reruns_only_what_depends_on_it(tmp_path):
    toml = tmp_path / "corpus.toml"
    toml.write_text(f'out = "run"\n[[sources]]\nname = "walk"\npaths = ["{tmp_path / "in"}"]\n')
    from holodata.demo import write_demo_amass

    write_demo_amass(tmp_path / "in" / "walk.npz", seconds=2.0, stand_seconds=0.5)
    first = runner.invoke(app, ["run", str(toml), "--json"])
    assert first.exit_code == 0, first.output
    toml.write_text(toml.read_text().replace('out = "run"', 'out = "run"\nstrict_validate = true'))
    second = json.loads(runner.invoke(app, ["run", str(toml), "--json"]).stdout.strip().splitlines()[-1])
    assert second["clips"][0]["stages_run"] == ["validate"]


def test_clips_in_the_database_carry_the_catalogs_source_and_licence_and_sample_by_source(tmp_path):
    from holodata.demo import write_demo_amass
    from holodata.pack.motiondb import MotionDB

    toml = tmp_path / "corpus.toml"
    lines = ['out = "run"']
    for name, dataset, licence in (("a", "AMASS", "AMASS licence (non-commercial research)"),
                                   ("m", "MotionMillion", "unverified")):
        write_demo_amass(tmp_path / name / f"{name}_walk.npz", seconds=2.0, stand_seconds=0.5)
        lines += ["[[sources]]", f'name = "{name}"', f'dataset = "{dataset}"', f'licence = "{licence}"',
                  f'paths = ["{tmp_path / name}"]']
    toml.write_text("\n".join(lines) + "\n")
    result = runner.invoke(app, ["run", str(toml), "--json"])
    assert result.exit_code == 0, result.output
    catalog = {r["clip_id"]: r for r in pq.read_table(tmp_path / "run" / "catalog.parquet").to_pylist()}
    with MotionDB(tmp_path / "run" / "db") as db:
        assert db.sources() == {"AMASS": 1, "MotionMillion": 1}
        for clip in db.clips:
            row = catalog[clip.motion_key]
            assert (clip.source, clip.licence) == (row["source_dataset"], row["licence"])
        amass = db.clip_info("a__a_walk").index
        rng = np.random.default_rng(0)
        only = db.sample_windows(64, 20, rng, bodies=False, source_weights={"AMASS": 1.0, "MotionMillion": 0.0})
        assert (only["clip_index"] == amass).all()
        mixed = db.sample_windows(400, 20, rng, bodies=False, source_weights={"AMASS": 0.2, "MotionMillion": 0.8})
        assert 0.1 < (mixed["clip_index"] == amass).mean() < 0.3
    # HoloMotion's side sees them too: its loader reads each clip's metadata from the manifest, and its packer
    # writes each shard's clips/metadata_json, here read the way its loader opens shards.
    db_dir = tmp_path / "run" / "db"
    manifest = json.loads((db_dir / "manifest.json").read_text())
    for key, clip in manifest["clips"].items():
        want = (catalog[key]["source_dataset"], catalog[key]["licence"])
        assert (clip["metadata"]["source_dataset"], clip["metadata"]["licence"]) == want
        shard = db_dir / manifest["hdf5_shards"][clip["shard"]]["file"]
        with h5py.File(shard, "r", libver="latest", swmr=True) as h:
            meta = json.loads(h["clips/metadata_json"][clip["clip_idx"]])
        assert (meta["source_dataset"], meta["licence"]) == want


def test_bad_pipeline_files_are_refused(tmp_path):
    bad = tmp_path / "p.toml"
    bad.write_text('out = "x"\n')
    result = runner.invoke(app, ["run", str(bad)])
    assert result.exit_code == 1 and "no [[sources]]" in result.output
    bad.write_text('out = "x"\nbogus = 1\n[[sources]]\nname = "a"\npaths = ["."]\n')
    assert "unknown config key 'bogus'" in runner.invoke(app, ["run", str(bad)]).output


def test_a_run_that_packs_nothing_says_so_and_names_no_database(tmp_path):
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "bad.csv").write_text("not a motion\n")
    toml = tmp_path / "corpus.toml"
    toml.write_text(f'out = "run"\n[[sources]]\nname = "bad"\npaths = ["{tmp_path / "in"}"]\n')
    result = runner.invoke(app, ["run", str(toml)])
    assert result.exit_code == 1 and "nothing packed (no database written), 1 failed" in result.output
    assert "packed into" not in result.output and not (tmp_path / "run" / "db").exists()
    summary = json.loads(runner.invoke(app, ["run", str(toml), "--json"]).stdout.strip().splitlines()[-1])
    assert summary["packed"] == [] and summary["db"] is None


def test_kill_9_at_any_point_then_rerun_gives_the_same_result(tmp_path):
    # Same folder for both runs: provenance records paths, which must not differ.
    victim = tmp_path / "run"
    demo_json(victim)
    reference = victim.rename(tmp_path / "reference")
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "cli.app", "demo", "--out", str(victim)]
    for delay in (0.5, 2.5):  # during the per-clip stages, then later in the run
        proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    demo_json(victim)
    ref, got = db_state(reference), db_state(victim)
    assert got["db"].keys() == ref["db"].keys()
    assert got["db"] == ref["db"]
    assert got["catalog"] == ref["catalog"]


def walk_corpus(tmp_path: Path, walks: int = 1, bad: bool = False):
    """A PipelineConfig over `walks` short generated walks (and one file that is no motion, if `bad`)."""
    from holodata.demo import write_demo_amass
    from holodata.pipeline import PipelineConfig, Source

    for i in range(walks):
        write_demo_amass(tmp_path / "in" / f"walk{i}.npz", seconds=1.0 + 0.2 * i, stand_seconds=0.3,
                         cadence_hz=0.8 + 0.1 * i)
    if bad:
        (tmp_path / "in" / "bad.csv").write_text("not a motion\n")
    return PipelineConfig(out=tmp_path / "run", sources=(Source("walk", (str(tmp_path / "in"),)),))


def per_clip_files(run: Path) -> list[str]:
    return sorted(str(p.relative_to(run)) for p in run.rglob("*")
                  if p.is_file() and p.relative_to(run).parts[0] not in ("db", "catalog.parquet"))


def test_one_stamp_file_per_clip_and_what_changed_is_redone_exactly(tmp_path):
    from holodata.pipeline import run_pipeline

    config = walk_corpus(tmp_path)
    first = run_pipeline(config)
    run = config.out
    assert per_clip_files(run) == ["human/walk__walk0.npz", "reports/walk__walk0.score.json",
                                   "reports/walk__walk0.validate.json", "robot/walk__walk0.npz",
                                   "stamps/walk__walk0.json"]
    stamp = json.loads((run / "stamps" / "walk__walk0.json").read_text())["stages"]
    assert {s: e["output"] for s, e in stamp.items()} == {
        "import": "human/walk__walk0.npz", "retarget": "robot/walk__walk0.npz",
        "validate": "reports/walk__walk0.validate.json", "score": "reports/walk__walk0.score.json"}
    reference = db_state(run) | {"robot": (run / "robot" / "walk__walk0.npz").read_bytes()}

    def rerun() -> list[str]:
        return run_pipeline(config).outcomes[0].stages_run

    assert first.outcomes[0].stages_run == ["import", "retarget", "validate", "score"]
    assert rerun() == []
    (run / "reports" / "walk__walk0.score.json").unlink()
    assert rerun() == ["score"]
    # An output whose bytes are not the recorded ones is made again; the same bytes again leave what reads it be.
    (run / "robot" / "walk__walk0.npz").write_bytes(b"changed")
    assert rerun() == ["retarget"]
    # A torn or foreign stamp file is no stamp: every stage again, to the same bytes.
    (run / "stamps" / "walk__walk0.json").write_text('{"stages": {"imp')
    assert rerun() == ["import", "retarget", "validate", "score"]
    assert db_state(run) | {"robot": (run / "robot" / "walk__walk0.npz").read_bytes()} == reference
    assert not list((run / "stamps").glob(".*"))  # written by rename: no temporary left


def test_progress_counts_clips_done_failed_and_fresh_as_they_finish(tmp_path):
    from holodata.pipeline import ClipCounts, run_pipeline

    config = walk_corpus(tmp_path, walks=2, bad=True)

    def counted_run() -> list[tuple[int, int, int]]:
        counts, seen = ClipCounts(), []
        run_pipeline(config, on_clip=lambda o: seen.append(astuple(counts.add(o))))
        return seen

    first = counted_run()
    assert [done for done, _, _ in first] == [1, 2, 3] and first[-1] == (3, 1, 0)
    assert counted_run()[-1] == (3, 1, 2)  # the walks had nothing to do; the bad file failed again
    (config.out / "reports" / "walk__walk1.score.json").unlink()
    assert counted_run()[-1] == (3, 1, 1)
    # The command's last line says the same.
    toml = tmp_path / "corpus.toml"
    toml.write_text(f'out = "run"\n[[sources]]\nname = "walk"\npaths = ["{tmp_path / "in"}"]\n')
    result = runner.invoke(app, ["run", str(toml)])
    assert result.exit_code == 1
    assert ", 1 failed, 2 of 3 clips fresh (nothing to do); catalog: " in result.output, result.output


@requires_shared
def test_demo_on_the_real_sample_data(tmp_path):
    summary = demo_json(tmp_path / "run", "--data", str(SHARED_DATA), "--workers", "2")
    assert all(c["ok"] for c in summary["clips"]), summary["clips"]
    assert {c["source"] for c in summary["clips"]} == {"AMASS", "CMU", "LAFAN1"}
    # Unitree's LAFAN1 clips are clean mocap retargeted by hand: they must make it into the database.
    assert {"g1_csv__walk1_subject1", "g1_csv__dance1_subject2"} <= set(summary["packed"])
    for clip, why in summary["not_packed"].items():  # every clip left out says why
        assert why.split(":")[0] in ("reject", "invalid"), (clip, why)
    rows = pq.read_table(tmp_path / "run" / "catalog.parquet").to_pylist()
    assert len(rows) == 7 and all(r["source_sha256"] for r in rows)


def test_the_summary_of_a_large_run_lists_only_the_clips_left_out(capsys):
    from cli.pipeline_cmd import TABLE_ROWS, _print_summary

    outcomes = [ClipOutcome(f"walk__{i:03d}", "Procedural", f"/in/{i:03d}.npz", stages_run=["score"])
                for i in range(TABLE_ROWS + 70)]
    outcomes[7].ok, outcomes[7].error = False, "/in/007.npz: cannot read"
    not_packed = {"walk__007": "failed: /in/007.npz: cannot read", "walk__050": "reject: jerk 900 m/s^3"}
    packed = [o.clip_id for o in outcomes if o.clip_id not in not_packed]
    _print_summary(RunSummary(outcomes, packed, not_packed, Path("db"), Path("catalog.parquet")))
    out = capsys.readouterr().out
    assert f"2 of {TABLE_ROWS + 70} clips left out" in out and "walk__007" in out and "walk__050" in out
    assert "walk__001" not in out  # a packed clip: in the catalog, not in a table of thousands of rows
