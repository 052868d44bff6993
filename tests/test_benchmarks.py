"""Benchmarks keep their promise to scripts: `--json` ends the output with one JSON object on one line."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

# The cheapest settings of benchmarks that need no ../shared data.
QUICK = {
    "bench_motion.py": ["--frames", "200"],
    "bench_pipeline.py": ["--clips", "2"],
    "bench_train_ppo.py": ["--envs", "4", "--minibatches", "2", "--repeats", "1", "--no-iteration"],
}

# Keys scripts and the README read from a benchmark's last line.
KEYS = {
    "bench_pipeline.py": {"clips", "local_clips_per_s", "ray_clips_per_s", "ray_over_local", "overhead_ms_per_clip",
                          "local_overhead_ms_per_clip", "rerun_ms_per_clip", "files_per_clip",
                          "local_driver_peak_mb", "ray_driver_peak_mb", "compute_ms_per_clip"},
}


@pytest.mark.parametrize("script", list(QUICK))
def test_json_is_one_object_on_the_last_line(script):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    result = subprocess.run([sys.executable, str(REPO / "benchmarks" / script), *QUICK[script], "--json"], env=env,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    last = json.loads(result.stdout.splitlines()[-1])
    assert isinstance(last, dict)
    assert KEYS.get(script, set()) <= set(last), KEYS[script] - set(last)
