import json
import os

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.app import app
from holodata.core.npzio import json_array, load_npz, save_npz
from holodata.core.robot import g1
from holodata.formats.holonpz import motion_arrays, write_holomotion_npz
from holodata.formats.motion import RobotMotion
from holodata.validate import Validator
from tests.conftest import SHARED_DATA, requires_shared
from tests.helpers import spinning_motion

runner = CliRunner()


@requires_shared
def test_real_unitree_clips_convert_and_validate(tmp_path):
    out = tmp_path / "clips"
    result = runner.invoke(app, ["convert", str(SHARED_DATA / "g1_csv"), "--out", str(out)])
    assert result.exit_code == 0, result.output
    result = runner.invoke(app, ["validate", str(out), "--json"])
    reports = json.loads(result.stdout.strip().splitlines()[-1])
    assert result.exit_code == 0 and len(reports) == 3
    for r in reports:
        assert r["ok"] and not r["errors"], r
        assert r["metrics"]["fk_max_pos_err_m"] < 1e-4
        assert {"file", "ok", "errors", "warnings", "metrics"} <= set(r)
    by = {os.path.basename(r["file"]): r for r in reports}
    # The fall clip lies on the floor: usable, but flagged.
    assert any("below the floor" in w for w in by["fallAndGetUp3_subject1.npz"]["warnings"])
    assert by["walk1_subject1.npz"]["metrics"]["max_penetration_m"] <= 0.0101


def _write(tmp_path, arrays):
    path = tmp_path / "clip.npz"
    save_npz(path, arrays)
    return Validator().validate_file(path)


def test_stored_body_states_that_disagree_with_fk_fail(tmp_path):
    a = motion_arrays(spinning_motion())
    a["ref_global_translation"][10, 5] += np.float32(0.01)
    a["metadata"] = json_array({"motion_fps": 50.0})
    r = _write(tmp_path, a)
    assert not r.ok and "disagree with FK" in r.errors[0]


def test_limit_speed_and_height_checks(tmp_path):
    s = g1()
    m = spinning_motion()
    dof = m.dof_pos.copy()
    knee = s.joint_names.index("left_knee_joint")
    dof[:, knee] = s.dof_upper[knee] - 0.01
    dof[40, knee] = s.dof_upper[knee] + 0.02  # small excess: a warning
    r = Validator().check_motion(m.replace(dof_pos=dof), _empty_report())
    assert r.ok and r.metrics["limit_violation_frames"] == 1
    assert r.metrics["limit_worst_excess_rad"] == pytest.approx(0.02)
    dof[41, knee] = s.dof_upper[knee] + 1.9  # gross excess, reached at ~47 rad/s: errors
    r = Validator().check_motion(m.replace(dof_pos=dof), _empty_report())
    assert not r.ok and any("left_knee_joint exceeds its limit" in e for e in r.errors)
    assert any("joint speed" in e for e in r.errors)
    r = Validator().check_motion(m.replace(root_pos_w=m.root_pos_w + [0, 0, 3.0]), _empty_report())
    assert any("implausible root height" in e for e in r.errors)


def test_strict_turns_warnings_into_errors(tmp_path):
    s = g1()
    m = spinning_motion()
    dof = m.dof_pos.copy()
    dof[:, 3] = s.dof_upper[3] - 0.01
    dof[40, 3] = s.dof_upper[3] + 0.02
    path = write_holomotion_npz(tmp_path / "clip.npz", m.replace(dof_pos=dof))
    assert runner.invoke(app, ["validate", str(path)]).exit_code == 0
    result = runner.invoke(app, ["validate", str(path), "--strict"])
    assert result.exit_code == 1 and "strict" in result.output
    assert result.output.count("joint limits exceeded") == 1  # once, as an error; not again as a warning


def test_penetration_is_measured_from_collision_geoms(tmp_path):
    s = g1()
    T = 10
    standing_3cm_low = RobotMotion(50.0, np.tile([0, 0, s.default_root_height - 0.03], (T, 1)),
                                   np.tile([1.0, 0, 0, 0], (T, 1)), np.tile(s.default_dof_pos, (T, 1)))
    r = Validator().check_motion(standing_3cm_low, _empty_report())
    assert r.metrics["max_penetration_m"] == pytest.approx(0.03, abs=0.005)
    assert any("below the floor" in w for w in r.warnings)


def test_render_writes_a_short_video(tmp_path):
    path = write_holomotion_npz(tmp_path / "clip.npz", spinning_motion(T=10))
    video = tmp_path / "clip.mp4"
    result = runner.invoke(app, ["validate", str(path), "--render", str(video), "--json"])
    assert result.exit_code == 0, result.output
    assert video.stat().st_size > 1000
    assert load_npz(path)  # the clip itself is untouched


def _empty_report():
    from holodata.validate import ClipReport

    return ClipReport(file="mem")
