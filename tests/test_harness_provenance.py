"""Provenance and the harness's module structure: code versions in the stage ids, failure records
that never vanish, one atomic write, one results schema, no import circles."""
from __future__ import annotations

import ast
import json
import os

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TOY = "tests.harness_helpers:ToyTwoPolicyRunner"


# ------------------------------------------------------------------ failures never vanish
def test_failed_reports_unreadable_failure_records(tmp_path):
    from harness.sweep.store import Store
    s = Store(str(tmp_path))
    s.fail("train-good", {"stage": "train", "error": "RuntimeError: boom"})
    os.makedirs(s.failures_dir, exist_ok=True)
    (tmp_path / "failures" / "test-torn.json").write_text('{"id": "test-torn", "err')     # a torn write
    (tmp_path / "failures" / "select-list.json").write_text("[1, 2]")                    # not an object
    got = s.failed()
    assert set(got) == {"train-good", "test-torn", "select-list"}
    assert got["train-good"]["error"] == "RuntimeError: boom"
    for sid in ("test-torn", "select-list"):
        assert got[sid]["error"].startswith("unreadable failure record: failures/" + sid + ".json")


# ------------------------------------------------------------------ one atomic write
def _sources(*dirs):
    for d in dirs:
        for base, _, files in os.walk(os.path.join(ROOT, d)):
            for f in files:
                if f.endswith(".py"):
                    p = os.path.join(base, f)
                    yield os.path.relpath(p, ROOT), open(p).read()


def test_one_atomic_write_in_harness_and_reports():
    own = [p for p, text in _sources("harness", "reports")
           if ("mkstemp" in text or ".tmp{" in text or "def atomic_write" in text) and p != "tasks/atomic.py"]
    assert own == [], f"write files through tasks.atomic, not a copy: {own}"


def test_atomic_write_leaves_nothing_behind_on_error(tmp_path):
    from tasks.atomic import atomic_path, atomic_write
    p = tmp_path / "a" / "f.txt"
    atomic_write(p, "one")
    with pytest.raises(RuntimeError):
        with atomic_path(p) as tmp:
            open(tmp, "w").write("half")
            raise RuntimeError("killed")
    assert p.read_text() == "one" and sorted(os.listdir(p.parent)) == ["f.txt"]


# ------------------------------------------------------------------ module structure
def _graph():
    """Module -> the project modules it imports at run time (top level and inside functions; not
    an ``if TYPE_CHECKING:`` block's, which only annotations read)."""
    mods = {p[:-3].replace("/", "."): text for p, text in _sources("harness", "reports")}
    mods = {m[:-len(".__init__")] if m.endswith(".__init__") else m: t for m, t in mods.items()}
    graph, private = {}, []
    for m, text in mods.items():
        pkg = m if m in ("harness", "reports") else m.rsplit(".", 1)[0]
        deps = set()
        tree = ast.parse(text)
        typing_only = {id(x) for n in ast.walk(tree) if isinstance(n, ast.If)
                       and getattr(n.test, "id", getattr(n.test, "attr", None)) == "TYPE_CHECKING"
                       for x in ast.walk(n)}
        for n in ast.walk(tree):
            if id(n) in typing_only:
                continue
            if isinstance(n, ast.ImportFrom):
                base = n.module or ""
                if n.level:
                    base = ".".join(pkg.split(".")[: len(pkg.split(".")) - n.level + 1] + ([base] if base else []))
                for a in n.names:
                    target = f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base
                    if target in mods and target != m:
                        deps.add(target)
                        if a.name.startswith("_") and target != m:
                            private.append(f"{m}: {a.name} from {target}")
            elif isinstance(n, ast.Import):
                deps |= {a.name for a in n.names if a.name in mods and a.name != m}
        graph[m] = deps
    return graph, private


def test_no_import_circles_and_no_private_helpers_across_modules():
    graph, private = _graph()
    assert private == []
    cycles = []

    def visit(n, path):
        for d in graph.get(n, ()):
            if d in path:
                cycles.append(path[path.index(d):] + [d])
            elif len(path) < 12:
                visit(d, path + [d])
    for n in graph:
        visit(n, [n])
    # a package's __init__ importing its own modules is not a circle
    cycles = [c for c in cycles if not any(x in ("harness", "reports") for x in c)]
    assert cycles == []


def test_one_results_schema_for_the_store_and_the_reports():
    """The reports own the results schema and the records' read side; the store writes with them."""
    import harness.sweep.spec
    import harness.sweep.store
    import reports.records
    import reports.results
    import reports.schema as schema
    assert harness.sweep.spec.TABLE_IDS is schema.TABLE_IDS
    assert reports.results.RESULTS_COLUMNS is schema.RESULTS_COLUMNS is harness.sweep.store.RESULTS_COLUMNS
    assert reports.results.CHECKPOINT_COLUMNS is schema.CHECKPOINT_COLUMNS is harness.sweep.store.CHECKPOINT_COLUMNS
    assert reports.results.REPORT_SCHEMA_VERSION == harness.sweep.store.SCHEMA_VERSION == schema.SCHEMA_VERSION
    assert issubclass(harness.sweep.store.Store, reports.records.RunRecords)
    assert harness.sweep.store.Store.get is reports.records.RunRecords.get
    assert harness.sweep.store.Store.records_provenance is reports.records.RunRecords.records_provenance


def test_the_reports_import_no_harness_or_method_module():
    """reports/ reads results; the harness imports it (the report command, the schema), never the
    other way round, so there is no circle between the two rooms."""
    offending = []
    for path, text in _sources("reports"):
        for n in ast.walk(ast.parse(text)):
            names = ([n.module or ""] if isinstance(n, ast.ImportFrom) and not n.level
                     else [a.name for a in n.names] if isinstance(n, ast.Import) else [])
            offending += [f"{path}: {m}" for m in names if m.split(".")[0] in ("harness", "methods")]
    assert offending == []


def test_failure_causes_are_every_task_cause_computed_when_read():
    import harness.sweep.schema as schema
    from tasks.executor import MOTION_FAILURES
    from tasks.registry import task_classes
    causes = schema.FAILURE_CAUSES
    assert causes is schema.failure_causes() and causes[0] == schema.SUCCESS
    assert causes[1:1 + len(MOTION_FAILURES)] == MOTION_FAILURES and len(set(causes)) == len(causes)
    assert all(c in causes for cls in task_classes().values() for c in cls.causes)
    assert "drawer_not_open" in causes and "lid_on" in causes
    with pytest.raises(AttributeError):
        schema.NO_SUCH_NAME


def test_failure_counts_tolerate_old_episodes():
    from harness.sweep.schema import failure_counts
    eps = [{"success": True, "failure": "success"}, {"success": False, "failure": "ik_failed"},
           {"success": False, "failure": "ik_failed"}, {"success": False}, {"success": True}]
    assert failure_counts(eps) == {"success": 2, "ik_failed": 2, "unknown": 1}
    assert list(failure_counts(eps)) == ["success", "ik_failed", "unknown"]


# ------------------------------------------------------------------ versions in the cache keys
def _plan():
    from harness.sweep.plan import build_plan
    from harness.sweep.load import validate_doc
    doc = {"name": "v", "grid": {"tasks": ["open_drawer"], "methods": [{"name": "expert"}, {"name": TOY, "label": "toy2"}],
                                 "demos": [1], "seeds": [0], "variations": [{"cameras": ["front"]}]},
           "evaluation": {"val_episodes": 2, "test_episodes": 2, "image_size": 16}}
    plan = build_plan(validate_doc(doc))
    return {c.label: c for c in plan.cells}


def _ids(cells):
    return {lab: {"demos": [s.id for s in c.demo_stages], "train": [s.id for s in c.train_stages],
                  "select": [c.select_stage.id] if c.select_stage else [],
                  "test": [s.id for s in c.test_stages], "key": [c.key]} for lab, c in cells.items()}


def _changed(a, b):
    return {(lab, k) for lab in a for k in a[lab] if a[lab][k] and a[lab][k] != b[lab][k]}


def test_code_versions_are_part_of_the_stage_ids(monkeypatch):
    import tasks.demos
    from methods.runner import get_runner
    from tasks.registry import get_task
    base = _ids(_plan())
    every = {(lab, k) for lab in base for k in base[lab] if base[lab][k]}
    task_cls, toy, expert = get_task("open_drawer"), get_runner(TOY), get_runner("expert")

    monkeypatch.setattr(task_cls, "version", task_cls.version + 1)
    assert _changed(base, _ids(_plan())) == every                    # a task's version: everything
    monkeypatch.undo()
    monkeypatch.setattr(toy, "version", toy.version + 1)
    assert _changed(base, _ids(_plan())) == {("toy2", k) for k in ("train", "select", "test", "key")}
    monkeypatch.undo()
    monkeypatch.setattr(expert, "version", expert.version + 1)
    assert _changed(base, _ids(_plan())) == {("expert", "test"), ("expert", "key")}
    monkeypatch.undo()
    monkeypatch.setattr(tasks.demos, "SCHEMA_VERSION", tasks.demos.SCHEMA_VERSION + 1)
    assert _changed(base, _ids(_plan())) == {("toy2", k) for k in ("demos", "train", "select", "test", "key")}
    monkeypatch.undo()
    # a task's evaluation version: what evaluates is redone, the demos and trainings are reused
    monkeypatch.setattr(task_cls, "eval_version", task_cls.eval_version + 1)
    assert _changed(base, _ids(_plan())) == {("toy2", k) for k in ("select", "test", "key")} | {
        ("expert", "test"), ("expert", "key")}
    monkeypatch.undo()
    assert _ids(_plan()) == base


def test_a_new_task_version_records_its_demos_in_another_folder(monkeypatch):
    from tasks.registry import get_task
    d0 = _plan()["toy2"].demo_stages[0]
    monkeypatch.setattr(get_task("open_drawer"), "version", get_task("open_drawer").version + 1)
    d1 = _plan()["toy2"].demo_stages[0]
    assert d0.dir != d1.dir     # record_demos reuses a file by name: the old one is never found


def test_stale_reason_names_what_changed(monkeypatch):
    from harness.sweep.provenance import stage_versions, stale_reason
    from tasks.registry import get_task
    v = stage_versions("train", ("open_drawer",), "expert")
    assert stale_reason(v) is None
    assert "no code versions" in stale_reason(None)
    monkeypatch.setattr(get_task("open_drawer"), "version", get_task("open_drawer").version + 1)
    assert "task open_drawer" in stale_reason(v)
    assert json.dumps(v)     # records store them as JSON
    monkeypatch.undo()
    t = stage_versions("test", ("open_drawer",), "expert")
    monkeypatch.setattr(get_task("open_drawer"), "eval_version", get_task("open_drawer").eval_version + 1)
    assert stale_reason(v, "train") is None                      # a training does not depend on it
    assert "task open_drawer evaluation v0 -> v1" in stale_reason(t, "test")
    assert stale_reason(stage_versions("test", ("open_drawer",), "expert"), "test") is None
