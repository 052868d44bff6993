"""holo as a user installing the built wheel gets it: every package listed, `cli/` and `catalogs/` under holo's
own names, and `holo demo` and `holo eval --suite evaluation` working from a folder outside the clone."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from holodata.core.config import read_toml

REPO = Path(__file__).resolve().parents[1]
FOLDERS = ("holodata", "holotrain", "cli", "catalogs")  # the folders that become installed packages


def test_pyproject_lists_every_package_under_holos_own_names():
    cfg = read_toml(REPO / "pyproject.toml")["tool"]["setuptools"]
    renamed = cfg["package-dir"]
    assert renamed == {"holo_cli": "cli", "holo_catalogs": "catalogs"}
    listed = set()
    for name in cfg["packages"]:
        top, _, rest = name.partition(".")
        listed.add("/".join(p for p in (renamed.get(top, top), rest.replace(".", "/")) if p))
    on_disk = {p.parent.relative_to(REPO).as_posix() for f in FOLDERS for p in (REPO / f).rglob("__init__.py")}
    assert listed == on_disk
    assert read_toml(REPO / "pyproject.toml")["project"]["scripts"] == {"holo": "holo_cli.app:main"}


def _run(cmd: list, cwd: Path, env: dict, timeout: float = 300) -> subprocess.CompletedProcess:
    res = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert res.returncode == 0, f"{cmd}: exit {res.returncode}\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}"
    return res


def _fresh_venv(root: Path) -> Path:
    """A virtualenv with no holo in it that borrows this environment's installed dependencies, so nothing is
    downloaded: its site-packages lists ours as a plain path, plus our `.pth` start-up hooks (pinocchio's
    cmeel needs its own) except editable installs' (holo's would put the clone back on the path)."""
    venv = root / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    site = Path(subprocess.run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               capture_output=True, text=True, check=True).stdout.strip())
    ours = dict.fromkeys(Path(sysconfig.get_paths()[k]) for k in ("purelib", "platlib"))
    (site / "_holo_deps.pth").write_text("".join(f"{p}\n" for p in ours))
    for p in ours:
        for pth in p.glob("*.pth"):
            if not pth.name.startswith("__editable__"):
                (site / pth.name).write_bytes(pth.read_bytes())
    return python


@pytest.mark.skipif(not (REPO / ".git").exists(), reason="not a git checkout: the wheel is built from its files")
def test_the_built_wheel_runs_the_demo_and_the_evaluation_suite_outside_the_clone(tmp_path):
    # Build from a copy of the checkout's files (tracked and not ignored), so no build/ left in the clone, or
    # left over from an earlier build, can slip into the wheel.
    files = subprocess.run(["git", "-C", REPO, "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                           capture_output=True, check=True).stdout.decode().split("\0")
    src = tmp_path / "src"
    for f in filter(None, files):
        if (REPO / f).is_file():
            (src / f).parent.mkdir(parents=True, exist_ok=True)
            (src / f).write_bytes((REPO / f).read_bytes())
    (src / "catalogs" / "local.toml").write_text('[paths]\nomomo = "/my/copy"\n')  # a user's, never packaged
    dist = tmp_path / "dist"
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", dist, src],
         tmp_path, os.environ)
    wheel = next(dist.glob("holo-*.whl"))
    names = set(zipfile.ZipFile(wheel).namelist())
    tops = {n.split("/")[0] for n in names}
    assert tops == {"holodata", "holotrain", "holo_cli", "holo_catalogs", wheel.name.split("-py3")[0] + ".dist-info"}
    assert {"holo_catalogs/evaluation.toml", "holo_catalogs/training.toml"} <= names
    assert "holo_catalogs/local.toml" not in names

    python = _fresh_venv(tmp_path)
    # pip (ours, through the borrowed path) installs into the fresh venv; --ignore-installed: it must neither
    # see nor touch the holo of this environment.
    _run([python, "-m", "pip", "install", "-q", "--no-deps", "--no-index", "--ignore-installed", wheel], tmp_path,
         os.environ)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    if "MENAGERIE_ROOT" in env:
        env["MENAGERIE_ROOT"] = str(Path(env["MENAGERIE_ROOT"]).resolve())
    work = tmp_path / "elsewhere"
    work.mkdir()
    where = _run([python, "-c", "import holodata, holotrain, holo_cli, holo_catalogs; "
                  "print(holodata.__file__, holotrain.__file__, holo_cli.__file__, *holo_catalogs.__path__)"],
                 work, env).stdout.split()
    assert all(Path(w).is_relative_to(tmp_path / "venv") for w in where), where
    holo = tmp_path / "venv" / "bin" / "holo"
    _run([holo, "demo", "--out", "demo"], work, env)
    assert (work / "demo" / "db" / "manifest.json").is_file()

    # The README's `python -m` form, and the report's sources shipped with the package.
    shown = _run([python, "-m", "holo_cli.app", "catalog", "show", "--json"], work, env).stdout
    assert {"omomo", "humanact12", "twist2", "tiktokdance", "inertialteleop"} <= \
        {s["id"] for s in json.loads(shown.splitlines()[-1])}
    res = _run([holo, "eval", "--suite", "evaluation", "--policy", "kinematic", "--out", "eval", "--render", "none",
                "--no-dump", "--json"], work, {**env, "HOLO_SOURCE_OMOMO": str(work / "demo" / "db")})
    summary = json.loads(res.stdout.splitlines()[-1])
    assert [d["dataset"] for d in summary["datasets"]] == ["OMOMO"] and summary["clips"] == 1
    assert len(summary["missing_datasets"]) == 4
