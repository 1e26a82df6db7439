"""What a running sweep shows: the progress line on stderr and ``status.json`` in the run folder.

``harness/sweep/execute.py`` runs the stages and, once a second, hands ``Progress.render`` a
``Snapshot`` of its state (taken under its lock); each finished stage's record goes to
``Progress.stage_finished``, which keeps the work the ETA is measured from. Nothing here submits,
waits on or records a stage.

What the line says::

    [table1] cells 3 done, 2 running, 0 failed, 19 queued, 4 skipped | demos 4/4 train 7/24
    (2 running at step 870/2000, 15 waiting for a CPU) select 3/12 ... | 12m elapsed, ETA 1h05m

- a stage is *running* while it is on a worker and *waiting for a CPU* while Ray queues it: a
  training whose log was written since it was submitted runs; of the rest, Ray mostly starts the
  submitted stages in submission order, so the oldest that fit in the free CPUs run
  (``running_on_workers``);
- a running training's step is read from its log (``methods.runner.logged_step``);
- the ETA is harness/sweep/eta.py's model over the stages finished this session, the running stages'
  time on workers so far (a running training: its steps to go at the rate its log shows) and, for
  a kind and method that has not finished a stage yet, the seconds that earlier runs' records
  predict (harness/sweep/cost.py).
"""
from __future__ import annotations

import json
import os
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from harness.sweep.eta import Estimate, Measured, Unfinished, estimate, running_on_workers, steps_left_s
from harness.sweep.plan import Plan, cell_status
from harness.sweep.store import Store
from harness.cli.text import fmt_duration
from tasks.atomic import atomic_write

if TYPE_CHECKING:
    from harness.sweep.cost import Rates

# the resources (spec.resources.<kind>) each planned stage kind holds; a selection's are its evaluations'
RESOURCE_OF = {"demos": "demos", "detector": "train", "train": "train", "select": "select", "shard": "test", "test": "test"}


@dataclass
class Snapshot:
    """A running sweep's state at one instant."""
    running: dict[str, dict]            # sid -> {"kind", "cell", "since", "attempt", "cpus"}
    done: set[str]                      # recorded stage ids (this session's and earlier ones)
    failed: dict[str, str]              # sid -> error, failed this session
    cell_state: dict[str, str]          # cell id -> running / done / failed / stopped
    ran: set[str] = field(default_factory=set)   # stage ids executed this session


class Progress:
    def __init__(self, plan: Plan, store: Store, *, session: str, t0: float, show: bool = True,
                 done: set[str] | None = None, rates: Rates | None = None):
        self.plan, self.store, self.spec = plan, store, plan.spec
        self.session, self.t0, self.show = session, t0, show
        self.cpus = 1.0                                   # the cluster's CPUs (the sweep asks Ray)
        self.lock = threading.Lock()
        self.stage_meta = plan.stages()
        # sharded test stages: driver-side merges, whose work is their shards' (not counted in the ETA)
        self.merges = {t.id for c in plan.runnable for t in c.test_stages if t.shards}
        # a planned stage's method for the ETA: its first cell's (a shared demos stage has several)
        labels = {c.id: c.label for c in plan.runnable}
        self.stage_method = {sid: labels[m["cells"][0]] for sid, m in self.stage_meta.items()}
        # a train stage's policy and step count, for "at step 870/2000"
        self.train_of = {t.id: (t.policy, int(c.config.get("steps") or 0))
                         for c in plan.runnable for t in c.train_stages}
        # each stage's prior: the work earlier runs' records predict for it (harness/sweep/cost.py)
        from harness.sweep.cost import measured_rates, record_dirs, resumed_steps, stage_seconds
        done = store.done_ids() if done is None else done   # the Sweep passes the set it has listed
        rates = measured_rates(record_dirs(store.root)) if rates is None else rates
        self.prior_s = {sid: st.seconds for sid, st in
                        stage_seconds(plan, done, rates, resumed_steps(plan, done, store.root)).items()}
        # the ETA's data: the work of the stages finished this session, what the running selections'
        # evaluations have done, when each running stage was first seen on a worker
        self.measured: list[Measured] = []
        self.work_s: dict[str, float] = {}
        self.select_done_s: dict[str, float] = {}         # cell id -> its finished validation evaluations' work
        self.on_worker_since: dict[str, float] = {}
        self.first_step: dict[str, tuple[float, int]] = {}   # a running training's first (time, step) seen
        self._last_render = 0.0
        self._last_line = ""

    # -------------------- what finished stages measured
    def stage_finished(self, sid: str, kind: str, cell_id: str, rec: dict) -> None:
        """A stage's record was written: its work counts towards the ETA of the stages like it."""
        work = self._work_s(kind, rec)
        with self.lock:
            self.work_s[sid] = work
            if kind == "eval":
                self.select_done_s[cell_id] = self.select_done_s.get(cell_id, 0.0) + work
            if sid in self.stage_meta and sid not in self.merges:
                self.measured.append(Measured(kind, self.stage_method[sid], work))

    def _work_s(self, kind: str, rec: dict) -> float:
        """How long a finished stage ran on workers: its worker's ``wall_s``; a selection's, the sum
        of its validation evaluations' (it only waits for them on the driver)."""
        if kind != "select":
            return float(rec.get("wall_s") or 0.0)
        total = 0.0
        for e in rec.get("evaluations", []):
            for eid in e.get("records", []):
                w = self.work_s.get(eid)
                if w is None:             # an evaluation recorded by an earlier session
                    w = float((self.store.get(eid) or {}).get("wall_s") or 0.0)
                total += w
        return total

    # -------------------- what runs now
    def _on_workers(self, running: dict[str, dict]) -> set[str]:
        """The submitted worker stages that run now: the trainings whose log was written since
        they were submitted, then the oldest that fit in the CPUs."""
        queue = sorted((r["since"], sid, r.get("cpus", 0.0)) for sid, r in running.items() if r.get("cpus", 0.0) > 0)
        started = {sid for _, sid, _ in queue if self._log_written_since(sid, running[sid]["since"])}
        return set(running_on_workers([(sid, cpus) for _, sid, cpus in queue], self.cpus, started))

    def _log_written_since(self, sid: str, since: float) -> bool:
        """Whether a training stage's log was written after ``since`` (so it is on a worker)."""
        from methods.runner import train_log
        if sid not in self.train_of:
            return False
        path = train_log(self.store.path("checkpoints", sid), self.train_of[sid][0])
        try:
            return path is not None and os.path.getmtime(path) >= since
        except OSError:
            return False

    def live(self, snap: Snapshot) -> dict[str, dict]:
        """The submitted, unfinished stages: whether each is on a worker now or waits for CPUs, and
        for a training on a worker the step its log has reached."""
        from methods.runner import logged_step
        running = {sid: dict(r) for sid, r in snap.running.items()}
        on = self._on_workers(running)
        for sid, r in running.items():
            r["on_worker"] = r.get("cpus", 0.0) <= 0 or sid in on
            if r["kind"] == "train" and r["on_worker"] and sid in self.train_of:
                policy, steps = self.train_of[sid]
                step = logged_step(self.store.path("checkpoints", sid), policy)
                if step is not None:
                    r.update(step=step, steps=steps)
        return running

    def counts(self, snap: Snapshot, live: dict[str, dict]) -> dict:
        """Cells by state, and per stage kind: total, done, running, waiting, failed, steps."""
        running, done, failed = set(snap.running), snap.done, set(snap.failed)
        cells = {"done": 0, "running": 0, "failed": 0, "queued": 0, "skipped": len(self.plan.skipped)}
        for c in self.plan.runnable:
            st = snap.cell_state.get(c.id)
            if st in ("done", "failed"):
                cells[st] += 1
            else:
                s = cell_status(c, done, failed, running)
                cells["running" if st == "running" and s not in ("done", "failed") else s if s != "skipped" else "queued"] += 1
        stages: dict[str, dict] = {}
        for sid, m in self.stage_meta.items():
            k = stages.setdefault(m["kind"], {"total": 0, "done": 0, "running": 0, "waiting": 0, "failed": 0,
                                              "steps": []})
            k["total"] += 1
            k["done"] += sid in done
            on_worker = sid in running and live.get(sid, {}).get("on_worker", True)
            k["running"] += on_worker
            k["waiting"] += sid in running and not on_worker
            k["failed"] += sid in failed and sid not in done
            if on_worker and "step" in live.get(sid, {}):
                k["steps"].append(f"{live[sid]['step']}/{live[sid]['steps']}")
        return {"cells": cells, "stages": stages,
                "evals_running": sum(1 for s in running if s.startswith("eval-")),
                "evals_done_session": sum(1 for s in snap.ran if s.startswith("eval-"))}

    def training_left_s(self, sid: str, r: dict, now: float) -> float | None:
        """A running training's seconds to go at the rate its log has shown since it was first
        seen; a log that went back (a resumed training trims the steps after its resume file)
        starts the count again."""
        if "step" not in r:
            return None
        first = self.first_step.get(sid)
        if first is None or r["step"] < first[1]:
            first = self.first_step[sid] = (now, r["step"])
        return steps_left_s(first, (now, r["step"]), r["steps"])

    def eta(self, snap: Snapshot, live: dict[str, dict] | None = None) -> Estimate:
        """The time the unfinished planned stages still need (harness/sweep/eta.py's model); ``live``
        (``Progress.live``) brings the running trainings' steps."""
        live = live or {}
        now = time.time()
        finished = snap.done | set(snap.failed)
        with self.lock:
            measured = list(self.measured)
            select_done = dict(self.select_done_s)
            for sid in self._on_workers(snap.running):   # note when each running stage started
                self.on_worker_since.setdefault(sid, now)
            self.on_worker_since = {sid: t for sid, t in self.on_worker_since.items() if sid in snap.running}
            since = dict(self.on_worker_since)
            left = {sid: self.training_left_s(sid, r, now) for sid, r in live.items() if r["kind"] == "train"}
            self.first_step = {sid: v for sid, v in self.first_step.items() if sid in snap.running}
        ended = {cid for cid, st in snap.cell_state.items() if st in ("failed", "stopped")}
        unfinished = []
        for sid, meta in self.stage_meta.items():
            if sid in finished or sid in self.merges or all(c in ended for c in meta["cells"]):
                continue
            kind = meta["kind"]
            if kind == "select":
                ran = select_done.get(meta["cells"][0], 0.0) if sid in snap.running else 0.0
            else:
                ran = now - since[sid] if sid in since else 0.0
            cpus = getattr(self.spec.resources, RESOURCE_OF[kind]).cpus
            unfinished.append(Unfinished(kind, self.stage_method[sid], cpus, ran, self.prior_s.get(sid),
                                         left.get(sid)))
        return estimate(measured, unfinished, self.cpus)

    # -------------------- the line and status.json
    def render(self, snap: Snapshot, final: bool = False) -> None:
        live = self.live(snap)
        c = self.counts(snap, live)
        eta = self.eta(snap, live)
        el = time.time() - self.t0
        line = status_line(self.spec.name, c, el, None if final else eta)
        status = {"name": self.spec.name, "pid": os.getpid(), "session": self.session, "updated": time.time(),
                  "started": self.t0, "elapsed_s": el, "eta_s": eta.seconds, "eta_at_least_s": eta.at_least_s,
                  "eta": eta.text(), "eta_unmeasured": [f"{k} of {m}" for k, m in eta.unmeasured], "final": final, **c,
                  "running": [{"id": s, **{k: v for k, v in r.items() if k != "ref"}} for s, r in live.items()],
                  "failed": dict(snap.failed)}
        atomic_write(self.store.path("status.json"), json.dumps(status, default=str))
        if self.show:
            self._print(line, final)

    def _print(self, line: str, final: bool) -> None:
        """On a terminal, one line rewritten in place; in a log, a line when the counts change
        (at most one every 2 s) and at least one every 30 s."""
        now = time.time()
        if sys.stderr.isatty():
            sys.stderr.write("\r\033[K" + line[: os.get_terminal_size(2).columns - 1] + ("\n" if final else ""))
            sys.stderr.flush()
        elif final or (line.split(" | ")[:-1] != self._last_line.split(" | ")[:-1] and now - self._last_render > 2) \
                or now - self._last_render > 30:
            print(line, file=sys.stderr, flush=True)
            self._last_render = now
        self._last_line = line


def status_line(name: str, c: dict, elapsed_s: float, eta: Estimate | None) -> str:
    """The progress line of ``counts``; the final line (``eta`` None) has no ETA."""
    cl = c["cells"]
    stages = " ".join(f"{k} {v['done']}/{v['total']}" + stage_activity(v) +
                      (f" [{v['failed']} failed]" if v["failed"] else "")
                      for k, v in c["stages"].items())
    return (f"[{name}] cells {cl['done']} done, {cl['running']} running, {cl['failed']} failed, "
            f"{cl['queued']} queued, {cl['skipped']} skipped | {stages}"
            + (f" | evals in flight {c['evals_running']}" if c["evals_running"] else "")
            + f" | {fmt_duration(elapsed_s)} elapsed" + ("" if eta is None else f", {eta.text()}"))


def stage_activity(v: dict) -> str:
    """" (1 running at step 870/2000, 1 waiting for a CPU)" for a stage kind's counts; "" idle."""
    parts = []
    if v["running"]:
        steps = v.get("steps") or []
        parts.append(f"{v['running']} running" + (f" at step {', '.join(steps)}" if steps else ""))
    if v.get("waiting"):
        parts.append(f"{v['waiting']} waiting for a CPU")
    return f" ({', '.join(parts)})" if parts else ""
