"""A run folder's records, read side: ``RUN/records/<stage id>.json``, one per finished stage or
evaluation. The harness's store (``harness/sweep/store.py``) writes them and builds on
:class:`RunRecords`, so the layout and what is computed from the records are defined once, here,
where the reports can read them without importing the harness.
"""
from __future__ import annotations

import json
import os
from collections.abc import Iterable


class RunRecords:
    """The records of the run folder ``run_dir``, read."""

    def __init__(self, run_dir: str | os.PathLike):
        self.root = os.path.abspath(os.fspath(run_dir))
        self.records_dir = os.path.join(self.root, "records")

    def record_path(self, sid: str) -> str:
        return os.path.join(self.records_dir, sid + ".json")

    def has(self, sid: str) -> bool:
        return os.path.exists(self.record_path(sid))

    def get(self, sid: str) -> dict | None:
        try:
            with open(self.record_path(sid)) as f:
                return json.load(f)
        except FileNotFoundError:
            return None

    def done_ids(self) -> set[str]:
        if not os.path.isdir(self.records_dir):
            return set()
        return {f[:-5] for f in os.listdir(self.records_dir) if f.endswith(".json") and not f.startswith(".")}

    def all_records(self) -> dict[str, dict]:
        out = {}
        for sid in sorted(self.done_ids()):
            r = self.get(sid)
            if r is not None:
                out[sid] = r
        return out

    def record_ids(self, stage_ids: Iterable[str], select_id: str | None = None) -> list[str]:
        """``stage_ids`` (a cell's, as plan.json lists them) and the validation evaluations (and
        their shards) that the selection ``select_id`` ran."""
        ids = list(stage_ids)
        if select_id:
            sel = self.get(select_id)
            for e in (sel or {}).get("evaluations", []):
                for rid in e.get("records", []):
                    ids.append(rid)
                    ids.extend((self.get(rid) or {}).get("shards", []))
        return list(dict.fromkeys(ids))

    def records_provenance(self, ids: Iterable[str]) -> dict:
        """What the records ``ids`` were made from, as results.parquet's provenance columns: the
        distinct commits (``git_commits``); whether any came from a tree with uncommitted changes
        (``git_dirty``) and which (``git_dirty_stages``: "<stage kind>@<commit>", comma-separated);
        and every code version among them (``code_versions``: JSON, component -> the distinct
        versions, :func:`version_components`). A cell's stages running at several commits is
        normal (a resumed or merged sweep); what makes its numbers another code's is a dirty tree
        or a component at two versions."""
        commits, dirty_stages, versions = set(), set(), {}
        for rid in ids:
            r = self.get(rid)
            if r is None:
                continue
            commit = str(r.get("git_commit") or "unknown")
            commits.add(commit)
            if r.get("git_dirty"):
                dirty_stages.add(f"{r.get('stage') or rid.split('-', 1)[0]}@{commit[:7]}")
            for k, v in version_components(r.get("code_versions")).items():
                versions.setdefault(k, set()).add(v)
        return {"git_commits": ",".join(sorted(commits)), "git_dirty": bool(dirty_stages),
                "git_dirty_stages": ",".join(sorted(dirty_stages)),
                "code_versions": json.dumps({k: sorted(v) for k, v in sorted(versions.items())})}


def version_components(versions: dict | None) -> dict[str, int]:
    """A record's ``code_versions`` flattened to component -> version: ``task <name>``,
    ``runner <name>``, ``demo schema`` (empty for a record made before versions were)."""
    out: dict[str, int] = {}
    for t, v in ((versions or {}).get("tasks") or {}).items():
        out[f"task {t}"] = int(v)
    r = (versions or {}).get("runner")
    if r:
        out[f"runner {r['name']}"] = int(r["version"])
    if (versions or {}).get("demo_schema") is not None:
        out["demo schema"] = int(versions["demo_schema"])
    return out
