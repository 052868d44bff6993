"""holodata's layers: each imports only what comes before it (core, formats, then the stages in pipeline
order), never holotrain or the CLI, and all of it imports without torch."""

import ast
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
HOLODATA = REPO / "holodata"
# Each part of holodata may import itself and the parts before it.
ORDER = ("core", "formats", "render", "ingest", "retarget", "validate", "score", "pack", "catalog", "pipeline",
         "demo", "report", "view")


def _part(module: str) -> str:
    return module.split(".")[1] if module.count(".") else ""


def _imports(path: Path) -> set[str]:
    """Every module a file imports, at its top or inside functions."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out |= {f"{node.module}.{a.name}" if node.module == "holodata" else node.module for a in node.names}
    return out


def test_every_part_imports_only_itself_and_the_parts_before_it():
    problems = []
    for path in sorted(HOLODATA.rglob("*.py")):
        rel = path.relative_to(REPO).with_suffix("")
        here = rel.parts[1] if len(rel.parts) > 1 and rel.parts[1] != "__init__" else ""
        allowed = set(ORDER[: ORDER.index(here) + 1]) if here else set()
        for module in _imports(path):
            top = module.split(".")[0]
            if top in ("holotrain", "holo_cli", "cli", "torch"):
                problems.append(f"{rel} imports {module}")
            elif top == "holodata" and _part(module) not in allowed | {"__version__"}:
                problems.append(f"{rel} ({here or 'holodata'}) imports {module}")
    assert not problems, problems
    # A new part of holodata must take its place in the order.
    assert {p.stem for p in HOLODATA.iterdir() if p.name not in ("__init__.py", "__pycache__")} == set(ORDER)


# Any import of torch fails here, as on a machine without it.
_NO_TORCH = """
import importlib, pkgutil, sys

class NoTorch:
    def find_spec(self, name, path=None, target=None):
        if name == "torch" or name.startswith("torch."):
            raise ModuleNotFoundError("No module named 'torch' (blocked)")

sys.meta_path.insert(0, NoTorch())
import holodata
names = [m.name for m in pkgutil.walk_packages(holodata.__path__, "holodata.")]
for name in names:
    importlib.import_module(name)
assert "torch" not in sys.modules
print(len(names))
"""


def test_every_holodata_module_imports_without_torch():
    run = subprocess.run([sys.executable, "-c", _NO_TORCH], cwd=REPO, capture_output=True, text=True, timeout=300,
                         env={**os.environ, "PYTHONPATH": str(REPO)})
    assert run.returncode == 0, run.stderr
    assert int(run.stdout.split()[-1]) == sum(1 for _ in HOLODATA.rglob("*.py")) - 1  # all but holodata itself
