"""What a run folder's measurement cost: the CPU-hours its planned stages spent, beside the
estimate each stage's record kept of what it would cost (``estimate_s``: the sweep's cost model,
harness/sweep/cost.py, from the rates measured before the stage ran), and the cells and seeds
measured.

Counted once per stage id over the plan's cells (a demo set shared by several cells is one
stage): demos, detector, train, select and test records. A stage's CPU-seconds are its worker-
seconds times the CPUs its kind had (the record's ``cpus``; for records from before it was kept,
the folder's ``spec.yaml`` resources). A training's worker-seconds are its ``wall_s`` plus, for a
resumed one, the earlier segments' ``resumed_wall_s`` (a training resumed before the resume files
kept that time counts its last segment only, and is counted as such); a selection's are its
validation evaluations' (the records its ``evaluations`` name, each counted once in the folder); a sharded test's ``wall_s`` is
already the sum of its shards'. Stages whose records hold no estimate (recorded before estimates
were kept, or whose rate no earlier record measured) are spent but not estimated, and said so.
"""
from __future__ import annotations

import re
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from .records import RunRecords
from .runfolder import plan_cells

KINDS = ("demos", "detector", "train", "select", "test")
RESOURCE_OF = {"demos": "demos", "detector": "train", "train": "train", "select": "select", "test": "test"}


@dataclass
class Compute:
    cells_planned: int = 0
    cells_measured: int = 0
    seeds: dict[str, int] = field(default_factory=dict)        # measured cell without its seed -> seeds
    spent_h: dict[str, float] = field(default_factory=lambda: defaultdict(float))
    estimated_h: float = 0.0              # over the stages that recorded an estimate
    estimated_spent_h: float = 0.0        # what those same stages spent
    stages: int = 0
    without_estimate: int = 0
    last_segment_only: int = 0            # resumed trainings whose earlier segments' time is unknown

    @property
    def total_h(self) -> float:
        return sum(self.spent_h.values())

    def sentence(self) -> str:
        if not self.stages:
            return ""
        counts = sorted(set(self.seeds.values()))
        seeds = ("-" if not counts else f"{counts[0]} seed{'s' if counts[0] != 1 else ''} each" if len(counts) == 1
                 else f"{counts[0]}-{counts[-1]} seeds a cell")
        parts = ", ".join(f"{k} {self.spent_h[k]:.2f}" for k in KINDS if self.spent_h.get(k))
        text = (f"Compute: {self.cells_measured} of {self.cells_planned} planned cells measured ({seeds}); their "
                f"{self.stages} stages spent {self.total_h:.2f} CPU-hours ({parts})")
        n_est = self.stages - self.without_estimate
        if n_est:
            text += (f"; the {n_est} that recorded an estimate before they ran were estimated at "
                     f"{self.estimated_h:.2f} and spent {self.estimated_spent_h:.2f}")
        if self.without_estimate == self.stages:
            text += "; none recorded an estimate (they ran before records kept one, or at rates not yet measured)"
        elif self.without_estimate:
            text += (f"; {self.without_estimate} recorded no estimate (run before records kept one, or at a rate "
                     f"no earlier record had measured)")
        if self.last_segment_only:
            text += (f"; {self.last_segment_only} resumed training{'s' if self.last_segment_only != 1 else ''} "
                     f"count{'s' if self.last_segment_only == 1 else ''} only the last segment")
        return text + " (`reports/compute.py`)."


def _spec_cpus(run_dir: Path) -> dict[str, float]:
    try:
        res = (yaml.safe_load((run_dir / "spec.yaml").read_text()) or {}).get("resources") or {}
    except (OSError, yaml.YAMLError):
        res = {}
    return {k: float((res.get(k) or {}).get("cpus", 1.0)) for k in ("demos", "train", "select", "test")}


def _worker_s(kind: str, rec: dict, records: RunRecords, counted: set[str]) -> tuple[float, bool]:
    """(worker-seconds, whether earlier segments of a resumed training are missing); a validation
    evaluation that several selections share (strategies over the same trainings) counts once."""
    if kind == "select":
        total = 0.0
        for e in rec.get("evaluations") or []:
            for eid in e.get("records") or []:
                if eid not in counted:
                    counted.add(eid)
                    total += float((records.get(eid) or {}).get("wall_s") or 0.0)
        return total, False
    wall = float(rec.get("wall_s") or 0.0)
    if kind == "train":
        resumed = (rec.get("training") or {}).get("resumed_at")
        if "resumed_wall_s" in rec:
            return wall + float(rec["resumed_wall_s"]), False
        return wall, bool(resumed)
    return wall, False


def compute(run_dir: Path | str) -> Compute:
    run_dir = Path(run_dir)
    out = Compute()
    records = RunRecords(run_dir)
    cpus_of = _spec_cpus(run_dir)
    seen: set[str] = set()
    evaluations: set[str] = set()
    for cell in plan_cells(run_dir).values():
        if not cell.get("available", True):
            continue
        out.cells_planned += 1
        stages = cell.get("stages") or []
        # a stage is done when its record is here (plan.json's flags are as of the sweep's start)
        tests = [s for s in stages if s.get("kind") == "test"]
        if tests and all(records.has(s["id"]) for s in tests):
            out.cells_measured += 1
            base = re.sub(r"/s\d+(?=/|$)", "", cell["id"])       # the cell less its seed
            out.seeds[base] = out.seeds.get(base, 0) + 1
        for s in stages:
            kind, sid = s.get("kind"), s.get("id")
            if kind not in KINDS or sid in seen:
                continue
            rec = records.get(sid)
            if rec is None:
                continue
            seen.add(sid)
            worker_s, partial = _worker_s(kind, rec, records, evaluations)
            cpus = float(rec.get("cpus", cpus_of[RESOURCE_OF[kind]]))
            hours = worker_s * cpus / 3600.0
            out.stages += 1
            out.spent_h[kind] += hours
            out.last_segment_only += partial
            if rec.get("estimate_s") is None:
                out.without_estimate += 1
            else:
                out.estimated_h += float(rec["estimate_s"]) * cpus / 3600.0
                out.estimated_spent_h += hours
    out.spent_h = dict(out.spent_h)
    return out
