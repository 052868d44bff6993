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
- Items are submitted as earlier ones finish, a bounded number in flight (`RayPool.in_flight_limit`), so that
  the driver's memory and each of its polls do not grow with the corpus.
- An interrupt (Ctrl-C) cancels every outstanding task before it propagates.
- Outputs go to a folder every node must see (`shared`): before any item runs, each node reads a probe file
  this process wrote there and writes one back; a node that cannot refuses the run with one line.
"""

from __future__ import annotations

import contextlib
import secrets
import shutil
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from holodata.core.errors import HoloError, error_line
from holodata.core.files import write_text_atomic
from holodata.core.workers import IN_FLIGHT_PER_WORKER, Outcome, R, T, _call, per_process, top_up

INSTALL_HINT = "the ray executor needs Ray: pip install 'holo[ray]'"
# How long the driver waits for completions before looking again (s); Ctrl-C is seen at least this often.
_POLL_S = 0.2
# Tasks in flight per cluster CPU, as per local worker; and at least this many, so that no CPU waits for the
# driver's next submission between two polls (each task in flight is held by the driver and the scheduler, and
# every poll looks at every one).
MIN_IN_FLIGHT = 16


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
    "ray://host:port" (a running cluster). max_retries: re-runs of a task whose worker or node died.
    shared: the folder the items write to, which every node must see (checked first), or None.
    max_in_flight: tasks submitted and not yet collected at any time (default: `in_flight_limit`)."""

    address: str | None = None
    num_cpus: int = 2
    initializer: Callable[[], object] | None = None
    max_retries: int = 3
    shared: Path | None = None
    max_in_flight: int | None = None

    def in_flight_limit(self, ray) -> int:
        """Tasks submitted and not yet collected, at most: `max_in_flight`, else `IN_FLIGHT_PER_WORKER` per CPU the
        cluster has now (it may grow or shrink), at least `MIN_IN_FLIGHT`."""
        if self.max_in_flight is not None:
            return max(1, self.max_in_flight)
        cpus = ray.cluster_resources().get("CPU", self.num_cpus)
        return max(MIN_IN_FLIGHT, int(IN_FLIGHT_PER_WORKER * cpus))

    @contextlib.contextmanager
    def session(self) -> Iterator[None]:
        """Connected to Ray throughout (a local instance started once, not once per `map`)."""
        started = connect(self.address, self.num_cpus)
        try:
            yield
        finally:
            if started:
                require_ray().shutdown()

    def map(self, fn: Callable[[T], R], items: Sequence[T], done: Callable[[int, Outcome], None]) -> None:
        if not items:
            return
        ray = require_ray()
        started = connect(self.address, self.num_cpus)
        try:
            if self.shared is not None:
                check_shared(Path(self.shared))
            task = ray.remote(_task).options(max_retries=self.max_retries, retry_exceptions=False)
            fn_ref = ray.put(fn)  # sent once, not with every item
            todo = iter(enumerate(items))
            index: dict = {}  # in flight: ref → item index

            def submit(item):
                return task.remote(fn_ref, self.initializer, item)

            try:
                top_up(todo, index, self.in_flight_limit(ray), submit)
                while index:
                    ready, _ = ray.wait(list(index), num_returns=len(index), timeout=_POLL_S)
                    for ref in ready:
                        i = index.pop(ref)
                        try:
                            outcome = ray.get(ref)
                        except Exception as e:  # retries used up (worker or node lost): this item only
                            outcome = None, error_line(e)
                        done(i, outcome)
                    top_up(todo, index, self.in_flight_limit(ray), submit)
            except BaseException:
                for ref in index:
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
    # address="local": an instance of its own even where a cluster already runs on this machine.
    ray.init(address="local", num_cpus=max(1, num_cpus), include_dashboard=False, log_to_driver=False,
             logging_level="WARNING", _node_ip_address="127.0.0.1")
    return True


_PROBE = ".holo-probe"


def _probe(folder: str, token: str, name: str) -> str | None:
    """On one node: None when it reads `token` from the driver's probe file and wrote its own, else why not."""
    try:
        if (Path(folder) / "driver").read_text() != token:
            return "it sees another folder at that path"
        write_text_atomic(Path(folder) / name, token)
    except OSError as e:
        return error_line(e)
    return None


def check_shared(folder: Path) -> None:
    """Refuse (HoloError) unless every alive node of the connected cluster can read what this process writes
    in `folder`, and this process can read what each node writes there."""
    ray = require_ray()
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    probes = folder / _PROBE
    probes.mkdir(parents=True, exist_ok=True)
    token = secrets.token_hex(8)
    write_text_atomic(probes / "driver", token)
    nodes = [n for n in ray.nodes() if n["Alive"]]
    probe = ray.remote(_probe)
    try:
        refs = [probe.options(num_cpus=0, max_retries=0,
                              scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False))
                .remote(str(probes), token, n["NodeID"]) for n in nodes]
        for node, why in zip(nodes, ray.get(refs), strict=True):
            back = probes / node["NodeID"]
            if why is None and not (back.is_file() and back.read_text() == token):
                why = "what it wrote there is not seen here"
            if why is not None:
                raise HoloError(folder, f"not shared with Ray node {node['NodeManagerAddress']} ({why}): put the "
                                "run folder (`out`) on storage every node mounts at the same path (NFS, a bucket)")
    finally:
        shutil.rmtree(probes, ignore_errors=True)
