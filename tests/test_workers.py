"""The one process pool: results in order, failures as lines, and workers that die with their parent."""

import math
import os
import signal
import subprocess
import sys
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

import pytest

from holodata.core.errors import one_line_warning
from holodata.core.workers import IN_FLIGHT_PER_WORKER, InProcess, SpawnPool, run_jobs

REPO = Path(__file__).resolve().parents[1]

# A parent that starts a real pool of two workers which each write their pid and then hold on forever.
PARENT = """
import os, sys, time
from holodata.core.workers import run_jobs

def hold(path):
    open(path + ".tmp", "w").write(str(os.getpid()))
    os.replace(path + ".tmp", path)
    time.sleep(600)

if __name__ == "__main__":
    run_jobs(hold, [sys.argv[1] + "/a", sys.argv[1] + "/b"], workers=2)
"""


def _set_marker():
    os.environ["HOLO_TEST_WORKER_READY"] = "yes"


def _marker(_item):
    return os.environ.get("HOLO_TEST_WORKER_READY")


def _alive(pid: int) -> bool:
    """A zombie (dead, not yet reaped by whoever adopted it) counts as gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    except OSError:  # no /proc: ask the kernel
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _wait_for(predicate, seconds: float) -> bool:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.1)
    return predicate()


@pytest.mark.parametrize("workers", [1, 2])
def test_results_in_order_failures_as_lines_and_progress_per_item(workers):
    seen = []
    done = run_jobs(math.sqrt, [4.0, -1.0, 9.0], workers, on_done=lambda i, r, e: seen.append(i))
    assert done == [(2.0, None), (None, "ValueError: math domain error"), (3.0, None)]
    assert sorted(seen) == [0, 1, 2]


class LastFirst:
    """An executor other than holo's two: in this process, the last item first (the contract allows any order)."""

    def map(self, fn, items, done):
        for i in reversed(range(len(items))):
            InProcess().map(fn, [items[i]], lambda _, outcome, i=i: done(i, outcome))


@pytest.mark.parametrize("executor", [InProcess(), SpawnPool(2), LastFirst()], ids=["in-process", "spawn", "other"])
def test_an_executor_can_stand_in_for_the_worker_count(executor):
    seen = []
    done = run_jobs(math.sqrt, [4.0, -1.0, 9.0], executor, on_done=lambda i, r, e: seen.append(i))
    assert done == [(2.0, None), (None, "ValueError: math domain error"), (3.0, None)]
    assert sorted(seen) == [0, 1, 2]


class Watched(Sequence):
    """Items that count how many have been taken (the pool takes them lazily, as it submits them)."""

    def __init__(self, n: int):
        self.n, self.taken = n, 0

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> float:
        if not 0 <= i < self.n:
            raise IndexError(i)
        self.taken = max(self.taken, i + 1)
        return float(i)


def test_the_pool_submits_items_as_earlier_ones_finish_a_few_per_worker_in_flight():
    # What the parent holds for a batch stays at the window, not at every clip of a corpus.
    items, in_flight, finished = Watched(60), [], []

    def done(i, outcome) -> None:
        finished.append(i)
        in_flight.append(items.taken - len(finished) + 1)  # this one counted until it is reported

    SpawnPool(2).map(math.sqrt, items, done)
    assert sorted(finished) == list(range(60)) and items.taken == 60
    assert max(in_flight) <= IN_FLIGHT_PER_WORKER * 2, in_flight


def test_no_items_start_no_workers():
    assert run_jobs(math.sqrt, [], SpawnPool(2)) == [] and run_jobs(math.sqrt, [], 2) == []


def test_the_initializer_runs_in_every_worker():
    assert run_jobs(_marker, [0, 1], workers=2, initializer=_set_marker) == [("yes", None)] * 2


def test_workers_format_warnings_as_the_parent_does(monkeypatch, capfd):
    monkeypatch.setattr(warnings, "formatwarning", one_line_warning)
    run_jobs(warnings.warn, ["first", "second"], workers=2)
    err = capfd.readouterr().err
    assert "warning: first\n" in err and "warning: second\n" in err and "UserWarning" not in err


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX process model")
def test_workers_die_when_their_parent_is_killed(tmp_path):
    script = tmp_path / "parent.py"
    script.write_text(PARENT)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    parent = subprocess.Popen([sys.executable, str(script), str(tmp_path)], env=env)
    pids: list[int] = []
    try:
        pid_files = [tmp_path / "a", tmp_path / "b"]
        assert _wait_for(lambda: all(p.is_file() for p in pid_files), 60), "the workers never started"
        pids = [int(p.read_text()) for p in pid_files]
        assert all(_alive(p) for p in pids)
        parent.send_signal(signal.SIGKILL)  # no handler, no `finally`, no atexit can run
        parent.wait(10)
        assert _wait_for(lambda: not any(_alive(p) for p in pids), 5), "workers outlived their parent"
    finally:
        parent.kill()
        parent.wait()
        for pid in filter(_alive, pids):  # a failed test must not leave them behind either
            os.kill(pid, signal.SIGKILL)
