"""The results store of a run folder.

::

    RUN/spec.yaml                 the resolved spec (profile and overrides applied)
    RUN/plan.json                 the cells and their stage ids
    RUN/records/<stage id>.json   one record per finished stage or evaluation (atomic: temp + rename);
                                  a sharded evaluation's shards too (``shard-<evaluation id>-<start>-<stop>``,
                                  ``stage: shard``), beside the merged record under the evaluation's id
    RUN/failures/<stage id>.json  the last failure of a stage (removed when it later succeeds)
    RUN/datasets/<task>-v<N>/     demos (HDF5) of task version N, shared by the cells
    RUN/checkpoints/<train id>/   checkpoints of one train stage (these two under the same paths in
                                  ``--storage``'s filesystem instead where one is given: storage.py)
    RUN/results/results.parquet   test rows in the reports' schema (rebuilt from the records)
    RUN/results/checkpoints.parquet   validation success per checkpoint (the selection curves)
    RUN/results/evaluations.parquet   every evaluation of every selection (the strategies' cost)
    RUN/storage.json              where the stage files are when not here (``--storage``), for a rerun
    RUN/status.json               the live progress of a running sweep
    RUN/.lock                     held (flock) by the driver of a running sweep

A record exists only complete; a stage is done exactly when its record exists. Records are
written by the driver only, so a worker that outlives a killed driver cannot add or change one.
Each carries its provenance: the code versions its id was made from (``code_versions``), the
runner's resolved ``config`` and ``tags()``, the git commit and whether the tree was dirty
(``git_dirty``), package versions. A train record also names what the training produced: each
checkpoint's ``sha256`` (of the file's bytes) and ``last_losses``, the last row of the runner's
CSV training log (``train_log``; every column); the select, validation and test records carry the
digests in the checkpoints they name, checked against the files by the worker that loaded them.
A worker stage's record also names where it ran: the Ray node (``node``), its GPU slots (``gpus``),
when the worker held them (``ran``), what it moved through a storage (``storage``) and the
machine's CPU model, kernel flags and torch threads (``machine``: what can move a stage's floats).
The results tables' schema is reports/schema.py, the records' read side reports/records.py (the
reports read a run folder without the harness).
"""
from __future__ import annotations

import fcntl
import io
import json
import os
import sys
import time
from typing import Any

from tasks.atomic import TMP_PREFIX, atomic_write
from harness.sweep.provenance import provenance
from harness.sweep.schema import failures_json, waypoint_miss_json
from reports.records import RunRecords
from reports.schema import CHECKPOINT_COLUMNS, EVALUATION_COLUMNS, RECORD_VERSION, RESULTS_COLUMNS, SCHEMA_VERSION


class Store(RunRecords):
    """The run folder's records, written (the read side, shared with the reports, is
    ``reports.records.RunRecords``), its failures, lock, summary and results tables."""

    def __init__(self, run_dir: str):
        super().__init__(run_dir)
        self.failures_dir = os.path.join(self.root, "failures")
        self._lock_fd: int | None = None

    # ------------------------------------------------------------ paths
    def path(self, *parts: str) -> str:
        return os.path.join(self.root, *parts)

    def rel(self, path: str) -> str:
        return os.path.relpath(path, self.root)

    def portable(self, obj):
        """``obj`` with every path inside the run folder made relative to it (the folder itself is
        "."), so a written summary names no path of the machine it ran on and survives a move."""
        if isinstance(obj, dict):
            return {k: self.portable(v) for k, v in obj.items()}
        if isinstance(obj, (list, tuple)):
            return [self.portable(v) for v in obj]
        if isinstance(obj, str):
            for prefix in ("", "journal:", "sqlite:///"):
                if obj.startswith(prefix + self.root) and obj[len(prefix + self.root):][:1] in ("", os.sep):
                    return prefix + (self.rel(obj[len(prefix):]) if obj != prefix + self.root else ".")
        return obj

    def write_summary(self, summary: dict) -> None:
        atomic_write(self.path("summary.json"), json.dumps(self.portable(summary), indent=1, default=str))

    # ------------------------------------------------------------ lock
    def lock(self) -> None:
        """One driver per run folder; the lock dies with the process (SIGKILL included)."""
        os.makedirs(self.root, exist_ok=True)
        fd = os.open(self.path(".lock"), os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            pid = self.lock_holder()
            from harness.cli.errors import InputError
            raise InputError(f"{self.root}: a sweep is already running in this folder (pid {pid})") from None
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        self._lock_fd = fd

    def lock_holder(self) -> int | None:
        """The pid of the driver holding the lock, or None when no sweep runs here."""
        p = self.path(".lock")
        if not os.path.exists(p):
            return None
        fd = os.open(p, os.O_RDONLY)
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
            fcntl.flock(fd, fcntl.LOCK_UN)
            return None
        except BlockingIOError:
            try:
                return int(open(p).read().strip() or 0) or None
            except (OSError, ValueError):
                return -1
        finally:
            os.close(fd)

    def unlock(self) -> None:
        if self._lock_fd is not None:
            fcntl.flock(self._lock_fd, fcntl.LOCK_UN)
            os.close(self._lock_fd)
            self._lock_fd = None

    def clean_partials(self) -> int:
        """Removes temporaries a killed run left (only ever called with the lock held)."""
        n = 0
        for d, _, files in os.walk(self.root):
            if "ray_tmp" in d:
                continue
            for f in files:
                if f.startswith((TMP_PREFIX, ".partial_", ".ckpt_")):
                    try:
                        os.remove(os.path.join(d, f))
                        n += 1
                    except OSError:
                        pass
        return n

    # ------------------------------------------------------------ records
    def put(self, sid: str, record: dict[str, Any]) -> dict:
        rec = {"record_version": RECORD_VERSION, "id": sid, **record, **provenance(),
               "written_at": time.time()}
        atomic_write(self.record_path(sid), json.dumps(rec, sort_keys=True, default=str))
        f = os.path.join(self.failures_dir, sid + ".json")
        if os.path.exists(f):
            os.remove(f)
        return rec

    def fail(self, sid: str, info: dict) -> None:
        atomic_write(os.path.join(self.failures_dir, sid + ".json"),
                     json.dumps({"id": sid, **info, "failed_at": time.time()}, default=str))

    def failed(self) -> dict[str, dict]:
        out = {}
        if os.path.isdir(self.failures_dir):
            for f in sorted(os.listdir(self.failures_dir)):
                if f.endswith(".json") and not f.startswith("."):
                    sid = f[:-5]
                    try:
                        with open(os.path.join(self.failures_dir, f)) as fh:
                            rec = json.load(fh)
                        if not isinstance(rec, dict):
                            raise ValueError(f"a JSON {type(rec).__name__}, not an object")
                    except (OSError, ValueError) as e:   # a failure never vanishes
                        rec = {"id": sid, "error": f"unreadable failure record: {self.rel(os.path.join(self.failures_dir, f))}: "
                                                   f"{type(e).__name__}: {e}", "unreadable": True}
                    out[sid] = rec
        return out

    # ------------------------------------------------------------ results tables
    def cell_record_ids(self, cell) -> list[str]:
        """Every record a cell's results come from: its stages, its shards, its selection's
        validation evaluations (and their shards)."""
        return self.record_ids(cell.stage_ids(), cell.select_stage.id if cell.select_stage else None)

    def cell_provenance(self, cell) -> dict:
        """:meth:`records_provenance` of a cell's records (:meth:`cell_record_ids`)."""
        return self.records_provenance(self.cell_record_ids(cell))

    # ------------------------------------------------------------ results tables
    def rebuild(self, plan) -> dict[str, int]:
        """results.parquet (+ checkpoints.parquet, evaluations.parquet) from the records and the plan
        (columns: reports/schema.py)."""
        import pandas as pd
        rows, curves, evals = [], [], []
        for c in plan.runnable:
            prov = None
            for t in c.test_stages:
                r = self.get(t.id)
                if r is None:
                    continue
                per = r["episodes"]
                sel = self.get(c.select_stage.id) if c.select_stage else None
                prov = prov or self.cell_provenance(c)
                tags = r.get("tags", c.tags) or {}
                rows.append({
                    "schema_version": SCHEMA_VERSION, "table": c.table, "method": c.label, "task": t.task,
                    "demos": int(c.demos), "variant": c.variant, "seed": int(c.seed),
                    "success": 100.0 * sum(p["success"] for p in per) / len(per),
                    "detector": str(tags.get("detector", "") or ""), "n_seeds_asked": int(c.n_seeds_asked),
                    "split": "test", "cell": c.id, "runner": c.method, "episodes": len(per),
                    "tasks_trained": "+".join(c.tasks), "profile": c.profile, "config_hash": c.config_hash,
                    "strategy": c.strategy if c.policies else "", "record": t.id,
                    "checkpoints": json.dumps(r.get("checkpoints") or {}, sort_keys=True),
                    "selection_evaluations": int(sel["evaluations_requested"]) if sel else 0,
                    "val_score": 100.0 * float(sel["best_score"]) if sel and sel.get("best_score") is not None
                    else float("nan"),
                    "git_commit": str(r.get("git_commit", "") or ""), **prov,
                    "tags": json.dumps(tags, sort_keys=True, default=str),
                    "failures": failures_json(per), "waypoint_miss": waypoint_miss_json(per),
                    "sim": c.variation["test_sim"], "train_sim": c.variation["sim"],
                    "method_label": c.method_label, "trains": bool(c.policies),
                })
            if c.select_stage:
                sel = self.get(c.select_stage.id)
                if sel is None:
                    continue
                latest = {p: max(s["step"] for s in sel["checkpoints"][p]) for p in c.policies}
                for e in sel["evaluations"]:
                    steps = {p: e["candidate"][p]["step"] for p in c.policies}
                    evals.append({"cell": c.id, "method": c.label, "strategy": c.strategy, "phase": e.get("phase", ""),
                                  "candidate": json.dumps(steps, sort_keys=True), "success": 100.0 * e["score"],
                                  "records": ",".join(e["records"]), **{f"{p}_step": s for p, s in steps.items()}})
                # the selection curves: per policy, the evaluations that vary only that policy
                # (coordinate: its phase's slice, with the shared pair; full_grid: the others at latest)
                allsteps = [{p: e["candidate"][p]["step"] for p in c.policies} for e in sel["evaluations"]]
                for p in c.policies:
                    own = [st for st, e in zip(allsteps, sel["evaluations"]) if e.get("phase") == p]
                    fixed = {q: (own[0][q] if own else latest[q]) for q in c.policies if q != p}
                    for st, e in zip(allsteps, sel["evaluations"]):
                        if all(st[q] == v for q, v in fixed.items()):
                            curves.append({"cell": c.id, "policy": p, "checkpoint_step": int(st[p]),
                                           "success": 100.0 * e["score"], "strategy": c.strategy,
                                           "method": c.label, "demos": c.demos, "seed": c.seed})
        os.makedirs(self.path("results"), exist_ok=True)
        for name, data, c0 in (("results", rows, list(RESULTS_COLUMNS) + ["split"]),
                               ("checkpoints", curves, list(CHECKPOINT_COLUMNS)),
                               ("evaluations", evals, list(EVALUATION_COLUMNS))):
            df = pd.DataFrame(data) if data else pd.DataFrame(columns=c0)
            if name == "checkpoints" and df.empty:
                df = df.astype({"checkpoint_step": "int64", "success": "float64"})
            if name == "results" and df.empty:
                df = df.astype({"schema_version": "int64", "demos": "int64", "seed": "int64", "success": "float64",
                                "n_seeds_asked": "int64"})
            buf = io.BytesIO()
            df.to_parquet(buf, index=False)
            atomic_write(self.path("results", f"{name}.parquet"), buf.getvalue())
        return {"results": len(rows), "checkpoints": len(curves), "evaluations": len(evals)}


def record_equal_view(rec: dict) -> dict:
    """The parts of a record that must not depend on timing or on interruptions."""
    drop = {"wall_s", "stage_s", "written_at", "session", "started_at", "attempts", "pid", "host", "node", "gpus", "ran", "storage", "machine",
            "per_episode_wall", "render_s", "train_s", "trained_steps", "resumed_at",   # a detector's timings, resumes
            "resumed_wall_s", "estimate_s", "cpus"}   # what a stage cost and was expected to
    out = {k: v for k, v in rec.items() if k not in drop}
    if isinstance(out.get("last_losses"), dict):         # a training log's own timing column
        out["last_losses"] = {k: v for k, v in out["last_losses"].items() if k not in drop}
    if "episodes" in out:
        out["episodes"] = [{k: v for k, v in e.items() if k != "wall_s"} for e in out["episodes"]]
    return out


def stages_to_redo(cell, store: Store, exists=None) -> set[str]:
    """The cell's demos and train stages that are recorded but whose files the run folder (or the
    storage: ``exists`` of a run-folder-relative path) lacks,
    where a stage still to run needs those files: a folder seeded with records only (a clone's
    ``results/<sweep>/records``) has neither demos nor checkpoints. Demos and training are
    seeded, so they run again to the same records. A finished cell (selection and tests
    recorded) needs neither; a training still to run needs its demos. A learned detector's file
    (a detector stage) is needed while an evaluation of the cell is still to run."""
    def files_missing(sid: str) -> bool:
        rec = store.get(sid)
        if rec is None:
            return False                          # not recorded: it runs anyway
        paths = ([rec["dataset"]] if "dataset" in rec else [rec["path"]] if rec.get("stage") == "detector"
                 else [c["path"] for c in rec.get("checkpoints", [])])
        return not all((exists or (lambda rel: os.path.exists(store.path(rel))))(p) for p in paths)

    if all(store.has(t.id) for t in cell.test_stages) and (cell.select_stage is None or store.has(cell.select_stage.id)):
        return set()
    detectors = {d.id for d in cell.detector_stages if files_missing(d.id)}
    if not cell.policies:
        return detectors
    redo = detectors | {t.id for t in cell.train_stages if files_missing(t.id)}
    if redo or not all(store.has(t.id) for t in cell.train_stages):     # some training will run
        redo |= {d.id for d in cell.demo_stages if files_missing(d.id)}
    return redo


def selection_cost(plan, store: Store) -> dict[str, dict]:
    """Per selection strategy: the cells whose selection finished and the validation evaluations
    those selections asked for."""
    cost: dict[str, dict] = {}
    for c in plan.runnable:
        r = store.get(c.select_stage.id) if c.select_stage else None
        if r:
            k = cost.setdefault(c.strategy, {"cells": 0, "evaluations": 0})
            k["cells"] += 1
            k["evaluations"] += r["evaluations_requested"]
    return cost


def eprint(*a) -> None:
    print(*a, file=sys.stderr, flush=True)
