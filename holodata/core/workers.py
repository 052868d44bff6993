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
- Items are submitted as earlier ones finish, a few per worker in flight (`top_up`): what the parent holds
  for a batch (a future per item, 1.6 kB each) does not grow with a corpus of millions of clips.
- Per-process state (models, solvers, loaded policies) is built lazily through `per_process`: once in each
  process, on its first item, never in the parent on the workers' behalf.

Where the items run is an `Executor`: `InProcess` or `SpawnPool` (what a worker count asks for), and the place
a distributed executor plugs in, with the same contract, without any caller changing.
"""

from __future__ import annotations

import ctypes
import functools
import itertools
import multiprocessing
import os
import pickle
import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from typing import Protocol, TypeVar

from holodata.core.errors import error_line

T = TypeVar("T")
R = TypeVar("R")
# What one item gives: (result, None), or (None, its one-line error).
Outcome = tuple[R | None, str | None]

# PR_SET_PDEATHSIG from <linux/prctl.h>.
_PR_SET_PDEATHSIG = 1
# How often the fallback watchdog looks at the parent (s).
_WATCH_INTERVAL_S = 0.5
# Items in flight per worker: enough that no worker waits for the parent's next submission (an item takes
# 0.1 s and more), few enough that a corpus is never all submitted at once.
IN_FLIGHT_PER_WORKER = 4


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


def top_up(todo: Iterator[tuple[int, T]], in_flight: dict, limit: int, submit: Callable[[T], object]) -> None:
    """Submit items of `todo` ((index, item) pairs) until `limit` are in flight; `in_flight` maps each
    submitted item's handle (what `submit` returns) to its index."""
    for i, item in itertools.islice(todo, max(0, limit - len(in_flight))):
        in_flight[submit(item)] = i


def per_process(maxsize: int = 4) -> Callable[[Callable[..., R]], Callable[..., R]]:
    """Decorator: the function's result is built once per process and arguments, then reused by every item
    that process runs (a model costs 0.1–0.3 s to build, an item often less). The arguments are the key: a
    result built from a file that may change while the process lives takes the file's sha256 as well."""
    return functools.lru_cache(maxsize=maxsize)


class Executor(Protocol):
    """Where the items of one batch run. The contract every executor keeps (and `run_jobs` relies on):

    `map(fn, items, done)` calls `done(index, outcome)` in the calling process once per item, in any order, as
    each finishes, and returns when all have; `fn(item)` runs wherever the executor puts it, so `fn` (a
    module-level function or a `functools.partial` of one) and the items must be picklable; an exception in
    `fn` is that item's one-line error; a worker that dies fails only its items; an interrupt in the caller
    stops every worker before it propagates.
    """

    def map(self, fn: Callable[[T], R], items: Sequence[T], done: Callable[[int, Outcome], None]) -> None: ...


@dataclass(frozen=True)
class InProcess:
    """Every item in the calling process, in order (`initializer` first)."""

    initializer: Callable[[], object] | None = None

    def map(self, fn: Callable[[T], R], items: Sequence[T], done: Callable[[int, Outcome], None]) -> None:
        if self.initializer is not None:
            self.initializer()
        for i, item in enumerate(items):
            done(i, _call(fn, item))


@dataclass(frozen=True)
class SpawnPool:
    """`workers` spawned processes on this machine that die with this one; `initializer` (per-process set-up)
    runs once in each before its first item."""

    workers: int
    initializer: Callable[[], object] | None = None

    def map(self, fn: Callable[[T], R], items: Sequence[T], done: Callable[[int, Outcome], None]) -> None:
        if not items:
            return
        pool = ProcessPoolExecutor(min(self.workers, len(items)), mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_init_worker,
                                   initargs=(os.getpid(), _picklable(warnings.formatwarning), self.initializer))
        todo, futures = iter(enumerate(items)), {}
        limit, submit = IN_FLIGHT_PER_WORKER * self.workers, functools.partial(pool.submit, _call, fn)
        try:
            top_up(todo, futures, limit, submit)
            while futures:
                finished, _ = wait(futures, return_when=FIRST_COMPLETED)
                for fut in finished:
                    try:
                        outcome = fut.result()
                    except Exception as e:  # the worker itself died (e.g. killed for memory): the pool is broken
                        outcome = None, error_line(e)
                    done(futures.pop(fut), outcome)
                top_up(todo, futures, limit, submit)
        except BaseException:
            # Interrupted (Ctrl-C) or failed in this process: stop now rather than finish every queued item.
            _stop(pool)
            raise
        pool.shutdown()


def executor(workers: int | Executor, num_items: int, initializer: Callable[[], object] | None = None) -> Executor:
    """`workers` itself when it is an executor; otherwise `SpawnPool` for more than one worker and item, else
    `InProcess`."""
    if not isinstance(workers, int):
        return workers
    if workers <= 1 or num_items <= 1:
        return InProcess(initializer)
    return SpawnPool(workers, initializer)


def run_jobs(fn: Callable[[T], R], items: Sequence[T], workers: int | Executor = 1, *,
             on_done: Callable[[int, R | None, str | None], None] | None = None,
             initializer: Callable[[], object] | None = None) -> list[Outcome]:
    """`fn(item)` for every item; returns (result, None) or (None, one-line error) per item, in order.

    workers: a count (more than one: that many spawned processes, where `fn`, the items and `initializer`
    (per-process set-up, run once in each worker) must be picklable; otherwise this process), or an `Executor`,
    which brings its own initializer.
    `on_done(index, result, error)` is called in this process as each item finishes (progress bars).
    """
    results: list[Outcome] = [(None, None)] * len(items)

    def done(i: int, outcome: Outcome) -> None:
        results[i] = outcome
        if on_done is not None:
            on_done(i, *outcome)

    executor(workers, len(items), initializer).map(fn, items, done)
    return results


def _stop(pool: ProcessPoolExecutor) -> None:
    # No public way to end running workers before Python 3.14's terminate_workers().
    for process in list((pool._processes or {}).values()):
        process.terminate()
    # Then wait for the pool's own thread to see them gone, so that nothing of it is left to race at exit.
    pool.shutdown(wait=True, cancel_futures=True)
