"""docs/architecture.md stays true of the code: every path it names exists, every package and
sub-package of tasks/, methods/, harness/ and reports/ is on it (reads files only: fast), and the
lowest rooms load what the page says (one short interpreter: no simulator, no harness)."""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("tasks", "methods", "harness", "reports")


def _named_paths() -> set[str]:
    """The repository paths the page names: backticked tokens whose first part is a folder of the
    repository (``harness/sweep/spec.py``, ``methods/act/``, ``sweeps/tune_*.yaml``)."""
    text = (ROOT / "docs" / "architecture.md").read_text()
    folders = {p.name for p in ROOT.iterdir() if p.is_dir() and not p.name.startswith(".git")}
    return {t for t in re.findall(r"`([^`\s]+)`", text) if "/" in t and t.split("/", 1)[0] in folders}


def test_every_path_the_architecture_page_names_exists() -> None:
    paths = _named_paths()
    assert len(paths) > 40, "the page names the modules it describes"
    missing = sorted(p for p in paths if not (list(ROOT.glob(p)) if "*" in p else (ROOT / p).exists()))
    assert not missing, f"docs/architecture.md names paths that do not exist: {', '.join(missing)}"


def test_every_package_and_sub_package_is_on_the_architecture_page() -> None:
    named = {p.rstrip("/") for p in _named_paths()}
    packages = sorted(p.parent.relative_to(ROOT).as_posix() for p in ROOT.glob("*/__init__.py"))
    assert set(PACKAGES) <= set(packages)
    subs = sorted(p.parent.relative_to(ROOT).as_posix() for pkg in PACKAGES
                  for p in (ROOT / pkg).rglob("__init__.py") if p.parent != ROOT / pkg)
    assert "tasks/sim" in subs and "methods/voxact_b" in subs
    missing = [p for p in packages + subs if p not in named]
    assert not missing, f"docs/architecture.md does not name these packages: {', '.join(missing)}"


#: what neither ``import tasks`` nor any module of reports/ may load: a simulator, the motion
#: planner, the environment API, the learning stack, Ray, or the rooms above them
HEAVY = ("pybullet", "pybullet_data", "sapien", "ompl", "gymnasium", "torch", "ray", "harness", "methods")
_PROBE = """
import importlib, json, pkgutil, sys
import tasks
after_tasks = sorted(sys.modules)
import reports
for m in pkgutil.iter_modules(reports.__path__):
    if m.name != "__main__":
        importlib.import_module("reports." + m.name)
print(json.dumps({"tasks": after_tasks, "reports": sorted(sys.modules)}))
"""


def test_import_tasks_and_reports_load_no_simulator_and_no_harness() -> None:
    """A fresh interpreter imports tasks, then reports and every module of it (what rendering a
    report imports): no simulator, planner, torch, Ray, harness or method module is loaded, and
    ``import tasks`` alone loads the registry's names only (its file writes, ``tasks.atomic``,
    serve every room). In the unit lane though it starts a subprocess: one interpreter, about a
    second, nothing else (pandas and matplotlib are the reports' own)."""
    r = subprocess.run([sys.executable, "-c", _PROBE], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "pybullet build time" not in r.stdout + r.stderr
    got = json.loads(r.stdout)
    assert {m for m in got["tasks"] if m.split(".")[0] == "tasks"} == {"tasks", "tasks.registry"}
    assert "numpy" not in got["tasks"]
    loaded = {m.split(".")[0] for m in got["reports"]}
    assert {"reports", "pandas", "matplotlib"} <= loaded       # the probe did import the reports
    assert sorted(loaded & set(HEAVY)) == []
    assert {m for m in got["reports"] if m.split(".")[0] == "tasks"} <= {"tasks", "tasks.registry", "tasks.atomic"}
