"""`holo run --executor ray`: the same outputs as the local pool, Ray optional, faults survived.

Every Ray instance here is bound to 127.0.0.1, has one or two CPUs, and is shut down by the test that starts it.
"""

import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli.app import app
from holodata.core.raypool import MIN_IN_FLIGHT, RayPool, connect
from holodata.core.workers import per_process
from holodata.demo import write_demo_amass
from holodata.pipeline import load_pipeline, run_pipeline

ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'holo[ray]')")

runner = CliRunner()
REPO = Path(__file__).resolve().parents[1]


def corpus(tmp_path: Path, walks: int = 2, executor: str | None = None, shard_size: str | None = None) -> Path:
    """A pipeline TOML over `walks` short generated walks (different cadences) and one bad file."""
    for i in range(walks):
        write_demo_amass(tmp_path / "in" / f"walk{i}.npz", seconds=1.0 + 0.2 * i, stand_seconds=0.3,
                         cadence_hz=0.8 + 0.1 * i)
    (tmp_path / "in" / "bad.csv").write_text("not a motion\n")
    toml = tmp_path / "corpus.toml"
    line = f'executor = "{executor}"\n' if executor else ""
    line += f'shard_size = "{shard_size}"\n' if shard_size else ""
    toml.write_text(f'out = "run"\n{line}[[sources]]\nname = "walk"\npaths = ["{tmp_path / "in"}"]\n')
    return toml


def run_state(run: Path) -> dict:
    """The bytes of every file of a run: the database, the catalog, each per-clip artifact and stamp file (none
    holds a timestamp or a timing); not the temporaries a killed writer leaves (`.<name>.*.tmp`)."""
    return {str(p.relative_to(run)): p.read_bytes() for p in sorted(run.rglob("*"))
            if p.is_file() and not (p.name.startswith(".") and p.name.endswith(".tmp"))}


def holo_run(toml: Path, *extra) -> dict:
    result = runner.invoke(app, ["run", str(toml), "--json", *extra])
    return {"code": result.exit_code, "output": result.output,
            "summary": json.loads(result.stdout.strip().splitlines()[-1]) if result.stdout.strip() else None}


def test_the_ray_executor_gives_the_local_runs_database_catalog_and_artifacts(tmp_path):
    toml = corpus(tmp_path, shard_size="100KB")  # a shard per clip: Ray tasks write them, the local run in turn
    local = holo_run(toml)
    assert local["code"] == 1  # the bad file
    reference = run_state(tmp_path / "run")
    (tmp_path / "run").rename(tmp_path / "local")  # same folder for both: provenance records paths
    got = holo_run(toml, "--executor", "ray", "--workers", "2")
    assert not ray.is_initialized()  # the local instance it started is shut down
    assert got["code"] == 1 and got["summary"], got["output"]
    assert got["summary"]["packed"] == local["summary"]["packed"] and len(got["summary"]["packed"]) == 2
    assert [c["ok"] for c in got["summary"]["clips"]] == [c["ok"] for c in local["summary"]["clips"]]
    state = run_state(tmp_path / "run")
    assert state.keys() == reference.keys() and "catalog.parquet" in state and "db/shards/holomotion_001.h5" in state
    assert state == reference


def test_executor_ray_in_the_toml_without_ray_installed_is_one_line_saying_how(tmp_path, monkeypatch):
    toml = corpus(tmp_path, walks=1, executor="ray")
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now raises ImportError
    result = runner.invoke(app, ["run", str(toml)])
    assert result.exit_code == 1
    lines = result.output.strip().splitlines()
    assert lines[-1] == "error: the ray executor needs Ray: pip install 'holo[ray]'", result.output
    assert not (tmp_path / "run" / "robot").exists()  # refused before any work
    bad = toml.read_text().replace('"ray"', '"spark"')
    toml.write_text(bad)
    result = runner.invoke(app, ["run", str(toml)])
    assert result.exit_code == 1 and "executor must be one of local, ray, got 'spark'" in result.output


@per_process()
def _model(seed: int) -> list:
    return [seed]  # stands for a retargeter or scorer: a new object each time it is built


def _which_model(i: int) -> tuple[int, int]:
    return os.getpid(), id(_model(0))


def test_ray_workers_build_their_per_process_state_once_not_once_per_item():
    got = {}
    RayPool(num_cpus=1).map(_which_model, list(range(30)), lambda i, outcome: got.update({i: outcome[0]}))
    assert not ray.is_initialized()
    assert len(got) == 30
    pids = {pid for pid, _ in got.values()}
    builds = {pair for pair in got.values()}
    assert len(builds) == len(pids) <= 3  # one build per worker process, a few workers for 30 items


def _square(x: int) -> int:
    return x * x


def test_tasks_are_submitted_as_earlier_ones_finish_a_bounded_number_in_flight():
    # What the driver holds (and looks at in every poll) stays at the window, not at every clip of a corpus.
    in_flight, got = [], {}
    connect(None, 1)
    core = ray._private.worker.global_worker.core_worker
    try:
        def done(i, outcome) -> None:
            got[i] = outcome
            in_flight.append(len(core.get_all_reference_counts()))

        RayPool(num_cpus=1, max_in_flight=3).map(_square, list(range(40)), done)
        assert RayPool(num_cpus=1).in_flight_limit(ray) == MIN_IN_FLIGHT  # one CPU: the floor
    finally:
        ray.shutdown()
    assert got == {i: (i * i, None) for i in range(40)}
    assert max(in_flight) <= 3 + 1, in_flight  # the window and the function's own ref


def _count_then_fail(log: str) -> None:
    with open(log, "a") as f:
        f.write(f"{os.getpid()}\n")
    raise ValueError("bad clip")


def _die_once(marker: str) -> str:
    if not os.path.exists(marker):
        Path(marker).write_text("died")
        os.kill(os.getpid(), signal.SIGKILL)  # as the OOM killer or a user's kill -9 would
    return "second try"


def outcomes(pool: RayPool, fn, items: list) -> dict:
    got = {}
    pool.map(fn, items, lambda i, outcome: got.update({i: outcome}))
    assert not ray.is_initialized()
    return got


def test_an_item_that_fails_for_its_own_reason_is_recorded_once_and_not_retried(tmp_path):
    log = tmp_path / "calls.log"
    assert outcomes(RayPool(num_cpus=1), _count_then_fail, [str(log)]) == {0: (None, "ValueError: bad clip")}
    assert len(log.read_text().splitlines()) == 1


def test_a_worker_killed_with_kill_9_is_retried_and_without_retries_fails_only_its_item(tmp_path):
    assert outcomes(RayPool(num_cpus=1), _die_once, [str(tmp_path / "a")]) == {0: ("second try", None)}
    got = outcomes(RayPool(num_cpus=1, max_retries=0), _die_once, [str(tmp_path / "b"), str(tmp_path / "b")])
    results = sorted(str(r) for r, _ in got.values())
    errors = [e for _, e in got.values() if e is not None]
    assert results == ["None", "second try"] and len(errors) == 1 and "\n" not in errors[0], got


def loopback(monkeypatch) -> None:
    """Ray turns a loopback address given to ray.init into this machine's address (which nodes bound to
    127.0.0.1 do not listen on) unless multi-node clusters are off for the host: keep all on the loopback."""
    monkeypatch.setenv("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    monkeypatch.setattr("ray._private.ray_constants.ENABLE_RAY_CLUSTER", False)


def test_a_node_removed_mid_run_leaves_the_outputs_of_an_uninterrupted_local_run(tmp_path, monkeypatch):
    from ray.cluster_utils import Cluster

    loopback(monkeypatch)

    config = load_pipeline(corpus(tmp_path, walks=4))
    run_pipeline(config)
    reference = run_state(config.out)
    config.out.rename(tmp_path / "local")
    node = {"num_cpus": 1, "node_ip_address": "127.0.0.1"}
    cluster = Cluster(initialize_head=True, head_node_args={**node, "include_dashboard": False})
    try:
        second = cluster.add_node(**node)
        cluster.wait_for_nodes()
        seen = []

        def on_clip(outcome) -> None:
            seen.append(outcome.clip_id)
            if len(seen) == 1:  # three clips still outstanding, one of them on the second node
                cluster.remove_node(second)

        summary = run_pipeline(replace(config, executor="ray", address=cluster.address), on_clip=on_clip)
        ray.shutdown()
        # With no address, a local instance of its own, though this cluster still runs on the machine.
        beside = outcomes(RayPool(num_cpus=1), _which_model, [0])
    finally:
        ray.shutdown()
        cluster.shutdown()
    assert len(seen) == 5 and [o.clip_id for o in summary.failed] == ["walk__bad"]
    assert run_state(config.out) == reference
    assert beside[0][1] is None


def test_a_run_folder_the_nodes_do_not_see_is_refused_in_one_line(tmp_path, monkeypatch):
    from ray.cluster_utils import Cluster

    if shutil.which("unshare") is None or subprocess.run(["unshare", "-m", "true"]).returncode != 0:
        pytest.skip("needs unshare -m (a mount namespace) to give the driver a run folder of its own")
    loopback(monkeypatch)
    toml = corpus(tmp_path, walks=1)
    run = tmp_path / "run"
    run.mkdir()
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "node_ip_address": "127.0.0.1",
                                                            "include_dashboard": False})
    # The driver's run folder is a tmpfs of its own: the same path as the node's, not the same storage.
    driver = (f'mount -t tmpfs none "{run}" && exec "{sys.executable}" -m cli.app run "{toml}" --executor ray '
              f"--address {cluster.address}")
    try:
        result = subprocess.run(["unshare", "-m", "sh", "-c", driver], cwd=REPO, capture_output=True, text=True,
                                timeout=120, env={**os.environ, "COLUMNS": "300"})
    finally:
        cluster.shutdown()
    assert result.returncode == 1
    last = result.stdout.strip().splitlines()[-1] if result.stdout.strip() else result.stderr.strip().splitlines()[-1]
    assert last.startswith(f"error: {run}: not shared with Ray node 127.0.0.1 (FileNotFoundError"), result
    assert not (run / "robot").exists()


def _slow_mark(path: str) -> str:
    time.sleep(0.5)
    Path(path).write_text("done")
    return path


def test_an_interrupt_cancels_every_outstanding_task(tmp_path):
    def interrupt(i: int, outcome) -> None:
        raise KeyboardInterrupt  # Ctrl-C while the first result is being reported

    connect(None, 1)  # joined, so the pool leaves the instance running: only cancelling stops the other tasks
    try:
        with pytest.raises(KeyboardInterrupt):
            RayPool(num_cpus=1).map(_slow_mark, [str(tmp_path / f"{i}") for i in range(8)], interrupt)
        time.sleep(3.0)  # time for five more of them to finish, were they left to run
    finally:
        ray.shutdown()
    assert len(list(tmp_path.iterdir())) <= 2


def marked(mark: str) -> list[int]:
    """Processes whose environment carries HOLO_TEST_MARK=`mark`: a driver and every process it started, Ray's
    included (they inherit its environment)."""
    pids, want = [], f"HOLO_TEST_MARK={mark}".encode()
    for entry in Path("/proc").iterdir():
        try:
            if entry.name.isdigit() and want in (entry / "environ").read_bytes().split(b"\0"):
                pids.append(int(entry.name))
        except OSError:  # gone, or not ours
            pass
    return pids


def end_all(mark: str, grace_s: float) -> list[int]:
    """Wait up to `grace_s` for the marked processes to end by themselves, then SIGKILL what is left and wait
    for it to be gone; returns the pids that had to be killed."""
    deadline = time.monotonic() + grace_s
    while marked(mark) and time.monotonic() < deadline:
        time.sleep(0.5)
    left = marked(mark)
    for pid in left:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    deadline = time.monotonic() + 30
    while marked(mark) and time.monotonic() < deadline:
        time.sleep(0.2)
    return left


def complete_clips(stamps: Path) -> set[str]:
    """Clips whose stamp file records all four stages (their outputs are in place before it)."""
    done = set()
    for p in stamps.glob("*.json"):
        try:
            if len(json.loads(p.read_text())["stages"]) == 4:
                done.add(p.stem)
        except (OSError, ValueError):
            pass
    return done


def test_kill_9_of_the_driver_then_the_same_command_finishes_the_job(tmp_path):
    if not Path("/proc/self/environ").is_file():
        pytest.skip("needs /proc to find the processes of the killed driver's Ray instance")
    toml = corpus(tmp_path, walks=4)
    config = load_pipeline(toml)
    run_pipeline(config)
    reference = run_state(config.out)
    config.out.rename(tmp_path / "local")  # same folder for both: provenance records paths
    mark = secrets.token_hex(8)
    env = {**os.environ, "HOLO_TEST_MARK": mark, "PYTHONPATH": str(REPO)}
    driver = subprocess.Popen([sys.executable, "-m", "cli.app", "run", str(toml), "--executor", "ray", "--workers",
                               "1"], cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 300
        while not complete_clips(config.out / "stamps") and driver.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert driver.poll() is None, "the run ended before a clip was done"
        driver.send_signal(signal.SIGKILL)  # mid-run: one clip done, the others not
        driver.wait()
    finally:
        driver.kill()
        # Ray's core goes with its driver; its two node agents take about a minute to notice (then SIGKILL).
        end_all(mark, grace_s=20)
    assert not marked(mark)
    assert not (config.out / "catalog.parquet").exists()
    done_before = complete_clips(config.out / "stamps")
    assert 1 <= len(done_before) < 4

    again = holo_run(toml, "--executor", "ray", "--workers", "1")
    assert not ray.is_initialized()
    assert again["code"] == 1 and again["summary"], again["output"]  # the bad file, as in the local run
    fresh = {c["clip_id"] for c in again["summary"]["clips"] if c["ok"] and not c["stages_run"]}
    assert fresh == done_before  # what the killed run finished is not done again
    assert run_state(config.out) == reference
