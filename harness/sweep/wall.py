"""How long a sweep takes on a cluster of a given shape, from the measured stage costs.

``sweep --dry-run --cluster NODESxCPUS[xGPUS]`` (e.g. ``8x16x1``: 8 nodes of 16 CPUs and one
GPU each) replays the plan's stages not done on that cluster, as the sweep runs them: every cell
at once, each cell's stages in order (its demos and learned detectors, then its trainings, then its selection's
validation evaluations, then its test), a stage started as soon as its inputs are done and some
node has the CPUs and GPUs its kind asks (``resources``), first come first placed. A stage lasts
the seconds harness/sweep/cost.py estimates from the records' measured rates; a selection's
seconds are split over its validation evaluations' shards, all started at once (the coordinate
search's phases make a real selection somewhat longer). Where a stage's rate was never measured
there is no wall time, and the stages that lack one are named.
"""
from __future__ import annotations

import heapq
import math
import re
from dataclasses import dataclass

from harness.sweep.cost import StageCost, stage_seconds, validation_evaluations

SHAPE_RE = re.compile(r"^(\d+)x(\d+(?:\.\d+)?)(?:x(\d+(?:\.\d+)?))?$")


@dataclass(frozen=True)
class Shape:
    nodes: int
    cpus: float
    gpus: float = 0.0

    def __str__(self) -> str:
        return (f"{self.nodes} node{'s' if self.nodes != 1 else ''} of {self.cpus:g} CPUs"
                + (f" and {self.gpus:g} GPU{'s' if self.gpus != 1 else ''}" if self.gpus else ""))


def parse_shape(text: str) -> Shape:
    """``NODESxCPUS[xGPUS]`` as a Shape; ValueError naming the form otherwise."""
    m = SHAPE_RE.match(text.strip())
    if not m or int(m.group(1)) < 1 or float(m.group(2)) <= 0:
        raise ValueError(f"{text!r} is not NODESxCPUS[xGPUS] (e.g. 8x16x1) with at least one node and CPU")
    return Shape(int(m.group(1)), float(m.group(2)), float(m.group(3) or 0))


@dataclass
class _Unit:
    key: str
    kind: str             # the resources entry it holds
    seconds: float
    after: tuple[str, ...]


def _units(plan, done: set[str], costs: dict[str, StageCost]) -> list[_Unit]:
    ev = plan.spec.evaluation
    units: dict[str, _Unit] = {}
    for c in plan.runnable:
        demos = tuple(d.id for d in c.demo_stages if d.id not in done)
        for d in demos:
            units.setdefault(d, _Unit(d, "demos", costs[d].seconds, ()))
        dets = tuple(d.id for d in c.detector_stages if d.id not in done)
        for d in dets:                         # a learned detector trains on the train resources
            units.setdefault(d, _Unit(d, "train", costs[d].seconds, ()))
        trains = tuple(t.id for t in c.train_stages if t.id not in done)
        for t in trains:
            units.setdefault(t, _Unit(t, "train", costs[t].seconds, demos + dets))
        before_test = trains + dets
        if c.select_stage and c.select_stage.id not in done:
            n = validation_evaluations(c.strategy, c.config, c.policies) or 0
            shards = n * len(c.tasks) * max(1, math.ceil(ev.val_episodes / ev.shard_episodes) if ev.shard_episodes else 1)
            total = costs[c.select_stage.id].seconds
            keys = tuple(f"{c.select_stage.id}#{i}" for i in range(shards))
            for k in keys:
                units.setdefault(k, _Unit(k, "select", None if total is None else total / shards, trains + dets))
            before_test = keys or trains
        for t in c.test_stages:
            if t.id in done:
                continue
            parts = [sh.id for sh in t.shards if sh.id not in done] if t.shards else [t.id]
            for p in parts:
                units.setdefault(p, _Unit(p, "test", costs[p].seconds, before_test if c.policies else demos + dets))
    return list(units.values())


def wall_seconds(plan, done: set[str], rates, shape: Shape, resumed: dict[str, int] | None = None
                 ) -> tuple[float | None, list[str]]:
    """(the seconds the stages not in ``done`` take on ``shape``, []), or (None, the rates no
    record measured) when a stage's cost is unknown."""
    costs = stage_seconds(plan, done, rates, resumed)
    missing = sorted({st.what for st in costs.values() if st.seconds is None})
    if missing:
        return None, missing
    res = plan.spec.resources
    units = _units(plan, done, costs)
    for u in units:
        r = getattr(res, u.kind)
        if r.cpus > shape.cpus or r.gpus > shape.gpus:
            raise ValueError(f"resources.{u.kind} asks {r.cpus:g} CPUs, {r.gpus:g} GPUs: more than a node of {shape} has")
    free = [[shape.cpus, shape.gpus] for _ in range(shape.nodes)]
    left = {u.key: set(u.after) for u in units}
    waiting_on: dict[str, list[str]] = {}
    for u in units:
        for a in u.after:
            waiting_on.setdefault(a, []).append(u.key)
    by_key = {u.key: u for u in units}
    ready = [u.key for u in units if not left[u.key]]
    running: list[tuple[float, str, int]] = []
    now = 0.0
    while ready or running:
        still = []
        for k in ready:                     # first come, first placed on the first node it fits
            r = getattr(res, by_key[k].kind)
            node = next((i for i, f in enumerate(free) if f[0] >= r.cpus and f[1] >= r.gpus), None)
            if node is None:
                still.append(k)
                continue
            free[node][0] -= r.cpus
            free[node][1] -= r.gpus
            heapq.heappush(running, (now + by_key[k].seconds, k, node))
        ready = still
        if not running:
            break
        now, k, node = heapq.heappop(running)
        r = getattr(res, by_key[k].kind)
        free[node][0] += r.cpus
        free[node][1] += r.gpus
        for w in waiting_on.get(k, []):
            left[w].discard(k)
            if not left[w]:
                ready.append(w)
    return now, []
