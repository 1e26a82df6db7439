"""The trials, run on the sweep's stages (harness/sweep/execute.py's ``Sweep`` and its public API).

A trial is the cells of a one-method sweep (``trial_spec``, harness/tune/spec.py) run through the
same stages a sweep runs: a learned detector's stage where the options name one without a file,
the demos (one dataset shared by every trial), one train stage per
policy and seed, and a validation evaluation of each checkpoint as soon as training saves it (the
ids a sweep's checkpoint selection uses; evaluations shard as a sweep's do). The mean validation
success over the cells' validation episodes at each checkpoint is the trial's intermediate value
at that training step; when the pruner prunes, the trial's training is cancelled (unless another
trial in flight trains the same). The objective is the best checkpoint's value
(``objective.checkpoint: best``) or the last one's (``last``). The test split is never run.
"""
from __future__ import annotations

import shutil
import threading
import time
from concurrent.futures import FIRST_COMPLETED, Future
from concurrent.futures import wait as fwait
from typing import TYPE_CHECKING

from harness.cli.errors import InputError
from harness.tune.spec import trial_spec

if TYPE_CHECKING:
    from harness.tune.spec import TuneSpec


class Trials:
    """What the driver's trial threads share: the sweep's stage machinery, which trials train what."""

    def __init__(self, tune: TuneSpec, sweep, poll_s: float = 0.5):
        self.tune, self.sweep, self.store = tune, sweep, sweep.store
        self.poll_s = poll_s
        self.lock = threading.Lock()
        self.train_users: dict[str, set[int]] = {}
        self.headers: dict[str, dict] = {}

    # -------------------------------------------- demos and training
    def start_training(self, cells, slot: int) -> dict:
        """(cell id, policy) -> (train stage id, future); first the learned detectors the trials'
        options name without a file (a sweep's detector stages: one per task and spec, shared by
        every trial) and the demos (shared by all trials)."""
        from harness.sweep.execute import Stopped
        sweep, store = self.sweep, self.store
        trains = {}
        for cell in cells:
            sweep.detectors(cell)                      # what the trial's evaluations load
            ds = sweep.wait([sweep.demos(cell, d) for d in cell.demo_stages])
            paths = [store.path(r["dataset"]) for r in ds]
            for t in cell.train_stages:
                if sweep.stop_requested():
                    raise Stopped()
                sid = t.id
                with self.lock:
                    self.train_users.setdefault(sid, set()).add(slot)
                    if not sweep.submitted(sid) and not store.has(sid):   # a fresh run: no checkpoints of a killed one
                        shutil.rmtree(store.path("checkpoints", sid), ignore_errors=True)
                    fut = sweep.train(cell, t, paths)
                trains[(cell.id, t.policy)] = (sid, fut)
        return trains

    def saved(self, sid: str, policy: str, fut: Future) -> dict[int, str]:
        """step -> checkpoint path (run-folder relative) that train stage ``sid`` has saved so far."""
        from methods.checkpoint import saved_checkpoints
        if fut.done() and fut.exception() is None:
            return {c["step"]: c["path"] for c in fut.result()["checkpoints"]}
        got = saved_checkpoints(self.store.path("checkpoints", sid), policy, headers=self.headers)
        return {step: self.store.rel(p) for step, p in got.items()}

    def cancel(self, trains: dict, slot: int) -> None:
        """Stops a pruned trial's training (unless another trial in flight trains the same)."""
        mine = []
        with self.lock:
            for sid, fut in trains.values():
                users = self.train_users.get(sid, set())
                users.discard(slot)
                if not users and not fut.done():
                    mine.append((sid, fut))
        cancelled = [(sid, fut) for sid, fut in mine if self.sweep.cancel(sid)]
        for sid, fut in cancelled:
            fwait([fut], timeout=30)
            with self.lock:                      # a later trial of the same options trains it afresh
                self.sweep.forget(sid)

    def release(self, trains: dict, slot: int) -> None:
        with self.lock:
            for sid, _ in trains.values():
                self.train_users.get(sid, set()).discard(slot)

    # -------------------------------------------- the trial
    def run(self, trial, slot: int, options: dict) -> tuple:
        """("complete", value) | ("pruned", step) | ("failed", error) | ("stopped",)"""
        from harness.sweep.execute import StageFailed, Stopped
        from harness.sweep.plan import build_plan, eval_id
        t0 = time.time()
        trains: dict = {}
        try:
            cells = build_plan(trial_spec(self.tune, options)).runnable
        except InputError as e:
            return ("failed", str(e))
        try:
            trains = self.start_training(cells, slot)
            ev = self.tune.evaluation
            pending: dict[int, list[Future]] = {}     # step -> its validation evaluations
            values: dict[int, float] = {}
            while True:
                if self.sweep.stop_requested():
                    raise Stopped()
                for sid, fut in trains.values():
                    if fut.done() and fut.exception() is not None:
                        raise fut.exception()
                trained = all(f.done() for _, f in trains.values())
                saved = {k: self.saved(sid, k[1], fut) for k, (sid, fut) in trains.items()}
                steps = set.intersection(*(set(s) for s in saved.values()))
                for step in sorted(steps - set(pending)):     # a checkpoint of every cell and policy
                    futs = []
                    for cell in cells:
                        cand = {p: {"path": saved[(cell.id, p)][step], "step": step, "train": trains[(cell.id, p)][0]}
                                for p in cell.policies}
                        ident = {p: {"train": c["train"], "step": step} for p, c in cand.items()}
                        for task in cell.tasks:
                            futs.append(self.sweep.evaluation(eval_id(cell, ident, task, "val", ev.val_episodes,
                                                                       ev.val_seed), "eval", cell, task, "val", cand,
                                                               "select"))
                    pending[step] = futs
                nxt = min(set(pending) - set(values), default=None)
                if nxt is None:
                    if trained:
                        break
                    fwait([f for _, f in trains.values() if not f.done()], timeout=self.poll_s)
                    continue
                fwait([f for f in pending[nxt] + [f for _, f in trains.values()] if not f.done()],
                      timeout=self.poll_s, return_when=FIRST_COMPLETED)
                if not all(f.done() for f in pending[nxt]):
                    continue
                recs = self.sweep.wait(pending[nxt])
                values[nxt] = sum(r["success_rate"] for r in recs) / len(recs)
                trial.report(values[nxt], nxt)
                if trial.should_prune():
                    self.cancel(trains, slot)
                    trial.set_user_attr("wall_s", time.time() - t0)
                    return ("pruned", nxt)
            if not values:
                return ("failed", "training saved no checkpoints")
            best = max(values, key=lambda s: (values[s], -s))
            step = best if self.tune.objective.checkpoint == "best" else max(values)
            trial.set_user_attr("best_step", step)
            trial.set_user_attr("wall_s", time.time() - t0)
            trial.set_user_attr("train_stages", sorted({sid for sid, _ in trains.values()}))
            return ("complete", values[step])
        except Stopped:
            return ("stopped",)
        except StageFailed as e:
            return ("failed", str(e))
        except Exception as e:   # noqa: BLE001 - a harness bug fails this trial, not the study
            return ("failed", f"{type(e).__name__}: {e}")
        finally:
            self.release(trains, slot)
