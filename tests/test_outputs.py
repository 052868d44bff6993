"""Outputs that cannot be written: a disk that fills, an immutable folder, a file where a folder should be
(and the other way round). Each command ends in one line naming the path, a non-zero exit and no partial
file; the pack shard, which HDF5 writes, closes cleanly instead of crashing the process."""

from __future__ import annotations

import multiprocessing
import subprocess
import warnings
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.app import app
from holodata.core.errors import HoloError
from holodata.core.files import write_text_atomic
from holodata.formats.holonpz import write_holomotion_npz
from holodata.formats.human import save_human, trim
from holodata.ingest.importer import import_file
from tests.conftest import SHARED_DATA, requires_shared, run_holo
from tests.helpers import standing_motion

runner = CliRunner()
FULL = "cannot write: File too large"  # what a write past RLIMIT_FSIZE gets (EFBIG), as ENOSPC on a full disk


@pytest.fixture
def clip(tmp_path):
    return write_holomotion_npz(tmp_path / "clips" / "stand.npz", standing_motion())


@pytest.fixture
def immutable(tmp_path):
    """A folder nobody, root included, may create files in (chattr +i; ext4 and the like)."""
    folder = tmp_path / "immutable"
    folder.mkdir()
    if subprocess.run(["chattr", "+i", str(folder)], capture_output=True).returncode != 0:
        pytest.skip("chattr +i is not available here (needs root on ext4 or similar)")
    yield folder
    subprocess.run(["chattr", "-i", str(folder)], check=True)


def one_error(output: str) -> str:
    """The command's only error line (without the `error: ` prefix); fails on a traceback or several."""
    assert "Traceback" not in output, output
    lines = [line for line in output.splitlines() if line.startswith("error:")]
    assert len(lines) == 1, output
    return lines[0].removeprefix("error: ")


def leftovers(folder) -> list[str]:
    """Temporary files of atomic writes (`.<name>.<random>.tmp`) anywhere under `folder`."""
    return sorted(p.name for p in folder.rglob("*.tmp"))


def commands(clip, out) -> dict[str, list]:
    """Each command that writes, with `out` as the place it writes to."""
    return {
        "score": ["score", clip, "--out", out / "scores.parquet"],
        "score --plots": ["score", clip, "--plots", out / "plots"],
        "pack": ["pack", clip, "--out", out / "db"],
        "eval": ["eval", "--policy", "kinematic", "--motions", clip, "--out", out / "eval"],
        "validate --render": ["validate", clip, "--render", out / "clip.mp4"],
    }


def test_an_output_error_raised_in_a_worker_process_reaches_the_parent(tmp_path):
    blocker = tmp_path / "blocker"
    blocker.write_text("not a folder\n")
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        with pytest.raises(HoloError) as caught:
            pool.submit(write_text_atomic, blocker / "out.txt", "x").result()
    assert str(caught.value) == f"{blocker}: is a file, not a folder" and caught.value.path == str(blocker)


@pytest.mark.parametrize("command", ["score", "score --plots", "pack", "eval", "validate --render"])
def test_an_output_below_a_regular_file_is_one_line_naming_the_file(command, clip, tmp_path):
    blocker = tmp_path / "blocker"
    blocker.write_text("not a folder\n")
    res = runner.invoke(app, list(map(str, commands(clip, blocker)[command])))
    assert res.exit_code == 1
    assert one_error(res.output) == f"{blocker}: is a file, not a folder"


@pytest.mark.parametrize("command, flag", [("score", "--out"), ("validate", "--render")])
def test_a_file_output_that_is_a_folder_is_one_line(command, flag, clip, tmp_path):
    folder = tmp_path / "taken"
    folder.mkdir()
    res = runner.invoke(app, [command, str(clip), flag, str(folder)])
    assert res.exit_code == 1
    assert one_error(res.output) == f"{folder}: is a folder, not a file"


@pytest.mark.parametrize("command", ["score", "score --plots", "pack", "eval", "validate --render"])
def test_an_output_in_an_immutable_folder_is_one_line_naming_it(command, clip, immutable):
    res = runner.invoke(app, list(map(str, commands(clip, immutable)[command])))
    assert res.exit_code == 1
    assert "cannot write: Operation not permitted" in one_error(res.output)
    assert list(immutable.iterdir()) == []


def test_pack_on_a_full_disk_closes_the_shard_cleanly_and_leaves_no_partial_database(clip, tmp_path):
    db = tmp_path / "db"
    res = run_holo("pack", clip, "--out", db, "--no-validate", "--compression", "none", fsize=8000)
    assert res.returncode == 1, res.stderr  # h5py used to end in a segmentation fault (-11)
    assert one_error(res.stderr) == f"{db / 'shards' / 'holomotion_000.h5'}: {FULL}"
    assert list((db / "shards").iterdir()) == [] and not (db / "manifest.json").exists()
    assert leftovers(tmp_path) == []


def test_score_on_a_full_disk_is_one_line_and_no_partial_table(clip, tmp_path):
    table = tmp_path / "scores.parquet"
    res = run_holo("score", clip, "--out", table, fsize=1000)
    assert res.returncode == 1
    assert one_error(res.stderr) == f"{table}: {FULL}"
    assert not table.exists() and leftovers(tmp_path) == []


def test_eval_on_a_full_disk_is_one_line_and_drops_the_previous_summary(clip, tmp_path):
    out = tmp_path / "eval"
    out.mkdir()
    (out / "summary.json").write_text('{"from": "an earlier run"}\n')
    res = run_holo("eval", "--policy", "kinematic", "--motions", clip, "--out", out, "--no-dump", fsize=1000)
    assert res.returncode == 1
    assert one_error(res.stderr) == f"{out / 'clips.parquet'}: {FULL}"
    # An old summary next to tables this run could not finish would vouch for them: it is gone.
    assert sorted(p.name for p in out.iterdir()) == [] and leftovers(tmp_path) == []


def test_validate_render_on_a_full_disk_is_one_line_and_no_partial_video(clip, tmp_path):
    video = tmp_path / "clip.mp4"
    res = run_holo("validate", clip, "--render", video, "--render-seconds", "0.1", fsize=2000,
                   env={"MUJOCO_GL": "egl"})
    if "videos skipped" in res.stderr:
        pytest.skip("no offscreen OpenGL backend works here")
    assert res.returncode == 1
    assert one_error(res.stderr).startswith(f"{video}: cannot write: ffmpeg: ")
    assert not video.exists() and leftovers(tmp_path) == []


def test_convert_on_a_full_disk_names_each_output(tmp_path):
    m = standing_motion(frames=30, fps=30.0)
    rows = np.c_[m.root_pos_w, m.root_quat_w[:, [1, 2, 3, 0]], m.dof_pos]  # Unitree CSV: x y z w
    for name in ("a", "b"):
        np.savetxt(tmp_path / f"{name}.csv", rows, delimiter=",", fmt="%.6f")
    out = tmp_path / "out"
    res = run_holo("convert", tmp_path / "a.csv", tmp_path / "b.csv", "--out", out, fsize=20000)
    assert res.returncode == 1
    failed = [line for line in res.stderr.splitlines() if line.startswith("failed")]
    assert failed == [f"failed {out / 'a.npz'}: {FULL}", f"failed {out / 'b.npz'}: {FULL}"], res.stderr
    assert list(out.iterdir()) == []


@requires_shared
def test_retarget_on_a_full_disk_names_the_output(tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        human = trim(import_file(SHARED_DATA / "amass" / "accad_a1_stand_smplh.npz"), 0.0, 0.2)
    src = save_human(human, tmp_path / "stand.npz")
    out = tmp_path / "out"
    res = run_holo("retarget", src, "--out", out, fsize=8000)
    assert res.returncode == 1
    failed = [line for line in res.stderr.splitlines() if line.startswith("failed")]
    assert failed == [f"failed {out / 'stand.npz'}: {FULL}"], res.stderr
    assert leftovers(out) == [] and not (out / "stand.npz").exists()
