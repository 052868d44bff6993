"""Test-wide set-up: where ../shared is, and the G1 model from its menagerie copy when present."""

from __future__ import annotations

import atexit
import os
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
SHARED_DATA = SHARED / "data"

if (SHARED / "menagerie").is_dir():
    # No internet here: mujoco-menagerie must use the local copy instead of downloading.
    os.environ.setdefault("MENAGERIE_ROOT", str(SHARED / "menagerie"))
os.environ.setdefault("MUJOCO_GL", "egl")
# Shard-verification results (holodata.pack.integrity) go to a folder of this test session, not ~/.cache/holo.
if "HOLO_CACHE_DIR" not in os.environ:
    os.environ["HOLO_CACHE_DIR"] = tempfile.mkdtemp(prefix="holo-test-cache-")
    atexit.register(shutil.rmtree, os.environ["HOLO_CACHE_DIR"], ignore_errors=True)

requires_shared = pytest.mark.skipif(not SHARED_DATA.is_dir(),
                                     reason=f"real test data not found at {SHARED_DATA}")

ROOT = Path(__file__).resolve().parents[1]


def run_holo(*args, env: dict | None = None, unset: tuple[str, ...] = (), fsize: int | None = None,
             timeout: float = 300.0) -> subprocess.CompletedProcess:
    """The holo CLI in a child process, as a user's shell runs it: `env` added to and `unset` removed from
    this environment; `fsize` caps every file the child writes at that many bytes, as a disk that fills
    does (writes beyond it fail with EFBIG instead of the process being killed). The terminal is wide, so
    that a test compares whole lines whatever the length of its temporary paths."""
    child = {k: v for k, v in os.environ.items() if k not in unset}
    child["COLUMNS"] = "1000"
    child.update(env or {})
    child["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)

    def limit_file_size():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))

    return subprocess.run([sys.executable, "-m", "cli.app", *map(str, args)], cwd=ROOT, env=child,
                          capture_output=True, text=True, timeout=timeout,
                          preexec_fn=limit_file_size if fsize is not None else None)




@pytest.fixture(scope="session")
def demo_and_evals(tmp_path_factory) -> dict[str, Path]:
    """`holo demo`'s run (the generated walk), then the kinematic and pd-replay baselines evaluated on its
    database (with a short video of every clip): the report's and the viewer's inputs."""
    root = tmp_path_factory.mktemp("demo_and_evals")
    out = {"run": root / "run", "kinematic": root / "eval_kin", "pd-replay": root / "eval_pd"}
    done = run_holo("demo", "--out", out["run"])
    assert done.returncode == 0, done.stderr
    for policy in ("kinematic", "pd-replay"):
        done = run_holo("eval", "--policy", policy, "--motions", out["run"] / "db", "--out", out[policy],
                        "--render", "all", "--video-seconds", "0.3")
        assert done.returncode == 0, done.stderr
    return out


@pytest.fixture(scope="session")
def squat(tmp_path_factory) -> Path:
    """A HoloMotion NPZ of a standing G1 that squats and raises its arms over 50 frames."""
    import dataclasses

    import numpy as np

    from holodata.core.robot import g1
    from holodata.formats.holonpz import write_holomotion_npz
    from tests.helpers import standing_motion

    spec = g1()
    motion = standing_motion(50)
    dof = motion.dof_pos.copy()
    ramp = np.linspace(0.0, 1.0, 50)
    for name, angle in (("left_knee_joint", 1.2), ("right_knee_joint", 1.2), ("left_shoulder_roll_joint", 1.4),
                        ("right_shoulder_roll_joint", -1.4)):
        dof[:, spec.joint_names.index(name)] = ramp * angle
    path = tmp_path_factory.mktemp("squat") / "squat.npz"
    write_holomotion_npz(path, dataclasses.replace(motion, dof_pos=dof), spec)
    return path


@pytest.fixture(scope="session")
def walk(demo_and_evals) -> tuple[Path, Path]:
    """`holo demo`'s walk: its robot clip and the human clip it was retargeted from."""
    run = demo_and_evals["run"]
    robot = next((run / "robot").glob("*.npz"))
    return robot, run / "human" / robot.name
