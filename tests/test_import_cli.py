"""`holo import` end to end: real inputs, per-file failure isolation, one-line errors, nothing left behind."""

import json

import numpy as np
import typer
from typer.testing import CliRunner

from cli import import_cmd
from holodata.formats.human import load_human
from tests.conftest import SHARED_DATA, requires_shared
from tests.helpers import HUMANOID, HUMANOID_ENDS, amass_file, bvh_text, humanoid_frames

runner = CliRunner()


def app() -> typer.Typer:
    # Only this command, so the test does not depend on the other stages' modules.
    a = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    a.callback()(lambda: None)
    import_cmd.register(a)
    return a


def run(*args):
    return runner.invoke(app(), ["import", *map(str, args)])


@requires_shared
def test_imports_the_real_files_as_json(tmp_path):
    out = tmp_path / "out"
    res = run(SHARED_DATA / "amass", SHARED_DATA / "bvh" / "*.bvh", "--out", out, "--fps", "50", "--json")
    assert res.exit_code == 0, res.output
    report = json.loads(res.stdout.strip().splitlines()[-1])
    assert report["done"] == 4 and report["failed"] == 0
    for row in report["results"]:
        m = load_human(row["out"])
        assert m.fps == 50.0 and 1.4 <= m.height_m <= 2.0
        assert m.metadata["source_sha256"] and m.metadata["fps_source"]
    assert sorted(p.name for p in out.iterdir()) == [
        "accad_a1_stand_smplh.npz", "accad_c17_run_change_direction_smplx_stageii.npz",
        "amass_smplh_female_500f.npz", "cmu_01_01.npz"]


def test_bad_inputs_fail_alone_with_one_line_each_and_leave_nothing(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    amass_file(src / "good.npz")
    (src / "walk.bvh").write_text(bvh_text(HUMANOID, humanoid_frames(), end_sites=HUMANOID_ENDS))
    (src / "not_zip.npz").write_text("hello")
    (src / "cut.npz").write_bytes((src / "good.npz").read_bytes()[:600])
    amass_file(src / "nan.npz", trans=np.full((30, 3), np.nan))
    amass_file(src / "width.npz", width=100)
    amass_file(src / "rate.npz", mocap_framerate=np.array(-1.0))
    amass_file(src / "notrans.npz", trans=None)
    (src / "nomotion.bvh").write_text(bvh_text(HUMANOID, humanoid_frames()).split("MOTION")[0])
    text = bvh_text(HUMANOID, humanoid_frames(), end_sites=HUMANOID_ENDS).rstrip("\n") + " 9\n"
    (src / "channels.bvh").write_text(text)
    out = tmp_path / "out"
    res = run(src, "--out", out, "--start", "0.1")
    assert res.exit_code == 1
    assert "Traceback" not in res.output
    assert "imported 2 / 10 clips" in res.output
    failed = [line for line in res.output.splitlines() if line.startswith("failed ")]
    assert len(failed) == 8
    for name, words in [("not_zip.npz", "not an NPZ"), ("cut.npz", "not an NPZ"), ("nan.npz", "NaN"),
                        ("width.npz", "unknown pose width 100"), ("rate.npz", "must be > 0"),
                        ("notrans.npz", "missing 'trans'"), ("nomotion.bvh", "missing MOTION"),
                        ("channels.bvh", "31 values but the hierarchy declares 30")]:
        assert any(name in line and words in line for line in failed), (name, res.output)
    assert sorted(p.name for p in out.iterdir()) == ["good.npz", "walk.npz"]
    assert load_human(out / "good.npz").metadata["trim_s"][0] == 0.1


def test_json_reports_failures_and_warns_about_the_template_once(tmp_path):
    for i in range(3):
        amass_file(tmp_path / f"c{i}.npz", seed=i)
    res = run(tmp_path / "c*.npz", tmp_path / "missing.npz", "--out", tmp_path / "out", "--json")
    assert res.exit_code == 1
    report = json.loads(res.stdout.strip().splitlines()[-1])
    assert (report["done"], report["failed"]) == (3, 1)
    assert report["results"][-1]["error"].endswith("missing.npz: file not found")
    assert res.output.count("template skeleton") == 1


def test_no_input_and_bad_options_exit_non_zero(tmp_path):
    assert run(tmp_path / "nothing*.npz", "--out", tmp_path / "o").exit_code == 1
    amass_file(tmp_path / "a.npz")
    res = run(tmp_path / "a.npz", "--out", tmp_path / "o", "--fps", "-5")
    assert res.exit_code == 1 and "target fps must be > 0" in res.output
    res = run(tmp_path / "a.npz", "--out", tmp_path / "o", "--format", "fbx")
    assert res.exit_code == 1 and "unknown format 'fbx'" in res.output
    assert not (tmp_path / "o").exists() or list((tmp_path / "o").iterdir()) == []


def test_help_has_an_example():
    res = runner.invoke(app(), ["import", "--help"])
    assert res.exit_code == 0 and "Example: holo import" in res.output
