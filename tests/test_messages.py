"""What a user reads when something goes wrong: one unwrapped line."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from holodata.holonpz import motion_arrays
from holodata.npzio import json_array, save_npz
from tests.test_motion import spinning_motion

REPO = Path(__file__).resolve().parents[1]


def holo(*args, env=None) -> subprocess.CompletedProcess:
    """`holo ARGS` in a fresh process (the console's width and the robot model are read at start-up)."""
    env = {**os.environ, "PYTHONPATH": str(REPO), **(env or {})}
    return subprocess.run([sys.executable, "-m", "cli.app", *args], env=env, capture_output=True, text=True,
                          timeout=120)


def test_errors_and_warnings_are_one_line_at_any_width(tmp_path):
    folder = tmp_path / ("d" * 100) / ("e" * 100) / ("f" * 100)
    folder.mkdir(parents=True)
    bad = folder / "walk.csv"
    bad.write_text("0," * 35 + "0\n" + "0," * 20 + "abc," + "0," * 14 + "0\n")
    result = holo("convert", str(bad), "--out", str(tmp_path / "out"), env={"COLUMNS": "40"})
    assert result.returncode == 1 and len(str(bad)) > 300
    lines = [line for line in result.stderr.splitlines() if "not a numeric CSV" in line]
    assert len(lines) == 1 and str(bad) in lines[0], result.stderr

    a = motion_arrays(spinning_motion(T=20))
    a["ref_global_rotation_quat"] *= np.float32(1.01)  # renormalised, with a warning
    a["metadata"] = json_array({"motion_fps": 50.0})
    clip = folder / "clip.npz"
    save_npz(clip, a)
    result = holo("validate", str(clip), env={"COLUMNS": "40"})
    warning = [line for line in result.stdout.splitlines() if line.startswith("warning")]
    assert len(warning) == 1 and warning[0].endswith("renormalised"), result.stdout
