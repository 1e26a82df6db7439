"""Running a sweep's plan on Ray, top to bottom.

``run_sweep`` locks the run folder, writes the resolved spec and the plan, starts Ray
(harness/sweep/cluster.py) and hands the plan to a ``Sweep``. ``Sweep.run`` gives each cell a thread
running ``Sweep.run_cell``: record the demos, train the policies, select their checkpoints on
validation episodes (harness/evaluation/select.py), test the chosen ones, each stage its record when one
exists. Then the results tables are rebuilt from the records (harness/sweep/store.py). Ctrl-C or SIGTERM
stops cleanly, a rerun resumes, a dead worker is retried. What the sweep shows while it runs (the
progress line, ``status.json``, the ETA) is harness/sweep/progress.py's; publishing a run's records
without running anything is harness/sweep/collect.py's.

Mechanics. The driver keeps one thread per cell in flight (at most ``max_cells``) and one per stage
in flight; these block in ``ray.get`` (no polling). ``run_cell`` builds each stage as a ``Stage``
(what runs, where, and how its output becomes its record) and ``submit`` hands back its future:
the record when one exists, else one execution shared by every cell that names the stage id (a
table of in-flight futures by stage id, behind a lock). ``_run`` executes it, on a worker
(``_on_worker``: Ray, a dead worker retried) or on the driver, then writes its record
(``_record``) or its failure (``_failure``). Workers compute and return; only the driver writes
records, so nothing a killed driver's workers do afterwards can add to or change the store. A
sharded evaluation (harness/sweep/plan.py) is a driver-side merge stage that waits on its shard stages.

What another driver asks of a ``Sweep`` (harness/tune/ runs its trials on one) is public: the
stage submitters (``demos``, ``train``, ``evaluation``, ``selection``) and ``wait``;
``submitted``, ``cancel`` and ``forget`` of a stage id; ``snapshot``; and the stop both drivers
share, ``stoppable`` (Ctrl-C, SIGTERM, an exception) with ``request_stop`` / ``stop_requested``.
The tables behind the lock and the stage pools are the class's own (underscored). The file is
longer than ~500 lines because those tables are shared by every part of the class under one
lock: split across modules, the lock's users would be too.
"""
from __future__ import annotations

import json
import signal
import sys
import threading
import time
import traceback
import uuid
from collections.abc import Callable
from contextlib import contextmanager
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures import wait as fwait
import dataclasses
from dataclasses import dataclass

from harness.evaluation import select as selection
from harness.sweep.cluster import check_cluster_fits, driving, start_ray, stage_task, worker_death_errors
from harness.sweep.plan import Cell, DemoStage, DetectorStage, Plan, TrainStage, eval_id, shards, skipped_reasons
from harness.sweep.progress import Progress, Snapshot
from harness.sweep.schema import failure_counts
from harness.sweep.storage import StageFiles, Storage
from harness.sweep.store import Store, selection_cost, stages_to_redo
from tasks.atomic import atomic_write


NODES_EVERY_S = 5.0     # how often a running sweep looks at the cluster's nodes (one may have left)
STALLS_EVERY_S = 5.0    # ... and at its stages' progress (one may have hung)


class Stopped(Exception):
    """The sweep was asked to stop (Ctrl-C, SIGTERM)."""


class StageFailed(Exception):
    def __init__(self, sid: str, error: str):
        super().__init__(f"{sid}: {error}")
        self.sid, self.error = sid, error


@dataclass(frozen=True)
class Stage:
    """One planned stage to run: where it runs, and how its output becomes its record.

    A worker stage names its task (harness/sweep/stages.py: demos, train, eval) and the task's
    arguments; a driver-side stage (a selection, a sharded evaluation's merge) names a function
    instead, and a merge runs in its own thread pool so it never holds the threads its shards need.
    """
    sid: str
    kind: str                              # the record's stage: demos, train, eval, shard, test, select
    cell: Cell
    resource: str                          # the spec.resources entry it holds (demos, train, select, test)
    to_record: Callable[[dict], dict]      # its output -> the record's body
    task: str | None = None                # a worker stage: the task ...
    kwargs: dict | None = None             # ... and its arguments
    compute: Callable[[], dict] | None = None   # a driver-side stage: what it computes
    merge: bool = False
    files: StageFiles | None = None        # a worker stage's files (through --storage)


def run_sweep(plan: Plan, run_dir: str, *, address: str | None = None, num_cpus: int | None = None,
              progress: bool = True, stop_after: int | None = None, time_limit_s: float | None = None,
              storage: str | None = None, storage_sync_s: float = 60.0) -> dict:
    """Locks the run folder, writes the resolved spec and plan, runs, rebuilds the results tables.
    ``time_limit_s``: stop as Ctrl-C does once the sweep has run that long. ``storage``: where the
    stage files live (harness/sweep/storage.py; None: the run folder), a training's copied back
    every ``storage_sync_s`` seconds while it runs."""
    from harness.sweep.plan import plan_json
    from harness.sweep.spec import spec_to_yaml
    import ray
    store = Store(run_dir)
    files = Storage(storage, store.root)
    with driving(store):
        store.clean_partials()
        start_ray(store, address, num_cpus)
        # a stage no node can run would wait forever: refused before anything is written (a
        # recorded stage whose files are gone runs again, so it counts as one still to run)
        done = store.done_ids()
        redo_by_cell = {c.id: stages_to_redo(c, store, files.exists) for c in plan.runnable}
        check_cluster_fits(plan, done - set().union(*redo_by_cell.values()), ray.nodes())
        atomic_write(store.path("spec.yaml"), spec_to_yaml(plan.spec))
        files.record()
        atomic_write(store.path("plan.json"), json.dumps(plan_json(plan, done, set(store.failed())),
                                                          indent=1, default=str))
        sweep = Sweep(plan, store, progress=progress, stop_after=stop_after, time_limit_s=time_limit_s,
                      storage=files, storage_sync_s=storage_sync_s, redo_by_cell=redo_by_cell)
        try:
            summary = sweep.run()
        finally:
            store.rebuild(plan)
        summary["results"] = store.path("results", "results.parquet")
        store.write_summary(summary)
        if sweep.unfit:              # the cluster lost the nodes a stage needs: one line, exit 2
            from harness.cli.errors import InputError
            raise InputError(sweep.unfit)
        return summary


class Sweep:
    def __init__(self, plan: Plan, store: Store, *, progress: bool = True, max_cells: int = 32,
                 stop_after: int | None = None, time_limit_s: float | None = None,
                 storage: Storage | None = None, storage_sync_s: float = 60.0,
                 redo_by_cell: dict[str, set[str]] | None = None):
        self.plan, self.store, self.spec = plan, store, plan.spec
        self.storage = storage or Storage(None, store.root)
        self.storage_sync_s = storage_sync_s
        self.max_cells = max_cells
        self.session = uuid.uuid4().hex[:10]
        self._lock = threading.Lock()          # guards the tables below
        self._futures: dict[str, Future] = {}   # sid -> its one execution, shared by the cells naming it
        # a stage that several cells name (a shared demo set) is recorded as the plan's first such
        # cell's, whichever cell's thread asks first: the records do not depend on thread timing
        by_id = {c.id: c for c in plan.runnable}
        self.owner: dict[str, Cell] = {sid: by_id[m["cells"][0]] for sid, m in plan.stages().items()}
        self._running: dict[str, dict] = {}     # sid -> {"kind", "cell", "since", "attempt", "ref", "cpus"}
        # recorded stages that run again for want of their files (stages_to_redo): decided once, for
        # every cell alike, so the first cell to ask runs the stage and the others share that run
        # (``redo_by_cell``: what run_sweep already found, so a storage's files are looked up once)
        self.redo: set[str] = set()
        for c in plan.runnable:
            found = redo_by_cell[c.id] if redo_by_cell is not None else stages_to_redo(c, store, self.storage.exists)
            for sid in sorted(found - self.redo):
                kind = ("the demos" if sid.startswith("demos-") else "the detector" if sid.startswith("detector-")
                        else "the policy")
                where = "the run folder" if self.storage.shared else "the storage"
                print(f"{c.id}: {sid} is recorded but its files are not in {where}: recording {kind} again",
                      file=sys.stderr, flush=True)
                self.redo.add(sid)
        self.done: set[str] = store.done_ids() - self.redo
        self.failed: dict[str, str] = {}
        self.ran: dict[str, float] = {}        # sid -> seconds, stages executed this session
        self.detector_files: dict[str, str] = {}   # detector stage id -> its file, run-folder-relative
        self.cell_state: dict[str, str] = {}
        self.cell_errors: dict[str, str] = {}
        self.stop = threading.Event()
        self.t0 = time.time()
        self._stage_pool = ThreadPoolExecutor(max_workers=512, thread_name_prefix="stage")
        self._merge_pool = ThreadPoolExecutor(max_workers=512, thread_name_prefix="merge")
        # what each stage still to run is expected to cost, from the rates measured before it ran
        # (harness/sweep/cost.py): its record keeps it beside what it did cost (estimate_s)
        from harness.sweep.cost import measured_rates, record_dirs, stage_estimates
        rates = measured_rates(record_dirs(store.root))
        self.estimate_s = stage_estimates(plan, self.done, rates)
        self.progress = Progress(plan, store, session=self.session, t0=self.t0, show=progress, done=self.done,
                                 rates=rates)
        self.stop_after = stop_after   # tests: stop after this many stages executed
        self.time_limit_s = time_limit_s
        self.time_limit_reached = False
        self.unfit: str | None = None            # why the cluster, after a node left, can run no more
        self._beats = None                       # the stages' progress listener (harness/heartbeat.py)
        self._stalled: dict[str, float] = {}     # sid -> seconds without progress when it was cancelled
        self._stalls_checked = 0.0
        self._nodes: frozenset[str] | None = None
        self._nodes_checked = 0.0

    # -------------------- the sweep: one thread per cell
    def run(self) -> dict:
        import ray
        self.progress.cpus = max(1.0, float(ray.cluster_resources().get("CPU", 1)))
        cells = self.plan.runnable
        pool = ThreadPoolExecutor(max_workers=max(1, min(self.max_cells, len(cells))), thread_name_prefix="cell")
        futs = [pool.submit(self._cell_guard, c) for c in cells]
        with self.stoppable(pool):
            while True:
                pending = [f for f in futs if not f.done()]
                if not pending:
                    break
                fwait(pending, timeout=1.0)
                if self.stop.is_set() and self.stop_after is not None:
                    self.request_stop()
                if self.time_limit_s is not None and time.time() - self.t0 >= self.time_limit_s and not self.stop.is_set():
                    self.time_limit_reached = True
                    self.request_stop()
                self.check_nodes()
                self.check_stalls()
                self.render()
        self.render(final=True)
        return self.summary()

    def check_nodes(self, every_s: float = NODES_EVERY_S) -> None:
        """Every ``every_s``: when the cluster's alive nodes changed (one left), whether some node
        can still run each kind of stage left to run; where none can, the sweep stops (``unfit``
        says why) rather than wait for a node that may never come."""
        if self.stop.is_set() or time.time() - self._nodes_checked < every_s:
            return
        import ray
        from harness.cli.errors import InputError
        self._nodes_checked = time.time()
        try:
            nodes = ray.nodes()
        except Exception:   # noqa: BLE001 - the GCS is briefly unreachable: the next check tells
            return
        alive = frozenset(n["NodeID"] for n in nodes if n.get("Alive"))
        if alive == self._nodes:
            return
        left = self._nodes is not None and bool(self._nodes - alive)
        self._nodes = alive
        if not left:
            return
        with self._lock:
            done = set(self.done)
        try:
            check_cluster_fits(self.plan, done, nodes)
        except InputError as e:
            self.unfit = f"{e} after a node left the cluster; the finished stages are recorded: rerun to resume"
            self.request_stop()

    def beats(self):
        """The listener worker stages report their progress to: a Ray actor on the driver's node,
        made once (None when the spec sets no stall limit)."""
        if self.spec.stall_s is None:
            return None
        if self._beats is None:
            import ray
            from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

            from harness.heartbeat import Beats
            here = NodeAffinitySchedulingStrategy(node_id=ray.get_runtime_context().get_node_id(), soft=True)
            self._beats = ray.remote(Beats).options(num_cpus=0, scheduling_strategy=here).remote()
        return self._beats

    def check_stalls(self, every_s: float = STALLS_EVERY_S) -> None:
        """Every ``every_s``: a worker stage whose last report of progress is older than
        ``spec.stall_s`` is cancelled; ``_on_worker`` then retries it as a dead worker."""
        limit = self.spec.stall_s
        if limit is None or self._beats is None or self.stop.is_set() or time.time() - self._stalls_checked < every_s:
            return
        import ray
        self._stalls_checked = time.time()
        try:
            ages = ray.get(self._beats.ages.remote(), timeout=30)
        except Exception:   # noqa: BLE001 - the listener is briefly unreachable: the next check tells
            return
        with self._lock:
            running = [(sid, r["ref"], r["attempt"]) for sid, r in self._running.items() if r.get("ref") is not None]
        for sid, ref, attempt in running:
            age = ages.get(f"{sid}:{attempt}")       # None: not started on a worker yet (queued)
            if age is not None and age > limit and sid not in self._stalled:
                self._stalled[sid] = age
                try:
                    ray.cancel(ref, force=True)
                except Exception:   # noqa: BLE001 - finished meanwhile
                    self._stalled.pop(sid, None)

    def _cell_guard(self, cell: Cell) -> None:
        if self.stop.is_set():
            self.cell_state[cell.id] = "stopped"
            return
        self.run_cell(cell)

    # -------------------- the driver's side: stopping, and what harness/tune/ asks of a sweep
    @contextmanager
    def stoppable(self, *pools: ThreadPoolExecutor):
        """A driver's loop over this sweep (``run``'s over cells; harness/tune/driver.py's over
        trials): while it runs, Ctrl-C and SIGTERM stop the sweep cleanly (``request_stop``; a
        rerun resumes), where a signal can be caught (the main thread), and an exception leaving
        the loop stops it too. On the way out the previous handlers come back, then ``pools`` (the
        driver's own threads) and the sweep's stage threads are waited for."""
        old = {}
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                old[s] = signal.signal(s, self.request_stop)
        try:
            yield
        except BaseException:
            self.request_stop()              # the threads end before their pools are shut
            raise
        finally:
            for s, h in old.items():
                signal.signal(s, h)
            for pool in (*pools, self._merge_pool, self._stage_pool):
                pool.shutdown(wait=True)

    def request_stop(self, *_a) -> None:
        """Stops the sweep: no stage starts any more, and those on Ray are cancelled (their
        futures hold Stopped)."""
        if self.stop.is_set():
            return
        self.stop.set()
        import ray
        with self._lock:
            refs = [r["ref"] for r in self._running.values() if r.get("ref") is not None]
        for ref in refs:
            try:
                ray.cancel(ref, force=True)
            except Exception:   # noqa: BLE001 - already finished or gone
                pass

    def stop_requested(self) -> bool:
        return self.stop.is_set()

    def submitted(self, sid: str) -> bool:
        """Whether stage ``sid`` has an execution (or its record) this session, which a later
        ``submit`` of the same id shares."""
        with self._lock:
            return sid in self._futures

    def cancel(self, sid: str, wait_s: float = 10.0) -> bool:
        """Cancels stage ``sid``'s Ray task, its future then settled with Stopped; False when it
        finished first. A stage is on Ray a moment after its thread starts: this waits up to
        ``wait_s`` for it to get there."""
        import ray
        with self._lock:
            fut = self._futures.get(sid)
        deadline = time.time() + wait_s
        while fut is not None and not fut.done() and time.time() < deadline:
            with self._lock:
                ref = (self._running.get(sid) or {}).get("ref")
            if ref is not None:
                try:
                    ray.cancel(ref, force=True)
                    return True
                except Exception:   # noqa: BLE001 - finished meanwhile
                    return False
            time.sleep(0.05)
        return False

    def forget(self, sid: str) -> None:
        """Drops stage ``sid``'s execution if it ended without a record (cancelled or failed), so
        the next ``submit`` of that id runs it afresh; a running or recorded one stays."""
        with self._lock:
            fut = self._futures.get(sid)
            if fut is not None and fut.done() and fut.exception() is not None:
                del self._futures[sid]

    def summary(self) -> dict:
        failures = self.store.failed()
        failed_cells = {cid: err for cid, err in self.cell_errors.items()}
        reasons = skipped_reasons(self.plan)
        cost = selection_cost(self.plan, self.store)
        states = [self.cell_state.get(c.id, "stopped") for c in self.plan.runnable]
        return {"name": self.spec.name, "run_dir": self.store.root, "session": self.session,
                "stopped": self.stop.is_set() and self.stop_after is None,
                "cells": {"total": len(self.plan.cells), "done": states.count("done"), "failed": states.count("failed"),
                          "stopped": states.count("stopped"), "skipped": len(self.plan.skipped)},
                "stages_run": len(self.ran), "stages_reused": len(self.done) - len(self.ran),
                "failed_cells": failed_cells,
                "failed_stages": {sid: f.get("error") for sid, f in failures.items() if sid not in self.done},
                "skipped": reasons, "selection_cost": cost, "elapsed_s": time.time() - self.t0,
                "time_limit_reached": self.time_limit_reached}

    # -------------------- one cell: demos, training, selection, test
    def run_cell(self, cell: Cell) -> None:
        """One cell, top to bottom: record its demos, train its policies, select their checkpoints
        on validation episodes, test the chosen ones. Each stage is its record when one exists,
        else one run shared by every cell that names the same stage id."""
        self.cell_state[cell.id] = "running"
        try:
            chosen = None                              # a method that trains nothing tests as it is
            self.detectors(cell)
            if cell.policies:
                datasets = self.wait([self.demos(cell, d) for d in cell.demo_stages])
                paths = [self.store.path(r["dataset"]) for r in datasets]
                trained = self.wait([self.train(cell, t, paths) for t in cell.train_stages])
                checkpoints = {t.policy: r["checkpoints"] for t, r in zip(cell.train_stages, trained)}
                chosen = self.wait([self.selection(cell, checkpoints)])[0]["chosen"]
            self.wait([self.evaluation(t.id, "test", cell, t.task, "test", chosen, "test")
                       for t in cell.test_stages])
            self.cell_state[cell.id] = "done"
        except Stopped:
            self.cell_state[cell.id] = "stopped"
        except StageFailed as e:
            self.cell_state[cell.id] = "failed"
            self.cell_errors[cell.id] = str(e)
        except Exception as e:   # noqa: BLE001 - a harness bug must not stop the other cells
            self.cell_state[cell.id] = "failed"
            self.cell_errors[cell.id] = f"{type(e).__name__}: {e}"

    def demos(self, cell: Cell, d: DemoStage) -> Future:
        """Demo stage ``d``: the expert's recorded demonstrations, one HDF5 file."""
        def to_record(out: dict) -> dict:
            return {"dataset": self.store.rel(out["path"]), "spec": d.spec, "demos_recorded": out["episodes"],
                    "expert_retries": out["retries"], "seeds": {"demo_seed": d.spec["seed"]},
                    "arrays_sha256": out.get("arrays_sha256")}
        return self.submit(Stage(d.id, "demos", cell, "demos", to_record, task="demos",
                                 kwargs={"spec": d.spec, "out_dir": self.store.path(d.dir)},
                                 files=StageFiles(put=(d.dir,))))

    def detectors(self, cell: Cell) -> None:
        """The cell's detector stages, run (or read from their records), each file kept in
        ``detector_files`` for the trainings and evaluations that load it."""
        recs = self.wait([self.detector(cell, d) for d in cell.detector_stages])
        with self._lock:
            self.detector_files.update({d.id: rec["path"] for d, rec in zip(cell.detector_stages, recs)})

    def detector(self, cell: Cell, d: DetectorStage) -> Future:
        """Detector stage ``d``: the learned detector of one task, trained on the training split's
        renders (its file is what the cell's evaluations, and a training reading it, load)."""
        def to_record(out: dict) -> dict:
            t = out["training"]
            # what the training produced (the same on a rerun), then its timings and interruptions
            return {"task": d.task, "spec": d.spec, "path": self.store.rel(out["path"]), "sha256": out["sha256"],
                    "slots": list(d.slots), "seeds": {"detector_seed": d.spec["seed"]},
                    "training": {k: t[k] for k in ("classes", "images", "frames", "episodes", "parameters", "final_loss",
                                                   "train_iou", "torch_threads") if k in t},
                    **{k: t[k] for k in ("render_s", "train_s", "trained_steps", "resumed_at") if k in t}}
        return self.submit(Stage(d.id, "detector", cell, "train", to_record, task="detector",
                                 kwargs={"spec": d.spec, "out_dir": self.store.path(d.dir)},
                                 files=StageFiles(put=(d.dir,), resume=True, sync_s=self.storage_sync_s)))

    def runtime_config(self, cell: Cell, task: str | None, training: bool = False) -> dict:
        """The config a worker builds the cell's runner with: ``cell.config`` with the file of each
        learned detector its detector stages trained (``learned_path``: the files ``run_cell`` took from
        their records, once a cell) for ``task`` (a training: the one task whose detector it reads)."""
        config = cell.config
        for d in cell.detector_stages:
            if (task is None or d.task == task) and (d.training or not training):
                from methods.perception.learned import with_learned_path
                config = with_learned_path(config, list(d.slots), self.store.path(self.detector_files[d.id]))
        return config

    def train(self, cell: Cell, t: TrainStage, paths: list[str]) -> Future:
        """Train stage ``t``: one policy trained on the datasets at ``paths``, its checkpoints."""
        def to_record(out: dict) -> dict:
            return {"policy": t.policy, "datasets": [self.store.rel(p) for p in paths],
                    "checkpoints": [{"policy": c["policy"], "step": c["step"], "path": self.store.rel(c["path"]),
                                     "train": t.id, "sha256": c["sha256"]} for c in out["checkpoints"]],
                    "seeds": {"train_seed": cell.config.get("seed")}, "training": out.get("training", {}),
                    # what the training produced: a rerun that trained the same policy has the same
                    # digests and the same last logged losses (the runner's CSV log, every column)
                    "train_log": self.store.rel(out["train_log"]) if out.get("train_log") else None,
                    "last_losses": out.get("last_losses"),
                    "pid": out.get("pid"), "host": out.get("host"),
                    # a resumed training's earlier segments (its wall_s is the last one's)
                    **({"resumed_wall_s": out["resumed_wall_s"]} if out.get("resumed_wall_s") else {})}
        kwargs = dict(method=cell.method, profile=cell.profile, config=self.runtime_config(cell, None, training=True),
                      datasets=paths,
                      policy=t.policy, out_dir=self.store.path("checkpoints", t.id))
        # through a storage, the training's folder goes back while it runs: a training killed on
        # one node resumes on another from its last resume file
        own = tuple(self.detector_files[d.id] for d in cell.detector_stages if d.training)
        files = StageFiles(get=tuple(self.store.rel(p) for p in paths) + own, put=(self.store.rel(kwargs["out_dir"]),),
                           resume=True, sync_s=self.storage_sync_s)
        return self.submit(Stage(t.id, "train", cell, "train", to_record, task="train", kwargs=kwargs, files=files))

    def selection(self, cell: Cell, checkpoints: dict[str, list[dict]]) -> Future:
        """The cell's selection stage: its strategy (harness/evaluation/select.py) searched on the driver, each
        candidate scored by validation evaluations on workers."""
        return self.submit(Stage(cell.select_stage.id, "select", cell, "select", lambda out: out,
                                 compute=lambda: self._select(cell, checkpoints)))

    def _select(self, cell: Cell, ckpts: dict[str, list[dict]]) -> dict:
        ev = self.spec.evaluation
        evals_records: dict[tuple, list[str]] = {}

        def key(c): return tuple(sorted((p, x["step"]) for p, x in c.items()))

        def score(batch: list[dict]) -> list[float]:
            futs, ids = [], []
            for cand in batch:
                row = []
                for task in cell.tasks:
                    ident = {p: {"train": c["train"], "step": c["step"]} for p, c in cand.items()}
                    sid = eval_id(cell, ident, task, "val", ev.val_episodes, ev.val_seed)
                    futs.append(self.evaluation(sid, "eval", cell, task, "val", cand, "select"))
                    row.append(sid)
                ids.append(row)
                evals_records[key(cand)] = row
            recs = self.wait(futs)
            rates = [r["success_rate"] for r in recs]
            n = len(cell.tasks)
            return [sum(rates[i * n:(i + 1) * n]) / n for i in range(len(batch))]

        t = time.perf_counter()
        s = selection.select(cell.strategy, ckpts, score, order=list(cell.policies))
        return {"strategy": s.strategy, "chosen": s.chosen, "checkpoints": ckpts,
                "evaluations": [{"candidate": e.candidate, "score": e.score, "phase": e.phase,
                                 "records": evals_records.get(key(e.candidate), [])} for e in s.evaluations],
                "evaluations_requested": s.cost, "best_score": s.best_score, "split": "val",
                "val_episodes": ev.val_episodes, "seeds": {"val_seed": ev.val_seed},
                "wall_s": time.perf_counter() - t}

    def evaluation(self, sid: str, kind: str, cell: Cell, task: str, split: str, candidate: dict | None,
                   resource: str) -> Future:
        """Evaluation ``sid``'s record: one stage, or its shards' stages merged on the driver."""
        episodes, seed = self._split(split)
        parts = shards(sid, episodes, self.spec.evaluation.shard_episodes)
        to_record = self._eval_record(split, candidate, task, seed)
        if not parts:
            return self.submit(Stage(sid, kind, cell, resource, to_record, task="eval",
                                     kwargs=self._kw_eval(cell, task, split, candidate),
                                     files=self._eval_files(cell, task, split, candidate)))

        def merge() -> dict:
            recs = self.wait([self.submit(Stage(p.id, "shard", cell, resource,
                                                self._eval_record(split, candidate, task, seed,
                                                                  {"of": sid, "episode_range": list(p.episodes)}),
                                                task="eval",
                                                kwargs=self._kw_eval(cell, task, split, candidate, list(p.episodes)),
                                                files=self._eval_files(cell, task, split, candidate)))
                              for p in parts])
            out = {"episodes": [e for r in recs for e in r["episodes"]], "shards": [r["id"] for r in recs],
                   "wall_s": sum(r["wall_s"] for r in recs)}
            if recs and "tags" in recs[0]:
                out["tags"] = recs[0]["tags"]
            if recs:                                  # the digests the shards' workers loaded
                out["checkpoint_sha256"] = {p: c["sha256"] for p, c in recs[0]["checkpoints"].items() if "sha256" in c}
            if any("videos" in r for r in recs):      # K of all the shards' videos, failures first
                from harness.evaluation.video import remove_video, select_videos
                kept, dropped = select_videos([v for r in recs for v in r.get("videos", [])], self.spec.evaluation.videos)
                for v in dropped:
                    if self.storage.shared:
                        remove_video(v, self.store.root)
                    else:
                        self.storage.remove_video(v)
                out.update(videos=kept, video_write_s=sum(r.get("video_write_s", 0.0) for r in recs),
                           video_replay_s=sum(r.get("video_replay_s", 0.0) for r in recs))
            return out
        return self.submit(Stage(sid, kind, cell, resource, to_record, compute=merge, merge=True))

    def _video_dir(self, cell: Cell, task: str) -> str:
        return self.store.path("videos", *cell.id.split("/"), task)

    def _eval_files(self, cell: Cell, task: str, split: str, candidate: dict | None) -> StageFiles:
        """An evaluation reads its checkpoints and writes a test's videos."""
        videos = (self.store.rel(self._video_dir(cell, task)),) if split == "test" and self.spec.evaluation.videos else ()
        dets = tuple(self.detector_files[d.id] for d in cell.detector_stages if d.task == task)
        return StageFiles(get=tuple(c["path"] for c in (candidate or {}).values()) + dets, put=videos)

    def _kw_eval(self, cell: Cell, task: str, split: str, candidate: dict | None,
                 episode_range: list[int] | None = None) -> dict:
        ck = {p: self.store.path(c["path"]) for p, c in candidate.items()} if candidate else None
        # the digests the training recorded (older train records have none): the worker checks the files
        digests = {p: c["sha256"] for p, c in (candidate or {}).items() if c.get("sha256")}
        episodes, seed = self._split(split)
        kw = dict(method=cell.method, profile=cell.profile, config=self.runtime_config(cell, task), checkpoints=ck,
                  task=task,
                  variation=cell.variation, split=split, episodes=episodes, seed=seed, image_size=cell.image_size,
                  max_steps=self.spec.evaluation.max_steps, episode_range=episode_range,
                  checkpoint_sha256=digests or None, episode_timeout_s=self.spec.evaluation.episode_timeout_s)
        if split == "test" and self.spec.evaluation.videos:     # the test stage's videos (harness/evaluation/video.py)
            kw.update(videos=self.spec.evaluation.videos, video_dir=self._video_dir(cell, task),
                      video_root=self.store.root, video_every=self.spec.evaluation.video_every)
        return kw

    @staticmethod
    def _eval_record(split: str, candidate: dict | None, task: str, seed, extra: dict | None = None):
        def to_record(out: dict) -> dict:
            per = out["episodes"]
            # each checkpoint named with the digest of the file the worker loaded
            ck = {p: {**c, **({"sha256": out["checkpoint_sha256"][p]} if p in out.get("checkpoint_sha256", {}) else {})}
                  for p, c in (candidate or {}).items()}
            rec = {"split": split, "task": task, "checkpoints": ck, "episodes": per,
                   "failures": failure_counts(per),
                   "success_rate": sum(p["success"] for p in per) / len(per), "split_seed": seed,
                   "seeds": {"episodes": [p["seed"] for p in per]}, **(extra or {})}
            if "tags" in out:
                rec["tags"] = out["tags"]
            if "videos" in out:
                rec.update(videos=out["videos"], video_write_s=out.get("video_write_s", 0.0),
                           video_replay_s=out.get("video_replay_s", 0.0))
            if "shards" in out:
                rec["shards"] = out["shards"]
            else:
                rec.update(pid=out.get("pid"), host=out.get("host"))
            return rec
        return to_record

    def _split(self, split: str) -> tuple[int, int | None]:
        """The split's episode count and seed."""
        ev = self.spec.evaluation
        return (ev.val_episodes, ev.val_seed) if split == "val" else (ev.test_episodes, ev.test_seed)

    # -------------------- stages: one execution per stage id, on a worker or the driver
    def submit(self, stage: Stage) -> Future:
        """The future of ``stage``'s record: the record itself where one exists (and the stage is
        not to be redone), else one execution that every cell naming the stage id shares."""
        with self._lock:
            f = self._futures.get(stage.sid)
            if f is not None:
                return f
            f = Future()
            self._futures[stage.sid] = f
        rec = None if stage.sid in self.redo else self.store.get(stage.sid)
        if rec is not None:
            f.set_result(rec)
            return f
        owner = self.owner.get(stage.sid, stage.cell)
        if owner is not stage.cell:
            stage = dataclasses.replace(stage, cell=owner)
        (self._merge_pool if stage.merge else self._stage_pool).submit(self._run, stage, f)
        return f

    def _run(self, stage: Stage, f: Future) -> None:
        """Runs ``stage`` and settles ``f``: with its record, or with the reason it did not finish
        (StageFailed, also written to the store's failures; Stopped)."""
        sid = stage.sid
        try:
            if self.stop.is_set():
                raise Stopped()
            t = time.time()
            with self._lock:
                self._running[sid] = {"kind": stage.kind, "cell": stage.cell.id, "since": t, "attempt": 1,
                                     "ref": None, "cpus": 0.0 if stage.compute else self._res(stage.resource).cpus}
            if stage.compute is not None:
                out, attempts = stage.compute(), 1
            else:
                out, attempts = self._on_worker(stage)
            if stage.kind == "test" and out.get("videos") and not self.storage.shared:
                # the test's kept videos, from the storage into the run folder the report reads
                for v in out["videos"]:
                    self.storage.fetch_video(v)
            rec = self._record(stage, out, attempts, t)
            self.progress.stage_finished(sid, stage.kind, stage.cell.id, rec)
            with self._lock:
                self.done.add(sid)
                self.failed.pop(sid, None)
                self.ran[sid] = time.time() - t
                if self.stop_after is not None and len(self.ran) >= self.stop_after:
                    self.stop.set()
            f.set_result(rec)
        except BaseException as e:   # noqa: BLE001 - handed to the waiting cells
            f.set_exception(self._failure(stage, e))
        finally:
            with self._lock:
                self._running.pop(sid, None)

    def _record(self, stage: Stage, out: dict, attempts: int, t: float) -> dict:
        """Writes the finished stage's record: its own body and what every record says (the cell,
        the session, timings, the code versions, the runner's resolved config and tags)."""
        cell = stage.cell
        body = stage.to_record(out)
        body.update(stage=stage.kind, cell=cell.id, cell_key=cell.key, session=self.session, attempts=attempts,
                    stage_s=time.time() - t, wall_s=out.get("wall_s", time.time() - t), config_hash=cell.config_hash,
                    started_at=t, profile=cell.profile, method=cell.method, cpus=self._res(stage.resource).cpus,
                    code_versions=cell.stage_versions(stage.kind, body.get("spec", {}).get("task")))
        if self.estimate_s.get(stage.sid) is not None:
            body["estimate_s"] = self.estimate_s[stage.sid]
        if isinstance(out, dict):          # where a worker stage ran, and what it moved through the storage
            body.update({k: out[k] for k in ("node", "gpus", "ran", "storage", "machine") if k in out})
        if stage.kind not in ("demos", "detector"):
            # what the runner was: its full resolved config and its tags (detector, stand-ins,
            # ...); an evaluation's worker may return the tags of the runner it ran
            body.update(config=cell.config, tags=out.get("tags", cell.tags) if isinstance(out, dict) else cell.tags)
        return self.store.put(stage.sid, body)

    def _failure(self, stage: Stage, e: BaseException) -> BaseException:
        """What the cells waiting on a stage that raised ``e`` get: Stopped once the sweep stops,
        else a StageFailed, written to the store's failures (a worker's own failures are written
        where they are caught, in ``_on_worker``)."""
        sid = stage.sid
        if isinstance(e, StageFailed):
            if e.sid != sid:   # a driver-side stage (select) failed through one of its evaluations
                e = StageFailed(sid, f"{e.sid}: {e.error}")
                self._write_failure(stage, e.error, attempts=1)
            with self._lock:
                self.failed[sid] = e.error
            return e
        if isinstance(e, Stopped) or self.stop.is_set():
            return Stopped()
        err = _one_line(f"{type(e).__name__}: {e}")
        self._write_failure(stage, err, attempts=1, traceback="".join(traceback.format_exception(e)))
        with self._lock:
            self.failed[sid] = err
        return StageFailed(sid, err)

    def _on_worker(self, stage: Stage) -> tuple[dict, int]:
        """Runs a worker stage on Ray: its output and the attempt that gave it. A worker that dies
        is retried (``spec.retries``); the stage's own Python error is not."""
        import ray
        from ray.exceptions import RayTaskError, TaskCancelledError
        sid = stage.sid
        deaths = worker_death_errors()
        res = self._res(stage.resource)
        opts = {"num_cpus": res.cpus, "num_gpus": res.gpus}
        if res.memory_gb:
            opts["memory"] = int(res.memory_gb * 2**30)
        errors = []
        for attempt in range(1, self.spec.retries + 2):
            if self.stop.is_set():
                raise Stopped()
            files = self.storage.worker_spec(stage.files) if stage.files is not None else None
            beats = self.beats()
            every = min(10.0, self.spec.stall_s / 4) if self.spec.stall_s else 10.0
            ref = stage_task().options(**opts).remote(stage.task, {**stage.kwargs, "cpus": res.cpus}, files,
                                                      beats, f"{sid}:{attempt}", every)
            with self._lock:
                if sid in self._running:
                    self._running[sid].update(attempt=attempt, ref=ref)
            try:
                return ray.get(ref), attempt
            except (TaskCancelledError, *deaths) as e:
                stalled = self._stalled.pop(sid, None)
                if stalled is None:
                    if isinstance(e, TaskCancelledError) or self.stop.is_set():
                        raise Stopped() from None
                    errors.append(f"attempt {attempt}: {type(e).__name__}: {_one_line(str(e))}")
                else:                  # cancelled by check_stalls: a hung worker, retried as a dead one
                    errors.append(f"attempt {attempt}: stalled: no progress for {stalled:.0f} s "
                                  f"(stall_s {self.spec.stall_s:g}), cancelled")
                self._write_failure(stage, errors[-1], attempts=attempt, errors=errors)
            except RayTaskError as e:     # the stage's own Python error: not retried
                if self.stop.is_set():
                    raise Stopped() from None
                cause = getattr(e, "cause", None)
                msg = _one_line(f"{type(cause).__name__}: {cause}" if cause is not None else str(e))
                self._write_failure(stage, msg, attempts=attempt, traceback=str(e))
                raise StageFailed(sid, msg) from None
        hung = all(": stalled: " in e for e in errors)
        msg = f"worker {'stalled' if hung else 'died'} {len(errors)} times ({self.spec.retries} retries): {errors[-1]}"
        self._write_failure(stage, msg, attempts=len(errors), errors=errors)
        raise StageFailed(sid, msg)

    def _write_failure(self, stage: Stage, error: str, *, attempts: int, **detail) -> None:
        """The store's failure record of a stage: the stage, its cell, the one-line error, the
        attempt it came from, and any detail (a traceback, every dead worker's error)."""
        self.store.fail(stage.sid, {"stage": stage.kind, "cell": stage.cell.id, "error": error,
                                    "attempts": attempts, **detail})

    def wait(self, futs: list[Future]) -> list[dict]:
        """The records of ``futs``, once all are settled; the first failure raised (a StageFailed
        before a Stopped)."""
        fwait(futs)
        out = []
        first: BaseException | None = None
        for f in futs:
            e = f.exception()
            if e is not None:
                if first is None or isinstance(first, Stopped):
                    first = e
            else:
                out.append(f.result())
        if first is not None:
            raise first
        return out

    def _res(self, kind: str):
        return getattr(self.spec.resources, kind)

    # -------------------- progress (harness/sweep/progress.py)
    def snapshot(self) -> Snapshot:
        with self._lock:
            return Snapshot(running={sid: dict(r) for sid, r in self._running.items()}, done=set(self.done),
                            failed=dict(self.failed), cell_state=dict(self.cell_state), ran=set(self.ran))

    def render(self, final: bool = False) -> None:
        self.progress.render(self.snapshot(), final)


def _one_line(text: str) -> str:
    lines = [ln.strip() for ln in str(text).strip().splitlines() if ln.strip()]
    return lines[-1][:300] if lines else "error"
