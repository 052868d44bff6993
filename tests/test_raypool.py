"""`holo run --executor ray`: the same outputs as the local pool, Ray optional, faults survived.

Every Ray instance here is bound to 127.0.0.1, has one or two CPUs, and is shut down by the test that starts it.
"""

import json
import os
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli.app import app
from holodata.core.raypool import RayPool
from holodata.core.workers import per_process
from holodata.demo import write_demo_amass

ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'holo[ray]')")

runner = CliRunner()


def corpus(tmp_path: Path, walks: int = 2, executor: str | None = None) -> Path:
    """A pipeline TOML over `walks` short generated walks (different cadences) and one bad file."""
    for i in range(walks):
        write_demo_amass(tmp_path / "in" / f"walk{i}.npz", seconds=1.0 + 0.2 * i, stand_seconds=0.3,
                         cadence_hz=0.8 + 0.1 * i)
    (tmp_path / "in" / "bad.csv").write_text("not a motion\n")
    toml = tmp_path / "corpus.toml"
    line = f'executor = "{executor}"\n' if executor else ""
    toml.write_text(f'out = "run"\n{line}[[sources]]\nname = "walk"\npaths = ["{tmp_path / "in"}"]\n')
    return toml


def run_state(run: Path) -> dict:
    """The database's and the catalog's bytes (neither holds a timestamp) and every per-clip artifact's."""
    files = {str(p.relative_to(run)): p.read_bytes() for p in sorted(run.rglob("*"))
             if p.is_file() and not p.name.endswith(".stamp.json")}
    return files


def holo_run(toml: Path, *extra) -> dict:
    result = runner.invoke(app, ["run", str(toml), "--json", *extra])
    return {"code": result.exit_code, "output": result.output,
            "summary": json.loads(result.stdout.strip().splitlines()[-1]) if result.stdout.strip() else None}


def test_the_ray_executor_gives_the_local_runs_database_catalog_and_artifacts(tmp_path):
    toml = corpus(tmp_path)
    local = holo_run(toml)
    assert local["code"] == 1  # the bad file
    reference = run_state(tmp_path / "run")
    (tmp_path / "run").rename(tmp_path / "local")  # same folder for both: provenance records paths
    got = holo_run(toml, "--executor", "ray", "--workers", "2")
    assert not ray.is_initialized()  # the local instance it started is shut down
    assert got["code"] == 1, got["output"]
    assert got["summary"]["packed"] == local["summary"]["packed"] and len(got["summary"]["packed"]) == 2
    assert [c["ok"] for c in got["summary"]["clips"]] == [c["ok"] for c in local["summary"]["clips"]]
    state = run_state(tmp_path / "run")
    assert state.keys() == reference.keys() and "catalog.parquet" in state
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
