"""Publishing a run: ``collect_sweep`` runs nothing. It copies into a run folder the records of
a plan's cells that other run folders hold and it lacks, then writes the spec, the plan, the
results tables and the summary from the records it now holds. With the committed
``results/<sweep>/`` as the run folder, this is how a run's records are published::

    python -m harness sweep sweeps/table1.yaml --profile cpu --collect \\
        --merge runs/table1-cpu --merge runs/table1-cpu-pa --out results/table1-cpu

Records are named by their stage's content id, so one id is one stage wherever it ran; where
several folders hold it, the run folder's own is kept, then the first ``--merge``'s.
"""
from __future__ import annotations

import json
import os

from harness.sweep.plan import Plan, plan_json, skipped_reasons
from harness.sweep.store import Store, selection_cost
from tasks.atomic import atomic_write


def collect_sweep(plan: Plan, run_dir: str, merge_from: tuple[str, ...] = ()) -> dict:
    """Copies the plan's records from ``merge_from`` (other run folders of the same sweep, e.g.
    chunks run on other machines) into ``run_dir``: their stages, shards and selections'
    validation evaluations; records of other sweeps there stay behind. Returns the summary."""
    from harness.sweep.spec import spec_to_yaml
    store = Store(run_dir)
    store.lock()
    try:
        os.makedirs(store.records_dir, exist_ok=True)
        stores = [store] + [Store(src) for src in merge_from]
        wanted = _wanted(plan, stores)
        keys = {c.key for c in plan.runnable}
        copied = kept = 0
        for other in stores[1:]:
            theirs = other.done_ids()
            # an unfinished selection's evaluations (no select record names them yet): by their cell
            orphans = {sid for sid in theirs - wanted if sid.startswith(("eval-", "shard-eval-"))
                       and (other.get(sid) or {}).get("cell_key") in keys}
            for sid in sorted((wanted & theirs) | orphans):
                if store.has(sid):
                    kept += 1
                    continue
                with open(other.record_path(sid)) as f:
                    text = f.read()
                json.loads(text)   # a record that does not parse is never copied
                atomic_write(store.record_path(sid), text)
                copied += 1

        done, failed = store.done_ids(), set(store.failed())
        pj = plan_json(plan, done, failed)
        atomic_write(store.path("spec.yaml"), spec_to_yaml(plan.spec))
        atomic_write(store.path("plan.json"), json.dumps(pj, indent=1, default=str))
        store.rebuild(plan)
        states = [c["status"] for c in pj["cells"] if c["available"]]
        ids = set(plan.stages())
        summary = {"name": plan.spec.name, "run_dir": store.root, "session": None, "collected": True,
                   "merged": {"from": len(merge_from), "copied": copied, "already_present": kept},
                   "stopped": states.count("done") < len(states),
                   "cells": {"total": len(plan.cells), "done": states.count("done"), "failed": states.count("failed"),
                             "stopped": len(states) - states.count("done") - states.count("failed"),
                             "skipped": len(plan.skipped)},
                   "stages_run": 0, "stages_reused": len(ids & done), "failed_cells": {},
                   "failed_stages": {sid: f.get("error") for sid, f in store.failed().items()
                                     if sid in ids and sid not in done},
                   "skipped": skipped_reasons(plan), "selection_cost": selection_cost(plan, store), "elapsed_s": 0.0,
                   "results": store.path("results", "results.parquet")}
        store.write_summary(summary)
        return summary
    finally:
        store.unlock()


def _wanted(plan: Plan, stores: list[Store]) -> set[str]:
    """The record ids the plan's cells consist of: their stages, and for each finished selection
    the validation evaluations it ran and those evaluations' shards."""
    def find(sid: str) -> dict:          # a record from whichever folder holds it
        return next((r for r in (st.get(sid) for st in stores) if r is not None), None) or {}

    wanted: set[str] = set()
    for c in plan.runnable:
        wanted.update(c.stage_ids())
        for e in find(c.select_stage.id).get("evaluations", []) if c.select_stage else []:
            for rid in e.get("records", []):
                wanted.add(rid)
                wanted.update(find(rid).get("shards", []))
    return wanted
