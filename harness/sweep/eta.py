"""The sweep's ETA: how long its unfinished stages still need, from the measured durations of
finished stages of the same kind and method. Pure (no Ray, no clock), so that it can be checked
on a recorded timeline (tests/test_eta.py); ``harness/sweep/execute.py`` feeds it the live sweep.

The model. A stage's *work* is how long it ran on a worker: the stage function's own ``wall_s``,
which leaves out the time it waited in Ray's queue (a ``select`` stage waits on the driver while
its validation evaluations run on workers: its work is the sum of theirs). An unfinished stage
will take the mean work of the finished stages of its kind and method, less what it has already
run, and holds its CPUs that long; the sweep's CPUs share it all::

    ETA = sum over unfinished stages of (mean work - work done) x CPUs / the sweep's CPUs

This is a lower bound of the time left when the stages pack the CPUs perfectly; the order the
stages must run in (demos, train, select, test) can only add to it. While some unfinished stage's
kind and method has no finished stage yet, the ETA is unknown: the measured part alone is still a
lower bound, shown as ``ETA unknown (at least 1m05s)``.

A running training knows better: its log shows the step it has reached, and the rate it has
gone at since the sweep first saw it on a worker prices its steps to go (``left_s``), whatever
the other trainings of its method took.

Before a kind and method has a finished stage in this session, a stage may bring a *prior*: the
seconds that earlier runs' records predict for it (harness/sweep/cost.py's rates: per training step,
per episode, per demo, from ``results/*/records`` and the run folder). A prior stands in for the
missing measurement until one exists, and the ETA says so: ``ETA 1h05m (partly from earlier
runs)``. Only a stage with neither is unmeasured.

What the earlier estimate got wrong: it averaged each kind's time from submission to finish
(mostly queueing, when many stages wait for 2 cores) over every method (a ``noop`` test with a
VoxAct-B test), then divided by the CPUs again: "ETA 35m00s" six minutes into a run of 23 min.
"""
from __future__ import annotations

from collections.abc import Collection, Iterable, Sequence
from dataclasses import dataclass, field

from harness.cli.text import fmt_duration

StageGroup = tuple[str, str]       # (kind, method): stages whose durations are alike


@dataclass(frozen=True)
class Measured:
    """A finished stage: its kind, method and work (seconds it ran on a worker)."""
    kind: str
    method: str
    work_s: float


@dataclass(frozen=True)
class Unfinished:
    """A stage still to run or running: it holds ``cpus`` while it runs and has run ``ran_s``
    seconds on a worker so far (0 while it waits in the queue)."""
    kind: str
    method: str
    cpus: float
    ran_s: float = 0.0
    prior_s: float | None = None   # the work earlier runs predict for it (None: no record measured it)
    left_s: float | None = None    # the work its own progress says is left (a training: its steps to go at
                                   # the rate its log shows); when known, it replaces the group's mean - ran_s


@dataclass(frozen=True)
class Estimate:
    seconds: float | None          # None: some unfinished stage's kind and method is unmeasured
    at_least_s: float              # the measured part alone (the ETA when nothing is unmeasured)
    unmeasured: tuple[StageGroup, ...] = field(default=())
    from_prior: tuple[StageGroup, ...] = field(default=())   # groups costed from earlier runs' records

    def text(self) -> str:
        """``ETA 3m10s``, ``ETA 3m10s (partly from earlier runs)``, ``ETA unknown (at least
        1m05s)`` or ``ETA unknown``."""
        if self.seconds is not None:
            return f"ETA {fmt_duration(self.seconds)}" + (" (partly from earlier runs)" if self.from_prior else "")
        if self.at_least_s >= 1.0:
            return f"ETA unknown (at least {fmt_duration(self.at_least_s)})"
        return "ETA unknown"


def estimate(measured: Iterable[Measured], unfinished: Iterable[Unfinished], total_cpus: float) -> Estimate:
    """The time ``unfinished`` still needs on ``total_cpus`` CPUs (see the module's model)."""
    works: dict[StageGroup, list[float]] = {}
    for m in measured:
        works.setdefault((m.kind, m.method), []).append(m.work_s)
    cpu_s = 0.0
    unmeasured: dict[StageGroup, None] = {}
    from_prior: dict[StageGroup, None] = {}
    for stage in unfinished:
        group = (stage.kind, stage.method)
        done = works.get(group)
        if stage.left_s is not None:
            cpu_s += max(stage.left_s, 0.0) * stage.cpus
            continue
        if done:
            work = sum(done) / len(done)
        elif stage.prior_s is not None:
            work = stage.prior_s
            from_prior[group] = None
        else:
            unmeasured[group] = None
            continue
        cpu_s += max(work - stage.ran_s, 0.0) * stage.cpus
    at_least = cpu_s / max(total_cpus, 1e-9)
    return Estimate(None if unmeasured else at_least, at_least, tuple(unmeasured), tuple(from_prior))


def steps_left_s(first: tuple[float, int], now: tuple[float, int], steps: int) -> float | None:
    """A training's seconds to go: its ``steps`` less the step it is at, at the rate between two
    (time, step) readings of its log; None until the log has moved on from ``first``."""
    (t0, s0), (t1, s1) = first, now
    if s1 <= s0 or t1 <= t0:
        return None
    return max(steps - s1, 0) * (t1 - t0) / (s1 - s0)


def running_on_workers(queue: Sequence[tuple[str, float]], total_cpus: float,
                       started: Collection[str] = ()) -> list[str]:
    """Which submitted stages run now, for a scheduler that starts them in submission order.

    ``queue``: (stage id, CPUs) of the submitted, unfinished worker stages, oldest first. The
    driver does not see when Ray starts a task; with tasks of one shape Ray mostly starts them in
    the order they were submitted, so the oldest that fit in ``total_cpus`` are taken as the
    running ones. ``started``: stages known to be on a worker (a training whose log was written
    after it was submitted); they come first, whatever their place in the queue, since Ray does
    not always keep that order between stages submitted in the same instant.
    """
    order = [q for q in queue if q[0] in started] + [q for q in queue if q[0] not in started]
    free = total_cpus
    out = []
    for sid, cpus in order:
        if cpus <= free + 1e-9:
            out.append(sid)
            free -= cpus
    return out
