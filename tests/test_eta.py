"""The sweep's ETA (harness/sweep/eta.py): the estimator on hand-made inputs, and on timelines of made-up
sweeps that the test runs itself on a simulated scheduler (every stage's work fixed, workers that
take the submitted stages in order, as Ray does on the 2 cores), replayed tick by tick the way the
live sweep feeds the estimator (harness/sweep/execute.py: Sweep.eta). No wall clock and no committed
run: what a tick's ETA should be follows from the made-up sweep alone."""
from __future__ import annotations

import math
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import pytest

from harness.sweep.eta import Estimate, Measured, Unfinished, estimate, running_on_workers, steps_left_s

CPUS = 2.0          # the simulated scheduler's one-CPU workers; every stage takes 1 CPU


@dataclass(frozen=True)
class Recorded:
    """One stage of a run's timeline, times in seconds from the sweep's start."""
    id: str
    kind: str
    cell: str
    submitted: float
    ended: float
    work: float          # seconds on a worker (a selection: its validation evaluations')
    merge: bool = False  # a sharded test's driver-side merge (its shards are the stages)

    @property
    def method(self) -> str:
        return self.cell.split("/")[0]

    @property
    def planned(self) -> bool:
        """A stage of the plan (an evaluation is a selection's, a merge its shards')."""
        return self.kind != "eval" and not self.merge

    @property
    def on_driver(self) -> bool:
        return self.kind == "select" or self.merge


@dataclass(frozen=True)
class Planned:
    """A stage of a made-up sweep: the stages it waits for, and the seconds each of its pieces runs
    on a worker (one piece; a select's validation evaluations; a sharded test's shards)."""
    id: str
    kind: str
    cell: str
    after: tuple[str, ...]
    work: tuple[float, ...]
    sharded: bool = False


@dataclass
class _Job:
    record: str
    kind: str
    cell: str
    submitted: float
    work: float
    stage: str
    start: float | None = None
    end: float | None = None


def run_sweep(plan: Sequence[Planned], cpus: int = int(CPUS)) -> list[Recorded]:
    """The timeline of ``plan`` on ``cpus`` one-CPU workers, as the driver runs a sweep: a stage is
    submitted when the stages it waits for have ended; the workers take the submitted pieces in
    the order they were submitted; a select (and a sharded test's merge) waits on the driver until
    its pieces have run. Returns the records in submission order."""
    pending, jobs, records = list(plan), [], []
    stage_of = {s.id: s for s in plan}
    ended: dict[str, float] = {}
    t = 0.0
    while pending or any(j.end is None for j in jobs):
        for s in [s for s in pending if all(ended.get(d, math.inf) <= t for d in s.after)]:
            pending.remove(s)
            if s.kind == "select" or s.sharded:            # waits on the driver for its pieces
                records.append(s.id)
                piece = "eval" if s.kind == "select" else "shard"
                jobs += [_Job(f"{s.id}/{i}", piece, s.cell, t, w, s.id) for i, w in enumerate(s.work)]
            else:
                (w,) = s.work
                jobs.append(_Job(s.id, s.kind, s.cell, t, w, s.id))
            records += [j.record for j in jobs if j.stage == s.id]
        free = cpus - sum(1 for j in jobs if j.start is not None and j.end is None)
        for j in [j for j in jobs if j.start is None][:free]:
            j.start = t
        t = min(j.start + j.work for j in jobs if j.start is not None and j.end is None)
        for j in jobs:
            if j.start is not None and j.end is None and j.start + j.work <= t:
                j.end = t
        for sid in {j.stage for j in jobs} - set(ended):
            if all(j.end is not None for j in jobs if j.stage == sid):
                ended[sid] = t
    by_record = {j.record: j for j in jobs}
    out = []
    for rid in records:
        if rid in by_record:
            j = by_record[rid]
            out.append(Recorded(rid, j.kind, j.cell, j.submitted, j.end, j.work))
        else:                                               # a select, a sharded test's merge
            s, pieces = stage_of[rid], [j for j in jobs if j.stage == rid]
            out.append(Recorded(rid, s.kind, s.cell, pieces[0].submitted, ended[rid], sum(s.work),
                                merge=s.kind != "select"))
    return out


@dataclass(frozen=True)
class Tick:
    t: float
    left: float            # the time the run really had left
    eta: Estimate


def replay(stages: Sequence[Recorded], ticks: Iterable[float] | None = None) -> list[Tick]:
    """The estimate at each tick, from what the driver knew then: the finished stages' work, the
    submitted ones (the oldest that fit in the CPUs taken as running since the tick they entered
    that set), the selections' finished evaluations."""
    end = max(s.ended for s in stages)
    if ticks is None:
        events = {s.submitted for s in stages} | {s.ended for s in stages}
        ticks = sorted(events | {end * i / 500 for i in range(500)})
    on_worker: dict[str, float] = {}
    out = []
    for t in ticks:
        if t >= end:
            break
        queue = sorted((s for s in stages if s.submitted <= t < s.ended and not s.on_driver),
                       key=lambda s: s.submitted)
        for sid in running_on_workers([(s.id, 1.0) for s in queue], CPUS):
            on_worker.setdefault(sid, t)
        finished = [s for s in stages if s.ended <= t]
        measured = [Measured(s.kind, s.method, s.work) for s in finished if s.planned]
        select_done: dict[str, float] = {}
        for s in finished:
            if s.kind == "eval":
                select_done[s.cell] = select_done.get(s.cell, 0.0) + s.work
        unfinished = []
        for s in stages:
            if not s.planned or s.ended <= t:
                continue
            if s.kind == "select":
                ran = select_done.get(s.cell, 0.0) if s.submitted <= t else 0.0
            else:
                ran = t - on_worker[s.id] if s.id in on_worker else 0.0
            unfinished.append(Unfinished(s.kind, s.method, 1.0, ran))
        out.append(Tick(t, end - t, estimate(measured, unfinished, CPUS)))
    return out


# ----------------------------------------------------------------------------- the estimator

def test_estimate_uses_its_own_kind_and_method() -> None:
    measured = [Measured("test", "noop", 0.4), Measured("test", "noop", 0.6),
                Measured("test", "voxact_b", 60.0), Measured("test", "voxact_b", 80.0)]
    # a VoxAct-B test is not a noop test: 70 s each, on 2 CPUs
    est = estimate(measured, [Unfinished("test", "voxact_b", 1.0)] * 2 + [Unfinished("test", "noop", 1.0)], 2.0)
    assert est.seconds == pytest.approx((70.0 + 70.0 + 0.5) / 2.0)
    assert est.text() == "ETA 1m10s" and est.unmeasured == ()
    # what a stage has run is taken off (never below 0); its CPUs count
    est = estimate(measured, [Unfinished("test", "voxact_b", 2.0, ran_s=50.0),
                              Unfinished("test", "voxact_b", 1.0, ran_s=500.0)], 4.0)
    assert est.seconds == pytest.approx(20.0 * 2.0 / 4.0)


def test_estimate_is_unknown_until_each_kind_and_method_is_measured() -> None:
    measured = [Measured("train", "act", 30.0)]
    est = estimate(measured, [Unfinished("train", "act", 1.0), Unfinished("train", "voxact_b", 1.0),
                              Unfinished("test", "act", 1.0)], 1.0)
    assert est.seconds is None and est.at_least_s == pytest.approx(30.0)
    assert est.unmeasured == (("train", "voxact_b"), ("test", "act"))
    assert est.text() == "ETA unknown (at least 30s)"
    assert estimate([], [Unfinished("demos", "act", 1.0)], 2.0).text() == "ETA unknown"
    assert estimate(measured, [], 2.0).text() == "ETA 0s"


def test_running_on_workers_takes_the_oldest_that_fit() -> None:
    queue = [("a", 1.0), ("b", 2.0), ("c", 1.0), ("d", 1.0)]
    assert running_on_workers(queue, 2.0) == ["a", "c"]
    assert running_on_workers(queue, 4.0) == ["a", "b", "c"]
    assert running_on_workers([], 2.0) == []


def test_running_on_workers_puts_a_stage_known_to_run_first() -> None:
    # two trainings submitted in one instant on one CPU: Ray started the second, whose log moves
    queue = [("acting", 1.0), ("stabilizing", 1.0)]
    assert running_on_workers(queue, 1.0, started={"stabilizing"}) == ["stabilizing"]
    assert running_on_workers(queue, 2.0, started={"stabilizing"}) == ["stabilizing", "acting"]
    assert running_on_workers(queue, 1.0, started=set()) == ["acting"]


# ----------------------------------------------------------------------------- timelines of made-up sweeps

def _check_timeline(ticks: list[Tick], last_group: tuple[str, str], *, slack_s: float) -> list[Tick]:
    """Shared checks; returns the ticks with a number."""
    assert ticks
    for k in ticks:
        # the measured part never promises more time than the run had left
        assert k.eta.at_least_s <= k.left + slack_s, (k.t, k.eta, k.left)
        assert (k.eta.seconds is None) == bool(k.eta.unmeasured)
    known = [k for k in ticks if k.eta.seconds is not None]
    unknown = [k for k in ticks if k.eta.seconds is None]
    # until the group that finishes last has a finished stage, the ETA says it is unknown
    assert unknown and known and max(k.t for k in unknown) < min(k.t for k in known)
    assert last_group in unknown[-1].eta.unmeasured
    assert all(k.eta.text().startswith("ETA unknown") for k in unknown)
    return known


# The made-up sweep: 4 tasks, 3 learned methods and 2 reference ones; a cell's stages wait for the
# ones before them (demos, training, checkpoint selection, test), each kind and method with its
# own work in seconds. What needs nothing is submitted at the start, as a sweep submits it: the
# reference tests, then every cell's demos, which the later stages queue behind (what misled the
# estimate before issue 19: most of a stage's time from submission to finish was queueing).
TASKS = ("open_drawer", "open_jar", "put_item_in_drawer", "hand_over_item")
WORK = {   # method: (demos, a training (per policy), an evaluation of a selection, a test (per shard))
    "act": (20.0, 5.0, 0.6, 1.2),
    "diffusion_policy": (22.0, 3.0, 1.8, 3.5),
    "voxact_b": (35.0, 2.0, 0.6, 1.5),
}
POLICIES = {"act": 1, "diffusion_policy": 1, "voxact_b": 2}
SHARDS = {"voxact_b": 3}            # its tests run as 3 shards, merged on the driver
REFERENCE = {"noop": 0.5, "expert": 2.0}


def made_up_sweep() -> list[Planned]:
    cells = [(m, task) for task in TASKS for m in WORK]
    plan = [Planned(f"test:{m}/{task}", "test", f"{m}/{task}", (), (w,))
            for task in TASKS for m, w in REFERENCE.items()]
    plan += [Planned(f"demos:{m}/{task}", "demos", f"{m}/{task}", (), (WORK[m][0],)) for m, task in cells]
    for m, task in cells:
        c = f"{m}/{task}"
        trains = tuple(f"train:{c}:{i}" for i in range(POLICIES[m]))
        plan += [Planned(tid, "train", c, (f"demos:{c}",), (WORK[m][1],)) for tid in trains]
        plan.append(Planned(f"select:{c}", "select", c, trains, (WORK[m][2],) * 2))
        shards = SHARDS.get(m, 1)
        plan.append(Planned(f"test:{c}", "test", c, (f"select:{c}",), (WORK[m][3],) * shards, sharded=shards > 1))
    return plan


def test_the_simulated_scheduler_runs_the_plan_in_order_on_two_workers() -> None:
    """The replay's inputs are right: every piece ran once for its work, after what it waits for,
    never more than 2 at a time, in the order submitted."""
    plan = made_up_sweep()
    stages = run_sweep(plan)
    on_worker = [s for s in stages if not s.on_driver]
    assert sorted(s.work for s in on_worker) == sorted(w for p in plan for w in p.work)
    assert all(s.ended - s.submitted >= s.work - 1e-9 for s in on_worker)
    ends = {s.id: s.ended for s in stages}
    subs = {s.id: s.submitted for s in stages}
    assert all(subs[p.id] >= ends[d] for p in plan for d in p.after if p.id in subs)
    starts = sorted((s.ended - s.work, s.ended) for s in on_worker)
    assert all(sum(a <= t < b for a, b in starts) <= 2 for t, _ in starts)
    assert [s.id for s in sorted(on_worker, key=lambda s: s.ended - s.work)] == [s.id for s in on_worker]
    total = sum(s.work for s in on_worker)
    assert total / CPUS - 1e-9 <= max(s.ended for s in stages) < total


def work_left(stages: Sequence[Recorded], t: float) -> float:
    """The seconds of work the measured groups (a kind and method with a finished stage) still
    have at ``t``, read off the timeline itself: a stage on a worker, its work less what it has run
    since it started (its end less its work); a selection, its evaluations not yet finished."""
    measured = {(s.kind, s.method) for s in stages if s.planned and s.ended <= t}
    left = 0.0
    for s in stages:
        if s.ended <= t or (s.kind, s.method) not in measured:
            continue
        if s.kind == "select":
            left += sum(e.work for e in stages if e.kind == "eval" and e.cell == s.cell and e.ended > t)
        elif s.planned:
            left += s.work - max(0.0, t - (s.ended - s.work))
    return left


def test_eta_on_a_made_up_sweep() -> None:
    stages = run_sweep(made_up_sweep())
    ticks = replay(stages)
    end = ticks[0].left + ticks[0].t
    # every stage of a group does the same work here, so at every tick the measured part is the
    # work those groups have left (from the real start times, which the driver guesses), over the CPUs
    for k in ticks:
        assert k.eta.at_least_s == pytest.approx(work_left(stages, k.t) / CPUS, abs=1e-6), (k.t, k.eta)
    # the measured part can promise more than is left only by a selection's running evaluations'
    # progress, which the driver does not see (2 workers: at most one evaluation's work)
    eval_s = max(w[2] for w in WORK.values())
    known = _check_timeline(ticks, ("shard", "voxact_b"), slack_s=eval_s)
    # once every kind and method is measured, the ETA is the work left over the 2 CPUs: no more
    # than is left, and short of it only by what 2 workers cannot pack (at most one stage's work)
    longest = max(max(w) for w in WORK.values())
    for k in known:
        assert k.left - longest <= k.eta.seconds <= k.left + eval_s, (k.t, k.eta.seconds, k.left)
    # while the demos run, the ETA is unknown (nothing after them has finished), but its measured
    # part (the demos still to run) is a bound below what is left, and not a trivial one
    mid = next(k for k in ticks if k.t >= 0.3 * end)
    assert mid.eta.seconds is None and 0.5 * mid.left < mid.eta.at_least_s <= mid.left, mid
    # the symptom, replayed: when the ETA first has a number, the old estimate (queueing
    # counted as work) says many times what is left
    first = known[0]
    assert submission_to_finish_estimate(stages, first.t) > 5 * first.left


def submission_to_finish_estimate(stages: Sequence[Recorded], t: float) -> float | None:
    """The estimate before issue 19, for comparison: each kind's mean time from submission to
    finish (queueing included), over all methods, times the unfinished stages, over the CPUs."""
    times: dict[str, list[float]] = {}
    for s in stages:
        if s.ended <= t:
            times.setdefault(s.kind, []).append(s.ended - s.submitted)
    total = 0.0
    for s in stages:
        if s.planned and s.ended > t:
            if s.kind not in times:
                return None
            total += sum(times[s.kind]) / len(times[s.kind])
    return total / CPUS


def test_a_prior_from_earlier_runs_stands_in_until_the_group_is_measured():
    """A stage whose kind and method has no finished stage yet is costed at its prior (the work
    earlier runs' records predict) and the ETA says so; a measurement replaces the prior; a
    stage with neither leaves the ETA unknown."""
    train = Unfinished("train", "act", 1.0, ran_s=100.0, prior_s=1000.0)
    test = Unfinished("test", "act", 1.0, prior_s=50.0)
    e = estimate([], [train, test], 2.0)
    assert e.seconds == pytest.approx((900.0 + 50.0) / 2) and e.unmeasured == ()
    assert e.from_prior == (("train", "act"), ("test", "act")) and e.text().endswith("(partly from earlier runs)")
    e = estimate([Measured("train", "act", 600.0), Measured("test", "act", 20.0)], [train, test], 2.0)
    assert e.seconds == pytest.approx((500.0 + 20.0) / 2) and e.from_prior == () and "earlier" not in e.text()
    e = estimate([], [train, Unfinished("test", "voxact_b", 1.0)], 2.0)
    assert e.seconds is None and e.at_least_s == pytest.approx(450.0) and e.unmeasured == (("test", "voxact_b"),)


def test_a_running_training_is_costed_at_the_rate_its_log_shows():
    """A training's own log prices its steps to go, whatever its method's other trainings took
    or earlier runs predict: 2,000 steps at 0.5 s/step, seen at step 1,000 and then 1,200."""
    assert steps_left_s((0.0, 1000), (0.0, 1000), 2000) is None      # the log has not moved yet
    left = steps_left_s((100.0, 1000), (200.0, 1200), 2000)
    assert left == pytest.approx(800 * 0.5)
    train = Unfinished("train", "voxact_b", 1.0, ran_s=100.0, prior_s=60.0, left_s=left)
    e = estimate([Measured("train", "voxact_b", 150.0)], [train], 1.0)
    assert e.seconds == pytest.approx(400.0) and e.from_prior == ()


def test_progress_takes_the_training_whose_log_moves_as_the_running_one(tmp_path) -> None:
    # a cell of two policies, both trainings submitted in one instant, one CPU: the progress line
    # must show the one whose log is being written, not the first submitted
    import yaml

    from harness.sweep.plan import build_plan
    from harness.sweep.progress import Progress, Snapshot
    from harness.sweep.load import load_spec
    from harness.sweep.store import Store
    doc = {"name": "p", "grid": {"tasks": ["open_drawer"], "demos": [2], "seeds": [0],
                                 "methods": [{"name": "voxact_b"}]},
           "evaluation": {"val_episodes": 1, "test_episodes": 1}}
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(doc))
    plan = build_plan(load_spec(str(tmp_path / "s.yaml"), profile="smoke"))
    store = Store(str(tmp_path / "run"))
    (cell,) = plan.runnable
    first, second = (t.id for t in cell.train_stages)
    policy = next(t.policy for t in cell.train_stages if t.id == second)
    since = time.time() - 5
    running = {sid: {"kind": "train", "cell": cell.id, "since": since, "attempt": 1, "cpus": 1.0}
               for sid in (first, second)}
    prog = Progress(plan, store, session="s", t0=since, show=False, done=set())
    snap = Snapshot(running=running, done=set(), failed={}, cell_state={cell.id: "running"})
    assert [s for s, r in prog.live(snap).items() if r["on_worker"]] == [first]   # no log yet: by order
    log_dir = tmp_path / "run" / "checkpoints" / second
    log_dir.mkdir(parents=True)
    (log_dir / f"{policy}_train_log.csv").write_text("step,loss\n40,0.5\n")
    live = prog.live(snap)
    assert [s for s, r in live.items() if r["on_worker"]] == [second]
    assert live[second]["step"] == 40
