"""A validated spec -> cells -> stages.

A cell is one (task or task group, method + options, demos, seed, variation). Its stages:

- ``demos``: one dataset per (task, split, count, seed, variation), shared by every cell that needs
  it (its id is the dataset's file name, so it is generated once);
- ``detector``: where the method's config names a learned detector with no trained file
  (``learned`` / ``learned_box`` without ``learned_path``; its ``train`` entry the training spec),
  the detector trained on renders of the training split's scenes, one per task and spec
  (``methods.perception.learned``), shared by every cell that names it; the evaluations (and a
  training whose own detector it is) get its file;
- ``train``: one stage per policy of the runner (none for runners that do not train);
- ``select``: the checkpoint search on the validation episodes (many evaluations, each recorded);
- ``test``: the selected checkpoints on the test episodes, one stage per task.

An evaluation (test, or one of select's validation evaluations) of more than
``evaluation.shard_episodes`` episodes runs as ``shard`` stages, each a contiguous slice of the
episode indices (an episode's seed and arm depend on its index and the total only, never on the
slicing); a driver-side merge writes the one record, under the evaluation's own id, with the
per-episode results in episode order. A shard's id is its evaluation's id plus its slice.

Every stage id is a hash of everything its result depends on (content addressing), the code's
versions included (each task's ``version``, the demo schema, the runner's ``version``:
harness/sweep/provenance.py): a rerun finds what is done by id, two cells that need the same work share
it, and a bumped version gives new ids, so the affected stages run again. A method config's field
added after results were recorded enters the ids only at a value other than the one that reproduces
the code from before it (``MethodConfig.identity``): adding an option does not orphan those results.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field, replace
from typing import Any

from harness.sweep.provenance import stage_versions
from harness.sweep.resolve import resolve_config
from harness.sweep.spec import Spec, Variation, method_status, option_combos, sim_axis, variation_dict


def digest(obj: Any, n: int = 12) -> str:
    return hashlib.sha1(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:n]


def variant_name(variation: Variation, combo: dict) -> str:
    parts = [variation.name] if variation.name else []
    for k, v in combo.items():
        if k == "alpha" and v == "auto":
            parts.append("auto_alpha")
        elif k == "alpha" and v in (None, "predefined"):
            continue
        else:
            parts.append(f"{k}={v}")
    return ",".join(parts)


@dataclass(frozen=True)
class DemoStage:
    """A demos stage: one dataset, recorded by ``tasks.demos.record_demos``."""
    id: str
    spec: dict                # DemoSpec kwargs, as the record gives them
    filename: str             # DemoSpec(**spec).filename()
    dir: str                  # the run-folder-relative folder the file is recorded in


@dataclass(frozen=True)
class DetectorStage:
    """A detector stage: the learned detector of one task, trained on the training split's renders."""
    id: str
    task: str
    spec: dict                # methods.perception.learned.TrainSpec, as a dict
    dir: str                  # the run-folder-relative folder of detector.pt
    slots: tuple[str, ...]    # the config's detector fields it serves (test_detector, ...)
    training: bool = False    # a slot the training reads (not an evaluation-only field)


@dataclass(frozen=True)
class TrainStage:
    """A train stage: one policy of the cell's runner."""
    id: str
    policy: str


@dataclass(frozen=True)
class SelectStage:
    """The cell's checkpoint selection (its validation evaluations are recorded under eval ids)."""
    id: str


@dataclass(frozen=True)
class Shard:
    """A shard stage of an evaluation: the episodes ``range(*episodes)`` of it."""
    id: str
    episodes: tuple[int, int]


@dataclass(frozen=True)
class TestStage:
    """A test stage: the chosen checkpoints on one task's test episodes, as one stage or as
    ``shards`` merged into its record."""
    __test__ = False          # not a pytest test class
    id: str
    task: str
    shards: tuple[Shard, ...] = ()


@dataclass(frozen=True)
class Cell:
    # frozen: build_plan makes it whole (``_with_stages``), nothing changes it after; its dict
    # fields (variation, options, config, tags, versions, eval_context, identity) stay dicts (they
    # are recorded and hashed as they are): read them, never write into them
    id: str                   # readable: label/tasks/d10/s0[/variant]
    key: str                  # content hash
    method: str               # runner name (or import path)
    label: str                # method key in reports
    method_label: str         # how reports name the method: the runner's ``label``
    tasks: tuple[str, ...]
    demos: int
    seed: int
    variant: str
    table: str
    variation: dict           # fas, nsv, appearance, cameras, sim, test_sim
    options: dict             # method options as the sweep gave them (+ sweep combo)
    config: dict              # the resolved method config (or options + seed when not built)
    profile: str
    strategy: str             # resolved selection strategy
    policies: tuple[str, ...]
    available: bool
    reason: str = ""
    n_seeds_asked: int = 1
    demo_stages: tuple[DemoStage, ...] = ()
    detector_stages: tuple[DetectorStage, ...] = ()
    train_stages: tuple[TrainStage, ...] = ()
    select_stage: SelectStage | None = None
    test_stages: tuple[TestStage, ...] = ()
    eval_context: dict = field(default_factory=dict)
    image_size: int = 128
    tags: dict = field(default_factory=dict)   # the runner's tags() (detector, ...)
    versions: dict = field(default_factory=dict)   # code versions of its stages (stage_versions), by kind
    # what of ``config`` the stage ids are made of (MethodConfig.identity: the config less the
    # fields added since results were recorded that hold their earlier value); None: all of it
    identity: dict | None = None
    # the training stages' part of it (MethodConfig.training_identity: less the evaluation-only
    # fields, e.g. a test-time detector); None: the identity
    training_identity: dict | None = None

    @property
    def config_identity(self) -> dict:
        return self.config if self.identity is None else self.identity

    @property
    def config_training_identity(self) -> dict:
        return self.config_identity if self.training_identity is None else self.training_identity

    def stage_versions(self, kind: str, task: str | None = None) -> dict:
        """The code versions stage ``kind`` of this cell depends on (``task``: a demos stage's)."""
        if kind == "demos":
            return self.versions["demos"][task]
        if kind == "detector":
            return self.versions["detector"][task]
        return self.versions["train"] if kind == "train" else self.versions["run"]

    @property
    def config_hash(self) -> str:
        return digest({"method": self.method, "config": self.config_identity, "variation": self.variation}, 16)

    def stage_ids(self) -> list[str]:
        ids = ([s.id for s in self.demo_stages] + [s.id for s in self.detector_stages]
               + [s.id for s in self.train_stages])
        if self.select_stage:
            ids.append(self.select_stage.id)
        return ids + [i for s in self.test_stages for i in [sh.id for sh in s.shards] + [s.id]]


#: the planned stage kinds, in the order a cell runs them
STAGE_KINDS = ("demos", "detector", "train", "select", "shard", "test")


@dataclass
class Plan:
    spec: Spec
    cells: list[Cell]

    @property
    def runnable(self) -> list[Cell]:
        return [c for c in self.cells if c.available]

    @property
    def skipped(self) -> list[Cell]:
        return [c for c in self.cells if not c.available]

    def stages(self) -> dict[str, dict]:
        """Unique stages of the runnable cells: id -> {"kind", "cells": [cell ids]}."""
        out: dict[str, dict] = {}
        for kind in STAGE_KINDS:     # kinds in this order
            for c in self.runnable:
                lst = {"demos": c.demo_stages, "detector": c.detector_stages, "train": c.train_stages,
                       "select": [c.select_stage] if c.select_stage else [],
                       "shard": [sh for t in c.test_stages for sh in t.shards], "test": c.test_stages}[kind]
                for s in lst:
                    out.setdefault(s.id, {"kind": kind, "cells": []})["cells"].append(c.id)
        return out


def _excluded(spec: Spec, label: str, name: str, tasks: tuple, demos: int, seed: int, vname: str) -> bool:
    for x in spec.exclude:
        if x.method is not None and x.method not in (label, name):
            continue
        if x.task is not None and x.task not in tasks:
            continue
        if x.demos is not None and x.demos != demos:
            continue
        if x.seed is not None and x.seed != seed:
            continue
        if x.variation is not None and x.variation != vname:
            continue
        return True
    return False


def build_plan(spec: Spec) -> Plan:
    g, ev = spec.grid, spec.evaluation
    cells: list[Cell] = []
    seen: set[str] = set()
    for m in g.methods:
        status, cls, reason = method_status(m.name)
        label = m.label or m.name
        policies: tuple[str, ...] = ()
        for task_entry in (m.tasks or g.tasks):
            tasks = (task_entry,) if isinstance(task_entry, str) else tuple(task_entry)
            for combo in option_combos(m):
                for demos in (m.demos or g.demos):
                    for var, sim in ((v, s) for v in g.variations for s in ([v.sim] if v.sim else sim_axis(spec))):
                        seeds = [sd for sd in g.seeds if not _excluded(spec, label, m.name, tasks, demos, sd, var.name)]
                        asked = len(g.seeds)
                        if cls is not None and not cls.seed_matters():
                            seeds, asked = seeds[:1], 1    # the seed changes nothing: one run, at the first seed
                        for seed in seeds:
                            opts = {**m.options, **combo}
                            variation = variation_dict(var, sim)
                            if cls is not None:
                                config, policies, tags, image_size = resolve_config(
                                    cls, spec.profile, opts, seed, variation, ev.image_size)
                            else:
                                config = {**opts, "seed": opts.get("seed", seed), "profile": spec.profile}
                                tags, image_size = {}, ev.image_size or 128
                            variant = variant_name(var, combo)
                            strategy = m.selection or spec.selection.strategy
                            if strategy == "auto":
                                strategy = "best" if len(policies) <= 1 else "coordinate"
                            cell = Cell(
                                id="/".join([label, "+".join(tasks), f"d{demos}", f"s{seed}"] +
                                            ([f"sim={sim}"] if sim != "pybullet" else []) +
                                            ([variant] if variant else [])),
                                key="", method=m.name, label=label,
                                method_label=(cls.label if cls is not None else "") or m.name, tasks=tasks, demos=demos, seed=seed,
                                variant=variant, table=m.table or var.table or spec.table, variation=variation,
                                options=opts, config=config, profile=spec.profile, strategy=strategy,
                                policies=policies, available=status == "available", reason=reason,
                                n_seeds_asked=asked, image_size=image_size, tags=tags,
                                identity=cls.config_cls.identity(config) if cls is not None else None,
                                training_identity=cls.config_cls.training_identity(config) if cls is not None else None,
                                versions=_versions(m.name if cls is not None else None, tasks, bool(policies),
                                                   cls is not None and _trains_detectors(config)))
                            cell = _with_stages(cell, ev)
                            if cell.id in seen:
                                continue
                            seen.add(cell.id)
                            cells.append(cell)
    return Plan(spec=spec, cells=cells)


def _versions(method: str | None, tasks: tuple[str, ...], trains: bool, detectors: bool = False) -> dict:
    # a training depends on its demos' tasks and the runner; what evaluates ("run": selection,
    # tests) also on the tasks' evaluation versions; a learned detector on its task and its code
    out = {"demos": {t: stage_versions("demos", (t,)) for t in tasks} if trains else {},
           "train": stage_versions("train", tasks, method, trains=trains),
           "run": stage_versions("test", tasks, method, trains=trains)}
    if detectors:
        out["detector"] = {t: stage_versions("detector", (t,)) for t in tasks}
    return out


def _trains_detectors(config: dict) -> bool:
    from methods.perception.learned import trained_slots
    return bool(trained_slots(config))


def detector_stages(c: Cell) -> tuple[DetectorStage, ...]:
    """The learned detectors cell ``c`` needs trained: one stage per task and training spec (the
    slots that ask for the same spec share it). A training that reads a learned detector itself
    (its ``detector``, not the evaluation-only ``test_detector``) needs one task's."""
    from methods.perception.learned import slot_train_spec, trained_slots
    slots = trained_slots(c.config)
    if not slots:
        return ()
    in_training = {s for s in slots if c.policies and (c.training_identity is None or s in c.training_identity)}
    if in_training and len(c.tasks) > 1:
        from harness.cli.errors import InputError
        raise InputError(f"{c.method}: {sorted(in_training)[0]} learned: a training on several tasks cannot read "
                         "one learned detector; name it as the test-time detector (test_detector) or train per task")
    out: dict[str, DetectorStage] = {}
    for t in c.tasks:
        for slot in slots:
            spec = slot_train_spec(c.config, slot, t, c.variation["sim"], c.image_size, c.variation["appearance"])
            sid = "detector-" + digest({"spec": spec, "versions": c.versions["detector"][t]})
            got = out.get(sid)
            out[sid] = DetectorStage(id=sid, task=t, spec=spec, dir=f"detectors/{sid}",
                                     slots=(got.slots if got else ()) + (slot,),
                                     training=(got.training if got else False) or slot in in_training)
    return tuple(out.values())


def _with_stages(c: Cell, ev) -> Cell:
    """``c`` with its key, evaluation context and stages (a Cell is frozen: a new one)."""
    # the code versions are part of every key: a bumped task, demo schema or runner version
    # gives new stage ids, so a sweep redoes what it affects instead of reusing old records
    # the test simulator keys the test stages only: a cross-simulator cell shares its training and
    # validation (checkpoint selection) with the cell that tests where it trains
    dets = detector_stages(c) if c.available else ()
    eval_context = {"method": c.method, "config": c.config_identity,
                    "variation": {k: v for k, v in c.variation.items() if k != "test_sim"},
                    "image_size": c.image_size, "versions": c.versions["run"]}
    if dets:                    # the learned detectors the evaluations read (none: the ids as before)
        eval_context["detectors"] = sorted(d.id for d in dets)
    trains = bool(c.policies)
    key = digest({"ctx": eval_context, "tasks": c.tasks, "demos": c.demos if trains else None,
                  "strategy": c.strategy if trains else None,
                  "eval": [ev.val_episodes, ev.val_seed, ev.test_episodes, ev.test_seed, ev.demo_seed, ev.max_steps]})
    demo_stages: list[DemoStage] = []
    train_stages: list[TrainStage] = []
    select_stage = None
    if trains:
        ds_ids = []
        for t in c.tasks:
            spec = dict(task=t, split="train", num=c.demos, seed=ev.demo_seed, fas=c.variation["fas"],
                        nsv=c.variation["nsv"], appearance=c.variation["appearance"],
                        cameras=tuple(c.variation["cameras"]), image_size=c.image_size, sim=c.variation["sim"])
            from tasks.demos import DemoSpec
            fname = DemoSpec(**spec).filename()
            dv = c.versions["demos"][t]
            # the file's name holds the schema; the task's version names its folder, so that a new
            # version records new demos instead of finding the old file
            sid = f"demos-{fname[:-3]}-t{dv['tasks'][t]}s{dv['demo_schema']}"
            demo_stages.append(DemoStage(id=sid, spec=spec, filename=fname, dir=f"datasets/{t}-v{dv['tasks'][t]}"))
            ds_ids.append(sid)
        own = sorted(d.id for d in dets if d.training)   # a detector the training itself reads
        for p in c.policies:
            train_stages.append(TrainStage(id="train-" + digest({"method": c.method, "config": c.config_training_identity,
                                                                "datasets": ds_ids, "policy": p,
                                                                "versions": c.versions["train"],
                                                                **({"detectors": own} if own else {})}),
                                           policy=p))
        select_stage = SelectStage(id="select-" + digest({"ctx": eval_context, "train": [s.id for s in train_stages],
                                                          "tasks": c.tasks, "strategy": c.strategy,
                                                          "val": [ev.val_episodes, ev.val_seed]}))
        base = select_stage.id
    else:
        base = digest(eval_context)
    test_stages = []
    for t in c.tasks:
        sid = "test-" + digest({"base": base, "task": t, "test": [ev.test_episodes, ev.test_seed],
                                "sim": c.variation["test_sim"]})
        test_stages.append(TestStage(id=sid, task=t, shards=shards(sid, ev.test_episodes, ev.shard_episodes)))
    return replace(c, key=key, eval_context=eval_context, demo_stages=tuple(demo_stages), detector_stages=dets,
                   train_stages=tuple(train_stages), select_stage=select_stage, test_stages=tuple(test_stages))


def shard_slices(episodes: int, per_shard: int) -> list[tuple[int, int]]:
    """``range(episodes)`` as contiguous, near-equal slices of at most ``per_shard`` episodes
    (longer ones first); one slice when ``per_shard`` is 0 or covers them all."""
    n = max(1, min(episodes, -(-episodes // per_shard) if per_shard > 0 else 1))
    q, r = divmod(episodes, n)
    bounds = [0]
    for k in range(n):
        bounds.append(bounds[-1] + q + (k < r))
    return list(zip(bounds, bounds[1:]))


def shards(sid: str, episodes: int, per_shard: int) -> tuple[Shard, ...]:
    """The shard stages of evaluation ``sid`` (none when it runs as one stage)."""
    slices = shard_slices(episodes, per_shard)
    return () if len(slices) == 1 else tuple(Shard(id=f"shard-{sid}-{a}-{b}", episodes=(a, b)) for a, b in slices)


def eval_id(cell: Cell, candidate: dict, task: str, split: str, episodes: int, seed) -> str:
    """A validation evaluation of ``candidate`` ({policy: {"train": id, "step": n}})."""
    return "eval-" + digest({"ctx": cell.eval_context, "candidate": candidate, "task": task, "split": split,
                             "episodes": episodes, "seed": seed})


def plan_json(plan: Plan, done: set[str], failed: set[str]) -> dict:
    stages = plan.stages()
    cells = []
    for c in plan.cells:
        ids = c.stage_ids() if c.available else []
        cells.append({
            "id": c.id, "key": c.key, "method": c.method, "label": c.label, "tasks": list(c.tasks),
            "demos": c.demos, "seed": c.seed, "variant": c.variant, "table": c.table,
            "variation": c.variation, "options": c.options, "strategy": c.strategy if c.policies else None,
            "policies": list(c.policies), "available": c.available, "reason": c.reason,
            "config_hash": c.config_hash, "versions": c.versions,
            "stages": [{"id": s, "kind": stages[s]["kind"], "done": s in done, "failed": s in failed}
                       for s in ids],
            "status": cell_status(c, done, failed),
        })
    kinds: dict[str, dict] = {}
    for sid, s in stages.items():
        k = kinds.setdefault(s["kind"], {"total": 0, "done": 0, "failed": 0})
        k["total"] += 1
        k["done"] += sid in done
        k["failed"] += sid in failed and sid not in done
    return {"name": plan.spec.name, "profile": plan.spec.profile, "cells": cells,
            "counts": {"cells": len(plan.cells), "runnable": len(plan.runnable), "skipped": len(plan.skipped),
                       "cells_done": sum(1 for c in cells if c["status"] == "done"),
                       "stages": kinds}}


def cell_status(c: Cell, done: set[str], failed: set[str], running: set[str] = frozenset()) -> str:
    if not c.available:
        return "skipped"
    ids = c.stage_ids()
    if all(s in done for s in ids) or all(s.id in done for s in c.test_stages):
        return "done"
    if any(s in failed and s not in done for s in ids):
        return "failed"
    if any(s in running for s in ids):
        return "running"
    return "queued"


def skipped_reasons(plan: Plan) -> dict[str, list[str]]:
    """The skipped cells' ids by the reason they were skipped."""
    reasons: dict[str, list[str]] = {}
    for c in plan.skipped:
        reasons.setdefault(c.reason, []).append(c.id)
    return reasons
