"""A one-iteration smoke run of benchmarks/learning_check.py: every stage runs and the JSON line is complete."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from tests.conftest import requires_shared
from tests.helpers import WALK_CSV

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "learning_check.py"
METRICS = {"success_rate", "mpkpe_mm", "mpjpe_rad", "root_vel_err_mm_per_frame", "windows"}


@requires_shared
def test_learning_check_smoke_run_prints_the_whole_result_and_keeps_out(tmp_path):
    # The first 25 s of the walk (30 fps rows): three 10 s windows, the last 5 s long.
    clip = tmp_path / "walk25.csv"
    clip.write_text("".join(WALK_CSV.read_text().splitlines(keepends=True)[:750]))
    (tmp_path / "smoke.toml").write_text("eval_every = 1\neval_windows = 2\n")
    out = tmp_path / "lc"
    done = subprocess.run([sys.executable, str(SCRIPT), "--iterations", "1", "--clip", str(clip), "--workers", "1",
                           "--train-args", f"--envs 4 --config {tmp_path / 'smoke.toml'}", "--out", str(out),
                           "--json"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    res = json.loads(done.stdout.strip().splitlines()[-1])
    assert {"minutes", "env_steps", "checkpoint", "curve", "trained", "pd_replay"} <= res.keys()
    assert res["iterations"] == 1 and res["env_steps"] == 4 * 32 and 0 < res["minutes"] < res["budget_minutes"]
    for name in ("trained", "pd_replay"):
        assert METRICS <= res[name].keys() and res[name]["windows"] == 3, name
        assert 0.0 <= res[name]["success_rate"] <= 1.0 and res[name]["mpkpe_mm"] > 0, name
    [point] = res["curve"]
    assert point["iteration"] == 1 and point["env_steps"] == 4 * 32 and point["eval_s"] > 0
    assert 0.0 <= point["success_rate"] <= 1.0 and point["mpkpe_mm"] > 0
    # --out keeps the run: its checkpoint, learning curve and both evaluations.
    assert Path(res["checkpoint"]).is_file() and (out / "run" / "learning_curve.png").is_file()
    clips = [json.loads((out / f"eval_{n}" / "summary.json").read_text())["clips"] for n in ("trained", "pd_replay")]
    assert clips == [3, 3]
