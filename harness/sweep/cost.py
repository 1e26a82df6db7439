"""What a sweep will cost before it runs: CPU-hours and GPU-hours per stage kind, estimated from
the stage timings that earlier runs measured (their records' ``wall_s``).

Rates, each the median over the records that measured it of a record's seconds per unit (a
record measured on a loaded machine, e.g. beside another sweep, does not set the rate; a record
that several committed runs share, a stage id copied between run folders, counts once):
- demos: seconds per recorded demo, by image size and simulator (what a demo's recording cost
  depends on; records from before the simulator was recorded ran on PyBullet, the only one then);
- train: seconds per training step, by method and profile (times the config's ``steps``);
- detector (a learned detector's training stage): seconds per rendered training episode, by
  simulator and image size, plus seconds per training step, by image size, pooling factor, width
  and batch, from detector records and from the detector trainings committed beside them
  (``results/*/*.json`` of the learned detector's format, as ``harness detector train --json``
  writes them);
- evaluation: seconds per episode, by method and profile, from test, shard and validation records
  (a selection costs its validation evaluations: counted by running the selection strategy itself
  on the checkpoints the config will save, with a constant score).
Records come from the run folder (a resumed sweep) and from the measured runs committed under
``results/*/records``. A method with no measured rate of its own takes the rate of the method
its runner names in ``rates_of`` (an ablation preset of VoxAct-B trains and evaluates the same
network: ``voxact_b``'s rate), and the estimate names every rate it borrowed so. A stage with no
measured rate, its own or a stand-in's, is reported as unmeasured, never guessed.
A stage's hours are its seconds times the CPUs (GPUs) the sweep's ``resources`` give its kind.
"""
from __future__ import annotations

import glob
import json
import os
from collections import defaultdict
import statistics
from dataclasses import dataclass, field
from typing import NamedTuple

from harness.evaluation import select as selection

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
KINDS = ("demos", "detector", "train", "select", "test")


@dataclass
class Rates:
    """Measured seconds per unit: key -> [(seconds, units), ...]."""
    samples: dict[tuple, list[tuple[float, float]]] = field(default_factory=lambda: defaultdict(list))

    def add(self, key: tuple, seconds: float, units: float) -> None:
        if seconds > 0 and units > 0:
            self.samples[key].append((seconds, units))

    def per_unit(self, key: tuple) -> float | None:
        got = [s / u for s, u in self.samples.get(key, ()) if u > 0]
        return statistics.median(got) if got else None


def stand_in(method: str) -> str | None:
    """The registered method whose rates stand in for ``method``'s (its runner's ``rates_of``)."""
    from methods.runner import REGISTRY
    cls = REGISTRY.get(method)
    other = getattr(cls, "rates_of", None)
    return other if other in REGISTRY and other != method else None


def rate(rates: Rates, kind: str, method: str, profile: str) -> tuple[float | None, str | None]:
    """Seconds per unit of ``kind`` ("train": a step, "episode": an evaluation episode) for
    ``method`` at ``profile``, and the stand-in whose rate it is (None: its own, or none measured)."""
    own = rates.per_unit((kind, method, profile))
    if own is not None:
        return own, None
    other = stand_in(method)
    got = rates.per_unit((kind, other, profile)) if other else None
    return (got, other) if got is not None else (None, None)


def record_dirs(run_dir: str | None) -> list[str]:
    dirs = sorted(glob.glob(os.path.join(ROOT, "results", "*", "records")))
    if run_dir and os.path.isdir(os.path.join(run_dir, "records")):
        dirs.append(os.path.join(run_dir, "records"))
    return dirs


def _detector_rates(rates: Rates, spec: dict, training: dict) -> None:
    """A learned detector's training (its record's ``training``, or the file ``detector train``
    wrote): rendering per episode, training per step."""
    rates.add(("detector_render", spec.get("sim", "pybullet"), int(spec["image_size"])),
              float(training.get("render_s") or 0.0), int(spec["episodes"]))
    rates.add(("detector_step", *_detector_step_key(spec)), float(training.get("train_s") or 0.0),
              int(training.get("trained_steps", spec["steps"])))


def _detector_step_key(spec: dict) -> tuple:
    return int(spec["image_size"]), int(spec["factor"]), int(spec["width"]), int(spec["batch_size"])


def measured_rates(dirs: list[str]) -> Rates:
    rates = Rates()
    seen: set[str] = set()            # a record's file name is its stage id: one measurement
    for path in sorted(glob.glob(os.path.join(ROOT, "results", "*", "*.json"))):   # committed detector trainings
        try:
            r = json.load(open(path))
        except (OSError, ValueError):
            continue
        if isinstance(r, dict) and r.get("format") == "learned_detector/1" and "spec" in r:
            _detector_rates(rates, r["spec"], r)
    for d in dirs:
        for path in sorted(glob.glob(os.path.join(d, "*.json"))):
            if os.path.basename(path) in seen:
                continue
            seen.add(os.path.basename(path))
            try:
                r = json.load(open(path))
            except (OSError, ValueError):
                continue
            stage, wall = r.get("stage"), float(r.get("wall_s") or 0.0)
            if stage == "demos":
                spec = r["spec"]
                rates.add(("demos", int(spec.get("image_size", 128)), spec.get("sim", "pybullet")), wall,
                          r.get("demos_recorded", 0))
            elif stage == "detector":
                _detector_rates(rates, r["spec"], r)
            elif stage == "train":     # a resumed training's wall_s covers the steps after its last resume
                steps = (r.get("config") or {}).get("steps", 0)
                resumed_at = (r.get("training") or {}).get("resumed_at") or [0]
                rates.add(("train", r.get("method"), r.get("profile")), wall, steps - int(resumed_at[-1]))
            elif stage in ("test", "shard", "eval") and not r.get("shards"):   # a merged test: its shards count
                rates.add(("episode", r.get("method"), r.get("profile")), wall, len(r.get("episodes") or []))
    return rates


def _checkpoints(config: dict) -> list[dict]:
    """The steps a training run of ``config`` saves a checkpoint at (every ``checkpoint_every``
    steps and the last)."""
    steps, every = int(config.get("steps", 0)), int(config.get("checkpoint_every", 0) or 0)
    if steps <= 0:
        return []
    got = list(range(every, steps + 1, every)) if every > 0 else []
    if not got or got[-1] != steps:
        got.append(steps)
    return [{"step": s} for s in got]


def validation_evaluations(strategy: str, config: dict, policies: tuple[str, ...]) -> int | None:
    """How many validation evaluations the selection asks for (the strategy run with a constant
    score: ties go to the later checkpoint, as they do in a real run); None when the config does
    not say which checkpoints it saves (a method without ``steps``)."""
    if not policies or strategy == "latest":
        return 0
    ckpts = {p: _checkpoints(config) for p in policies}
    if not all(ckpts.values()):
        return None
    return selection.select(strategy, ckpts, lambda cands: [0.0] * len(cands)).cost


@dataclass
class Estimate:
    cpu_h: dict[str, float]
    gpu_h: dict[str, float]
    unmeasured: list[str]
    stages: int
    borrowed: list[str] = field(default_factory=list)   # "train M P (S's rate)": a stand-in's rate

    @property
    def total_cpu_h(self) -> float:
        return sum(self.cpu_h.values())

    @property
    def total_gpu_h(self) -> float:
        return sum(self.gpu_h.values())

    def text(self) -> str:
        parts = ", ".join(f"{k} {self.cpu_h[k]:.2f}" for k in KINDS if self.cpu_h.get(k))
        line = (f"cost estimate for the {self.stages} stages not done: {self.total_cpu_h:.2f} CPU-hours"
                + (f" ({parts})" if parts else "") + f", {self.total_gpu_h:.2f} GPU-hours, from measured stage timings")
        if self.borrowed:
            line += f"; at a stand-in's rate (the runner's rates_of): {', '.join(self.borrowed)}"
        if self.unmeasured:
            line += f"; not counted, no measured rate: {', '.join(self.unmeasured)}"
        return line

    def as_dict(self) -> dict:
        return {"cpu_hours": self.cpu_h, "gpu_hours": self.gpu_h, "total_cpu_hours": self.total_cpu_h,
                "total_gpu_hours": self.total_gpu_h, "unmeasured": self.unmeasured, "borrowed": self.borrowed,
                "stages": self.stages}


class StageCost(NamedTuple):
    kind: str                  # demos, train, select, test, or shard (a sharded test's part)
    seconds: float | None      # worker-seconds; None where no record measured the rate it needs
    what: str                  # the rate it needs, e.g. "train act cpu"
    stand_in: str | None = None   # the method whose rate it borrowed (the runner's rates_of)


def resumed_steps(plan, done: set[str], run_dir: str | None) -> dict[str, int]:
    """The train (and detector) stages not done that a stopped training left a resume file for in
    ``run_dir``: stage id -> the step it resumes after (``methods/resume.py``)."""
    if not run_dir or not any(os.path.isdir(os.path.join(run_dir, d)) for d in ("checkpoints", "detectors")):
        return {}                      # nothing trained here yet (and no torch import for the dry run)
    from methods.resume import stopped_step
    out = {}
    for c in plan.runnable:
        for d in c.detector_stages:
            if d.id not in done and d.id not in out:
                step = stopped_step(os.path.join(run_dir, d.dir), "detector")
                if step:
                    out[d.id] = step
        for t in c.train_stages:
            if t.id not in done and t.id not in out:
                step = stopped_step(os.path.join(run_dir, "checkpoints", t.id), t.policy)
                if step:
                    out[t.id] = step
    return out


def stage_seconds(plan, done: set[str], rates: Rates, resumed: dict[str, int] | None = None) -> dict[str, StageCost]:
    """Each planned stage not in ``done``: what it will cost (``StageCost``). The seconds are
    ``None`` where no record measured that rate, the method's or its stand-in's. A train stage in
    ``resumed`` (``resumed_steps``) costs the steps it has left. A selection's seconds are
    its validation evaluations'; a sharded test's are its shards' (the shards are stages of their
    own, kind "shard"; the merge itself costs nothing)."""
    ev = plan.spec.evaluation
    out: dict[str, StageCost] = {}

    def times(r: float | None, units: float) -> float | None:
        return None if r is None else r * units

    for c in plan.runnable:
        for d in c.demo_stages:
            if d.id in done or d.id in out:
                continue
            sim = d.spec["sim"]
            r = rates.per_unit(("demos", c.image_size, sim))
            out[d.id] = StageCost("demos", times(r, d.spec["num"]), f"demos at {c.image_size} px on {sim}")
        for d in c.detector_stages:
            if d.id in done or d.id in out:
                continue
            sp = d.spec
            render = rates.per_unit(("detector_render", sp["sim"], int(sp["image_size"])))
            step = rates.per_unit(("detector_step", *_detector_step_key(sp)))
            left = max(0, int(sp["steps"]) - (resumed or {}).get(d.id, 0))
            secs = None if render is None or step is None else render * int(sp["episodes"]) + step * left
            out[d.id] = StageCost("detector", secs, f"learned detector at {sp['image_size']} px on {sp['sim']} "
                                                    f"(factor {sp['factor']}, width {sp['width']}, batch {sp['batch_size']})")
        train, train_from = rate(rates, "train", c.method, c.profile)
        for t in c.train_stages:
            if t.id not in done and t.id not in out:
                left = c.config.get("steps", 0) - (resumed or {}).get(t.id, 0)
                out[t.id] = StageCost("train", times(train, max(0, left)), f"train {c.method} {c.profile}", train_from)
        episode, episode_from = rate(rates, "episode", c.method, c.profile)
        what = f"evaluation {c.method} {c.profile}"
        if c.select_stage and c.select_stage.id not in done and c.select_stage.id not in out:
            n = validation_evaluations(c.strategy, c.config, c.policies)
            if n is None:
                out[c.select_stage.id] = StageCost("select", None, f"checkpoints of {c.method} (its config has no steps)")
            else:
                out[c.select_stage.id] = StageCost("select", 0.0 if n == 0 else
                                                      times(episode, n * ev.val_episodes * len(c.tasks)), what, episode_from)
        for t in c.test_stages:
            if t.id in done or t.id in out:
                continue
            if t.shards:
                out[t.id] = StageCost("test", 0.0, what, episode_from)
                for sh in t.shards:
                    if sh.id not in done and sh.id not in out:
                        a, b = sh.episodes
                        out[sh.id] = StageCost("shard", times(episode, b - a), what, episode_from)
            else:
                out[t.id] = StageCost("test", times(episode, ev.test_episodes), what, episode_from)
    return out


def stage_estimates(plan, done: set[str], rates: Rates) -> dict[str, float | None]:
    """Each stage not in ``done``: the worker-seconds the whole stage is expected to take (a
    stopped training's too: its record's time covers all its segments), None where a rate is
    unmeasured. A sharded test's is the sum of its shards' (its record's wall_s is theirs), a
    selection's that of its validation evaluations."""
    stages = stage_seconds(plan, done, rates)
    out = {sid: st.seconds for sid, st in stages.items()}
    for c in plan.runnable:
        for t in c.test_stages:
            if t.id in out and t.shards:
                parts = [stages[sh.id].seconds if sh.id in stages else None for sh in t.shards]
                out[t.id] = None if any(p is None for p in parts) else sum(parts)
    return out


def estimate(plan, done: set[str], rates: Rates, resumed: dict[str, int] | None = None) -> Estimate:
    spec = plan.spec
    res = {"demos": spec.resources.demos, "detector": spec.resources.train, "train": spec.resources.train,
           "select": spec.resources.select, "test": spec.resources.test}
    cpu: dict[str, float] = defaultdict(float)
    gpu: dict[str, float] = defaultdict(float)
    missing: set[str] = set()
    stages = stage_seconds(plan, done, rates, resumed)
    borrowed: set[str] = set()
    for st in stages.values():
        kind = "test" if st.kind == "shard" else st.kind
        if st.stand_in:
            borrowed.add(f"{st.what} ({st.stand_in}'s rate)")
        if st.seconds is None:
            missing.add(st.what)
            continue
        cpu[kind] += st.seconds * res[kind].cpus / 3600.0
        gpu[kind] += st.seconds * res[kind].gpus / 3600.0
    # a sharded test counts once, as its shards (the merge is a stage id, not a second evaluation)
    n = sum(1 for st in stages.values() if st.kind != "shard")
    return Estimate(dict(cpu), dict(gpu), sorted(missing), n, sorted(borrowed))


def trial_seconds(cells, val_episodes: int, rates: Rates) -> tuple[float | None, list[str]]:
    """One tuning trial's worker-seconds at most (no pruning): its training stages, plus a
    validation evaluation of every checkpoint they save; ``None`` when a rate is unmeasured
    (named in the list). Demos are left out: a study records them once, shared by every trial."""
    total, missing = 0.0, []
    for c in cells:
        (train, _), (episode, _) = rate(rates, "train", c.method, c.profile), rate(rates, "episode", c.method, c.profile)
        if train is None:
            missing.append(f"train {c.method} {c.profile}")
        if episode is None:
            missing.append(f"evaluation {c.method} {c.profile}")
        if train is None or episode is None:
            continue
        n_ck = len(_checkpoints(c.config))
        total += len(c.train_stages) * (train * c.config.get("steps", 0) + n_ck * val_episodes * episode * len(c.tasks))
    return (None if missing else total), sorted(set(missing))
