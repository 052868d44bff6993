"""Every broken clip is refused with one line naming the file and the problem, and nothing is written."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.app import app
from holodata.core.npzio import json_array, save_npz
from holodata.formats.holonpz import motion_arrays, write_holomotion_npz
from tests.helpers import spinning_motion

runner = CliRunner()


def good_arrays():
    m = spinning_motion(T=20)
    a = motion_arrays(m)
    a["metadata"] = json_array({"motion_fps": 50.0})
    return a


def broken(name):
    a = good_arrays()
    q = "ref_global_rotation_quat"
    if name == "missing key":
        del a["ref_dof_vel"]
    elif name == "wrong shape":
        a["ref_dof_pos"] = a["ref_dof_pos"][:, :23]
    elif name == "wrong dtype":
        a["ref_global_translation"] = a["ref_global_translation"].astype(np.float64)
    elif name == "nan":
        a["ref_dof_pos"][3, 4] = np.nan
    elif name == "inf":
        a["ref_global_velocity"][5, 0, 1] = np.inf
    elif name == "zero frames":
        a = {k: (v[:0] if v.ndim else v) for k, v in a.items()}
    elif name == "fps zero":
        a["metadata"] = json_array({"motion_fps": 0.0})
    elif name == "zero quaternion":
        a[q][2, 3] = 0.0
    elif name == "far-from-unit quaternion":
        a[q][2, 3] *= 1.5
    return a


NPZ_CASES = {
    "missing key": "missing key 'ref_dof_vel'",
    "wrong shape": "has shape",
    "wrong dtype": "must be float32",
    "nan": "NaN or Inf",
    "inf": "NaN or Inf",
    "zero frames": "zero frames",
    "fps zero": "motion_fps must be a positive",
    "zero quaternion": "non-unit quaternion",
    "far-from-unit quaternion": "non-unit quaternion",
}


def assert_refused(result, path, problem):
    assert result.exit_code != 0
    out = result.output
    assert "Traceback" not in out
    assert problem in out and path.name in out


@pytest.mark.parametrize("case", list(NPZ_CASES))
def test_broken_npz_is_refused_by_validate_and_convert(case, tmp_path):
    path = tmp_path / "clip.npz"
    save_npz(path, broken(case))
    assert_refused(runner.invoke(app, ["validate", str(path)]), path, NPZ_CASES[case])
    out = tmp_path / "out"
    assert_refused(runner.invoke(app, ["convert", str(path), "--out", str(out)]), path, NPZ_CASES[case])
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.parametrize("content", [b"not a zip at all", None], ids=["non-zip", "truncated"])
def test_unreadable_npz_is_refused(content, tmp_path):
    path = tmp_path / "clip.npz"
    if content is None:
        write_holomotion_npz(path, spinning_motion())
        content = path.read_bytes()[:2000]
    path.write_bytes(content)
    assert_refused(runner.invoke(app, ["validate", str(path)]), path, "not a readable NPZ")


def test_slightly_off_unit_quaternions_are_renormalised_with_a_warning(tmp_path):
    a = good_arrays()
    a["ref_global_rotation_quat"] *= np.float32(1.01)
    path = tmp_path / "clip.npz"
    save_npz(path, a)
    result = runner.invoke(app, ["validate", str(path), "--json"])
    report = json.loads(result.stdout.strip().splitlines()[-1])[0]
    assert any("renormalised" in w for w in report["warnings"])
    assert report["ok"] and result.exit_code == 0


@pytest.mark.parametrize("text,problem", [
    ("0," * 34 + "0\n", "expected 36 columns"),
    ("0," * 35 + "0\n" + "0," * 20 + "abc," + "0," * 14 + "0\n", "not a numeric CSV"),
    ("", "zero frames"),
], ids=["35 columns", "text", "empty"])
def test_bad_csv_is_refused(text, problem, tmp_path):
    path = tmp_path / "walk.csv"
    path.write_text(text)
    out = tmp_path / "out"
    assert_refused(runner.invoke(app, ["convert", str(path), "--out", str(out)]), path, problem)
    assert not out.exists() or not any(out.iterdir())


def test_a_batch_goes_on_past_a_bad_clip(tmp_path):
    good = write_holomotion_npz(tmp_path / "in" / "good.npz", spinning_motion())
    (tmp_path / "in" / "bad.npz").write_bytes(b"garbage")
    result = runner.invoke(app, ["convert", str(tmp_path / "in"), "--out", str(tmp_path / "out"), "--json"])
    rows = json.loads(result.stdout.strip().splitlines()[-1])
    assert result.exit_code == 1
    assert {r["file"].split("/")[-1]: r["ok"] for r in rows} == {"bad.npz": False, "good.npz": True}
    assert [p.name for p in (tmp_path / "out").iterdir()] == [good.name]


def test_two_inputs_with_one_stem_are_refused_not_overwritten(tmp_path):
    first = write_holomotion_npz(tmp_path / "d1" / "a.npz", spinning_motion(T=20))
    second = write_holomotion_npz(tmp_path / "d2" / "a.npz", spinning_motion(T=30))
    out = tmp_path / "out"
    result = runner.invoke(app, ["convert", str(first), str(second), "--out", str(out), "--json"])
    assert result.exit_code == 1
    rows = {r["file"]: r for r in json.loads(result.stdout.strip().splitlines()[-1])}
    assert rows[str(first)]["ok"] and not rows[str(second)]["ok"]
    error = rows[str(second)]["error"]
    assert str(first) in error and str(second) in error and "would overwrite" in error
    assert [p.name for p in out.iterdir()] == ["a.npz"]
    assert np.load(out / "a.npz")["ref_dof_pos"].shape[0] == 20  # the first input's, untouched
