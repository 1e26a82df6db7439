"""The sweep's ETA (harness/eta.py), checked on recorded timelines: the committed records of
``results/baselines_open_drawer`` (a 71-minute cpu-profile run on 2 CPUs, sharded tests) and the
timeline of a ``make run`` smoke sweep (below), replayed tick by tick the way the live sweep
feeds the estimator (harness/execute.py: Sweep.eta)."""
from __future__ import annotations

import json
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import pytest

from harness.eta import Estimate, Measured, Unfinished, estimate, running_on_workers, steps_left_s

ROOT = Path(__file__).resolve().parents[1]
BASELINES = ROOT / "results" / "baselines_open_drawer"
CPUS = 2.0          # both runs: local Ray on the 2 cores, 1 CPU a stage


@dataclass(frozen=True)
class Recorded:
    """One stage of a recorded run, times in seconds from the sweep's start."""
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


def load_records(run: Path) -> list[Recorded]:
    recs = {r["id"]: r for r in (json.loads(p.read_text()) for p in sorted((run / "records").glob("*.json")))}
    t0 = min(r["started_at"] for r in recs.values())
    out = []
    for sid, r in recs.items():
        work = r["wall_s"]
        if r["stage"] == "select":
            work = sum(recs[e]["wall_s"] for ev in r["evaluations"] for e in ev["records"])
        out.append(Recorded(sid, r["stage"], r["cell"], r["started_at"] - t0,
                            r["started_at"] - t0 + r["stage_s"], work, merge=bool(r.get("shards"))))
    return out


def parse_timeline(text: str) -> list[Recorded]:
    rows = [line.split() for line in text.strip().splitlines()]
    return [Recorded(f"s{i}", kind, cell, float(sub), float(end), float(work))
            for i, (kind, cell, sub, end, work) in enumerate(rows)]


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


# ----------------------------------------------------------------------------- recorded timelines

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


def test_eta_on_the_recorded_baselines_run() -> None:
    stages = load_records(BASELINES)
    assert len(stages) == 39 and any(s.merge for s in stages)
    ticks = replay(stages)
    end = ticks[0].left + ticks[0].t
    assert end == pytest.approx(4276.9, abs=1.0)
    known = _check_timeline(ticks, ("shard", "voxact_b"), slack_s=5.0)
    # a number only once VoxAct-B's first test shard is done, 20 s before the end; then close to
    # the truth (the 5 shards of 10 s on 2 CPUs)
    assert min(k.t for k in known) > end - 25.0
    for k in known:
        assert abs(k.eta.seconds - k.left) <= 10.0, (k.t, k.eta.seconds, k.left)
    # late in the train phase: the measured part (the rest of the running VoxAct-B training, the
    # Diffusion Policy test shards) is a bound below what is left; the old estimate said 1h12m
    mid = next(k for k in ticks if k.t >= 3700.0)
    assert mid.eta.seconds is None and 0.0 < mid.eta.at_least_s <= mid.left < 600.0
    assert submission_to_finish_estimate(stages, mid.t) > 4000.0


def test_eta_on_a_recorded_smoke_sweep() -> None:
    stages = parse_timeline(SMOKE_TIMELINE)
    assert len(stages) == 116
    ticks = replay(stages)
    end = ticks[0].left + ticks[0].t
    known = _check_timeline(ticks, ("test", "voxact_b"), slack_s=5.0)
    for k in known:
        assert abs(k.eta.seconds - k.left) <= 5.0, (k.t, k.eta.seconds, k.left)
    # the symptom, replayed: 19 s before the end the old estimate said 15 minutes
    k = next(k for k in ticks if k.t >= 0.9 * end)
    assert k.left < 20.0 and submission_to_finish_estimate(stages, k.t) > 600.0
    assert k.eta.seconds is None and k.eta.at_least_s <= k.left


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


# The stages of the smoke Table 1 sweep of `make run` (28 cells, 116 stages, 3 min 10 s on 2 CPUs):
# kind, cell, submitted, ended (s from the start), work (s on a worker; a select: its evaluations').
SMOKE_TIMELINE = """
demos  diffusion_policy/open_drawer/d10/s0            0.000   17.85  16.12
demos  diffusion_policy/open_jar/d10/s0               0.002   40.23  22.38
demos  diffusion_policy/put_item_in_drawer/d10/s0     0.010   25.41  23.66
demos  diffusion_policy/hand_over_item/d10/s0         0.014   46.17  20.75
test   voxposer/open_jar/d10/s0                       0.023   46.44   6.19
test   voxposer/open_drawer/d10/s0                    0.024   48.75   2.57
test   voxposer/put_item_in_drawer/d10/s0             0.030   50.15   3.71
test   voxposer/hand_over_item/d10/s0                 0.032   86.17   3.03
demos  bimanual_peracts/open_jar/d10/s0               0.043   87.66  38.90
demos  bimanual_peracts/open_drawer/d10/s0            0.045   83.11  32.95
demos  bimanual_peracts/put_item_in_drawer/d10/s0     0.053  132.50  46.33
demos  bimanual_peracts/hand_over_item/d10/s0         0.056  123.93  36.25
test   expert/open_jar/d10/s0                         0.064  129.53   2.33
test   expert/open_drawer/d10/s0                      0.065  125.06   1.11
test   expert/put_item_in_drawer/d10/s0               0.074  127.19   2.13
test   expert/hand_over_item/d10/s0                   0.075  131.41   1.88
test   noop/open_jar/d10/s0                           0.076  131.86   0.45
test   noop/open_drawer/d10/s0                        0.077  132.32   0.45
test   noop/put_item_in_drawer/d10/s0                 0.104  132.97   0.65
test   noop/hand_over_item/d10/s0                     0.115  133.06   0.55
train  diffusion_policy/open_drawer/d10/s0           17.875  139.47   6.49
train  act/open_drawer/d10/s0                        17.878  137.50   4.43
train  diffusion_policy/put_item_in_drawer/d10/s0    25.415  140.21   2.70
train  act/put_item_in_drawer/d10/s0                 25.418  140.15   0.68
train  act/open_jar/d10/s0                           40.237  140.73   0.57
train  diffusion_policy/open_jar/d10/s0              40.238  141.95   1.74
train  diffusion_policy/hand_over_item/d10/s0        46.172  143.49   2.08
train  act/hand_over_item/d10/s0                     46.173  141.40   0.67
train  voxact_b/open_drawer/d10/s0                   83.122  143.97   2.00
train  voxact_b/open_drawer/d10/s0                   83.125  145.24   1.73
train  bimanual_peracts/open_drawer/d10/s0           83.126  146.46   1.22
train  bimanual_peracts/open_drawer/d10/s0           83.128  145.39   1.41
train  voxact_b/open_jar/d10/s0                      87.661  146.94   1.55
train  voxact_b/open_jar/d10/s0                      87.662  148.19   1.72
train  bimanual_peracts/open_jar/d10/s0              87.663  150.18   1.98
train  bimanual_peracts/open_jar/d10/s0              87.664  148.62   1.67
train  voxact_b/hand_over_item/d10/s0               123.932  151.03   2.39
train  bimanual_peracts/hand_over_item/d10/s0       123.938  151.95   1.76
train  bimanual_peracts/hand_over_item/d10/s0       123.941  152.92   1.88
train  voxact_b/hand_over_item/d10/s0               123.945  153.77   1.81
train  voxact_b/put_item_in_drawer/d10/s0           132.505  154.70   1.77
train  voxact_b/put_item_in_drawer/d10/s0           132.506  155.78   2.01
train  bimanual_peracts/put_item_in_drawer/d10/s0   132.507  156.98   2.28
train  bimanual_peracts/put_item_in_drawer/d10/s0   132.507  157.73   1.93
select act/open_drawer/d10/s0                       137.503  158.25   1.23
eval   act/open_drawer/d10/s0                       137.504  157.68   0.68
eval   act/open_drawer/d10/s0                       137.504  158.25   0.55
select diffusion_policy/open_drawer/d10/s0          139.469  159.95   3.50
eval   diffusion_policy/open_drawer/d10/s0          139.470  159.57   1.83
eval   diffusion_policy/open_drawer/d10/s0          139.474  159.94   1.68
select act/put_item_in_drawer/d10/s0                140.154  160.62   1.32
eval   act/put_item_in_drawer/d10/s0                140.155  160.23   0.66
eval   act/put_item_in_drawer/d10/s0                140.156  160.61   0.66
select diffusion_policy/put_item_in_drawer/d10/s0   140.210  162.33   3.69
eval   diffusion_policy/put_item_in_drawer/d10/s0   140.214  162.22   1.98
eval   diffusion_policy/put_item_in_drawer/d10/s0   140.215  162.33   1.71
select act/open_jar/d10/s0                          140.731  162.86   1.05
eval   act/open_jar/d10/s0                          140.732  162.86   0.52
eval   act/open_jar/d10/s0                          140.733  162.75   0.53
select act/hand_over_item/d10/s0                    141.405  163.39   1.01
eval   act/hand_over_item/d10/s0                    141.409  163.25   0.49
eval   act/hand_over_item/d10/s0                    141.414  163.39   0.52
select diffusion_policy/open_jar/d10/s0             141.956  165.12   3.35
eval   diffusion_policy/open_jar/d10/s0             141.958  164.91   1.66
eval   diffusion_policy/open_jar/d10/s0             141.962  165.10   1.70
select diffusion_policy/hand_over_item/d10/s0       143.501  167.53   4.33
eval   diffusion_policy/hand_over_item/d10/s0       143.506  166.84   1.91
eval   diffusion_policy/hand_over_item/d10/s0       143.507  167.53   2.42
select voxact_b/open_drawer/d10/s0                  145.242  182.55   3.41
eval   voxact_b/open_drawer/d10/s0                  145.243  169.07   2.23
eval   voxact_b/open_drawer/d10/s0                  145.244  168.11   0.58
select bimanual_peracts/open_drawer/d10/s0          146.466  181.94   0.73
eval   bimanual_peracts/open_drawer/d10/s0          146.467  168.35   0.23
eval   bimanual_peracts/open_drawer/d10/s0          146.467  168.62   0.26
select voxact_b/open_jar/d10/s0                     148.193  182.64   1.83
eval   voxact_b/open_jar/d10/s0                     148.194  169.26   0.64
eval   voxact_b/open_jar/d10/s0                     148.198  169.67   0.59
select bimanual_peracts/open_jar/d10/s0             150.184  182.77   0.72
eval   bimanual_peracts/open_jar/d10/s0             150.185  169.79   0.24
eval   bimanual_peracts/open_jar/d10/s0             150.187  169.54   0.27
select bimanual_peracts/hand_over_item/d10/s0       152.926  182.87   0.76
eval   bimanual_peracts/hand_over_item/d10/s0       152.927  169.91   0.23
eval   bimanual_peracts/hand_over_item/d10/s0       152.928  170.10   0.31
eval   voxact_b/hand_over_item/d10/s0               153.770  170.50   0.58
select voxact_b/hand_over_item/d10/s0               153.770  183.39   1.88
eval   voxact_b/hand_over_item/d10/s0               153.774  170.80   0.69
eval   voxact_b/put_item_in_drawer/d10/s0           155.785  172.10   1.59
select voxact_b/put_item_in_drawer/d10/s0           155.785  185.73   6.03
eval   voxact_b/put_item_in_drawer/d10/s0           155.790  172.40   1.59
select bimanual_peracts/put_item_in_drawer/d10/s0   157.731  183.65   0.86
eval   bimanual_peracts/put_item_in_drawer/d10/s0   157.732  172.44   0.32
eval   bimanual_peracts/put_item_in_drawer/d10/s0   157.735  172.69   0.28
test   act/open_drawer/d10/s0                       158.266  173.62   1.17
test   diffusion_policy/open_drawer/d10/s0          159.947  176.65   3.95
test   act/put_item_in_drawer/d10/s0                160.621  174.91   1.28
test   diffusion_policy/put_item_in_drawer/d10/s0   162.335  178.28   3.36
test   act/open_jar/d10/s0                          162.862  177.77   1.11
test   act/hand_over_item/d10/s0                    163.388  178.78   1.00
test   diffusion_policy/open_jar/d10/s0             165.125  181.70   3.41
test   diffusion_policy/hand_over_item/d10/s0       167.529  182.03   3.24
eval   bimanual_peracts/open_drawer/d10/s0          168.627  181.94   0.24
eval   voxact_b/open_drawer/d10/s0                  169.074  182.55   0.60
eval   voxact_b/open_jar/d10/s0                     169.677  182.64   0.60
eval   bimanual_peracts/open_jar/d10/s0             169.796  182.77   0.21
eval   bimanual_peracts/hand_over_item/d10/s0       170.104  182.86   0.22
eval   voxact_b/hand_over_item/d10/s0               170.811  183.38   0.60
eval   voxact_b/put_item_in_drawer/d10/s0           172.405  185.72   2.85
eval   bimanual_peracts/put_item_in_drawer/d10/s0   172.698  183.65   0.26
test   bimanual_peracts/open_drawer/d10/s0          181.945  184.41   0.76
test   voxact_b/open_drawer/d10/s0                  182.554  185.90   1.48
test   voxact_b/open_jar/d10/s0                     182.646  187.97   2.24
test   bimanual_peracts/open_jar/d10/s0             182.775  186.69   0.77
test   bimanual_peracts/hand_over_item/d10/s0       182.868  187.58   0.89
test   voxact_b/hand_over_item/d10/s0               183.388  188.39   0.79
test   bimanual_peracts/put_item_in_drawer/d10/s0   183.653  188.83   0.85
test   voxact_b/put_item_in_drawer/d10/s0           185.734  189.91   1.51
"""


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

    from harness.plan import build_plan
    from harness.progress import Progress, Snapshot
    from harness.spec import load_spec
    from harness.store import Store
    doc = {"name": "p", "grid": {"tasks": ["open_drawer"], "demos": [2], "seeds": [0],
                                 "methods": [{"name": "voxact_b"}]},
           "evaluation": {"val_episodes": 1, "test_episodes": 1}}
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(doc))
    plan = build_plan(load_spec(str(tmp_path / "s.yaml"), profile="smoke"))
    store = Store(str(tmp_path / "run"))
    (cell,) = plan.runnable
    first, second = (t["id"] for t in cell.train_stages)
    policy = next(t["policy"] for t in cell.train_stages if t["id"] == second)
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
