"""`RayPool`: the `Executor` contract of `holodata.core.workers` on a Ray cluster (optional: `holo[ray]`).

One Ray task per item, running the same `fn` the local pool runs (so the same stage functions and stamps).

- No address starts a private Ray instance on this machine bound to the loopback address (nothing listens
  beyond it, no dashboard), sized by `num_cpus`, and shuts it down afterwards. `"auto"` or `ray://host:port`
  joins a running cluster, which is left running.
- An item that fails for its own reason (bad input) is caught inside the task and comes back as its one-line
  error: it is recorded once and never retried. A task whose worker process or node dies is a system failure:
  Ray retries it (`max_retries`) elsewhere.
- Per-process state is built through `per_process`, as in the local pool: a Ray worker process runs many
  tasks, so a model is built once per worker, not once per item.
- An interrupt (Ctrl-C) cancels every outstanding task before it propagates.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from holodata.core.errors import HoloError, error_line
from holodata.core.workers import Outcome, R, T, _call, per_process

INSTALL_HINT = "the ray executor needs Ray: pip install 'holo[ray]'"
# How long the driver waits for completions before looking again (s); Ctrl-C is seen at least this often.
_POLL_S = 0.2


def require_ray():
    """The `ray` module, or a HoloError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise HoloError(None, INSTALL_HINT) from None
    return ray


@per_process(maxsize=8)
def _initialized(initializer: Callable[[], object]) -> None:
    initializer()


def _task(fn: Callable[[T], R], initializer: Callable[[], object] | None, item: T) -> Outcome:
    if initializer is not None:
        _initialized(initializer)
    return _call(fn, item)


@dataclass(frozen=True)
class RayPool:
    """Items as Ray tasks. address: None (a local instance of `num_cpus` CPUs on 127.0.0.1), "auto" or
    "ray://host:port" (a running cluster). max_retries: re-runs of a task whose worker or node died."""

    address: str | None = None
    num_cpus: int = 2
    initializer: Callable[[], object] | None = None
    max_retries: int = 3

    def map(self, fn: Callable[[T], R], items: Sequence[T], done: Callable[[int, Outcome], None]) -> None:
        if not items:
            return
        ray = require_ray()
        started = connect(self.address, self.num_cpus)
        try:
            task = ray.remote(_task).options(max_retries=self.max_retries, retry_exceptions=False)
            fn_ref = ray.put(fn)  # sent once, not with every item
            index = {task.remote(fn_ref, self.initializer, item): i for i, item in enumerate(items)}
            pending = list(index)
            try:
                while pending:
                    ready, pending = ray.wait(pending, num_returns=len(pending), timeout=_POLL_S)
                    for ref in ready:
                        try:
                            outcome = ray.get(ref)
                        except Exception as e:  # retries used up (worker or node lost): this item only
                            outcome = None, error_line(e)
                        done(index[ref], outcome)
            except BaseException:
                for ref in pending:
                    ray.cancel(ref, force=True)
                raise
        finally:
            if started:
                ray.shutdown()


def connect(address: str | None, num_cpus: int) -> bool:
    """Connect this process to Ray; True when it started a local instance (which the caller shuts down)."""
    ray = require_ray()
    if ray.is_initialized():
        return False
    if address:
        ray.init(address=address, log_to_driver=False, logging_level="WARNING")
        return False
    ray.init(num_cpus=max(1, num_cpus), include_dashboard=False, log_to_driver=False, logging_level="WARNING",
             _node_ip_address="127.0.0.1")
    return True
