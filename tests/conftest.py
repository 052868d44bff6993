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


