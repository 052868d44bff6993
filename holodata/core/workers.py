"""The one way holo spreads items over processes: spawned workers that die with their parent.

Every batch that runs in worker processes (retarget, the pipeline, eval) goes through `run_jobs`, so the
start method, worker set-up, the parent-death guard, failure capture and progress live here only.

- spawn, never fork: MuJoCo, BLAS and torch/OpenMP threads initialised in the parent are not fork-safe.
- A worker dies with its parent, even after `kill -9` of the parent (which no `finally` can see): on Linux
  the kernel sends it SIGKILL (`prctl(PR_SET_PDEATHSIG)`); elsewhere a watchdog thread sees the worker
  re-parented and exits. Orphaned workers would otherwise hold their memory (about 1 GB each for
  retargeting) indefinitely.
- Workers ignore SIGINT: Ctrl-C interrupts the parent only, which stops the workers and reports once.
- A failing item becomes its one-line error and never stops the others.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import pickle
import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import TypeVar

from holodata.core.errors import error_line

T = TypeVar("T")
R = TypeVar("R")

# PR_SET_PDEATHSIG from <linux/prctl.h>.
_PR_SET_PDEATHSIG = 1
# How often the fallback watchdog looks at the parent (s).
_WATCH_INTERVAL_S = 0.5


def _watch_parent(parent_pid: int) -> None:
    while os.getppid() == parent_pid:
        time.sleep(_WATCH_INTERVAL_S)
    os._exit(1)


def die_with_parent(parent_pid: int) -> None:
    """Make this process exit when `parent_pid` (its parent) dies, however it dies."""
    if sys.platform.startswith("linux"):
        # Sent when the thread that started this process exits; run_jobs keeps that thread alive throughout.
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    if os.getppid() != parent_pid:  # the parent died before the guard was in place
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True, name="holo-parent-watch").start()


def _init_worker(parent_pid: int, formatwarning: Callable | None, initializer: Callable[[], object] | None) -> None:
    die_with_parent(parent_pid)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if formatwarning is not None:
        warnings.formatwarning = formatwarning  # the parent's (e.g. the CLI's one-line) warning format
    if initializer is not None:
        initializer()


def _picklable(fn: Callable) -> Callable | None:
    """`fn` if it can be sent to a spawned worker (a module-level function), else None."""
    try:
        pickle.dumps(fn)
    except Exception:  # a lambda or closure: the workers keep Python's default
        return None
    return fn


def _call(fn: Callable[[T], R], item: T) -> tuple[R | None, str | None]:
    """In the worker: the error as a line, since not every exception survives pickling back to the parent."""
    try:
        return fn(item), None
    except Exception as e:  # one bad item must not stop the batch
        return None, error_line(e)


def run_jobs(fn: Callable[[T], R], items: Sequence[T], workers: int = 1, *,
             on_done: Callable[[int, R | None, str | None], None] | None = None,
             initializer: Callable[[], object] | None = None) -> list[tuple[R | None, str | None]]:
    """`fn(item)` for every item; returns (result, None) or (None, one-line error) per item, in order.

    workers > 1 (and more than one item): in that many spawned processes, where `fn`, the items and
    `initializer` (per-process set-up, run once in each worker) must be picklable; otherwise in this process.
    `on_done(index, result, error)` is called in this process as each item finishes (progress bars).
    """
    results: list[tuple[R | None, str | None]] = [(None, None)] * len(items)

    def done(i: int, outcome: tuple[R | None, str | None]) -> None:
        results[i] = outcome
        if on_done is not None:
            on_done(i, *outcome)

    if workers <= 1 or len(items) <= 1:
        if initializer is not None:
            initializer()
        for i, item in enumerate(items):
            done(i, _call(fn, item))
        return results
    pool = ProcessPoolExecutor(min(workers, len(items)), mp_context=multiprocessing.get_context("spawn"),
                               initializer=_init_worker,
                               initargs=(os.getpid(), _picklable(warnings.formatwarning), initializer))
    try:
        futures = {pool.submit(_call, fn, item): i for i, item in enumerate(items)}
        for fut in as_completed(futures):
            try:
                outcome = fut.result()
            except Exception as e:  # the worker itself died (e.g. killed for memory): the pool is broken
                outcome = None, error_line(e)
            done(futures[fut], outcome)
    except BaseException:
        # Interrupted (Ctrl-C) or failed in this process: stop now rather than finish every queued item.
        _stop(pool)
        raise
    pool.shutdown()
    return results


def _stop(pool: ProcessPoolExecutor) -> None:
    # No public way to end running workers before Python 3.14's terminate_workers().
    for process in list((pool._processes or {}).values()):
        process.terminate()
    # Then wait for the pool's own thread to see them gone, so that nothing of it is left to race at exit.
    pool.shutdown(wait=True, cancel_futures=True)
