"""Test-wide set-up: where ../shared is, and the G1 model from its menagerie copy when present."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
SHARED_DATA = SHARED / "data"

if (SHARED / "menagerie").is_dir():
    # No internet here: mujoco-menagerie must use the local copy instead of downloading.
    os.environ.setdefault("MENAGERIE_ROOT", str(SHARED / "menagerie"))
os.environ.setdefault("MUJOCO_GL", "egl")
# Shard-verification results (holodata.integrity) go to a folder of this test session, not ~/.cache/holo.
if "HOLO_CACHE_DIR" not in os.environ:
    os.environ["HOLO_CACHE_DIR"] = tempfile.mkdtemp(prefix="holo-test-cache-")
    atexit.register(shutil.rmtree, os.environ["HOLO_CACHE_DIR"], ignore_errors=True)

requires_shared = pytest.mark.skipif(not SHARED_DATA.is_dir(),
                                     reason=f"real test data not found at {SHARED_DATA}")
