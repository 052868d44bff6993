"""What a user reads when something goes wrong: one unwrapped line, a way out, and a word on Ctrl-C."""

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from cli.app import app
from holodata.core.npzio import json_array, save_npz
from holodata.demo import write_demo_amass
from holodata.formats.holonpz import motion_arrays
from tests.helpers import spinning_motion

REPO = Path(__file__).resolve().parents[1]
runner = CliRunner()
WAYS_OUT = ("MENAGERIE_ROOT", "HOLO_ROBOT_XML", "--robot-xml")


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


def test_a_robot_model_that_cannot_be_had_is_one_line_with_the_ways_out(tmp_path, monkeypatch):
    # Empty local copy; then no local copy, with a download that fails (a missing file, so no network needed).
    for env in ({"MENAGERIE_ROOT": str(tmp_path)},
                {"MENAGERIE_ROOT": "", "MENAGERIE_CACHE_DIR": str(tmp_path / "cache"),
                 "MENAGERIE_BASE_URL": (tmp_path / "nowhere").as_uri()}):
        env = {**env, "HOLO_ROBOT_XML": ""}
        result = holo("robot", "info", env=env)  # a fresh process: this one holds the model already
        for k, v in env.items():
            monkeypatch.setenv(k, v)
        demo = runner.invoke(app, ["demo", "--out", str(tmp_path / "demo")])  # the README's quick start
        for code, output in ((result.returncode, result.stderr), (demo.exit_code, demo.output)):
            lines = output.strip().splitlines()
            assert code == 1 and len(lines) == 1, output
            assert lines[0].startswith("error: cannot get the G1 model") and all(w in lines[0] for w in WAYS_OUT)


def test_every_command_reports_bad_input_it_did_not_catch_as_one_line(tmp_path):
    xml, out = tmp_path / "g1.xml", ["--out", str(tmp_path / "o")]
    for args in (["convert", str(tmp_path), *out], ["pack", str(tmp_path), *out], ["validate", str(tmp_path)]):
        result = runner.invoke(app, [*args, "--robot-xml", str(xml)])
        assert result.exit_code == 1 and result.output == f"error: {xml}: robot MJCF not found\n", args


def test_ctrl_c_stops_the_workers_and_says_what_is_kept(tmp_path):
    clips = [write_demo_amass(tmp_path / f"{name}.npz") for name in ("a", "b")]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-m", "cli.app", "retarget", *map(str, clips), "--out",
                             str(tmp_path / "out"), "--workers", "2"], env=env, stderr=subprocess.PIPE, text=True,
                            # As at a terminal: a child started with SIGINT ignored (inherited from a test
                            # runner whose SIGINT something set to SIG_IGN) never gets KeyboardInterrupt.
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        # The template-skeleton warning comes from a worker that has started its clip (several seconds of IK).
        while not (line := proc.stderr.readline()).startswith("warning:"):
            assert line, "retarget ended before its workers started"
        proc.send_signal(signal.SIGINT)
        err = line + proc.communicate(timeout=60)[1]
    finally:
        proc.kill()
    assert proc.returncode == 130
    assert err.strip().splitlines()[-1] == "interrupted; finished outputs are kept, rerun to continue"
    assert "Traceback" not in err
    assert not list((tmp_path / "out").glob("*.npz"))  # the workers stopped instead of finishing their clips
