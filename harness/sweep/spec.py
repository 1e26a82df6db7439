"""Sweep specifications: the typed, validated models of a sweep file (harness/sweep/load.py reads
one, applies its profile and overrides, and turns a validation error into one line).

A sweep file holds a grid (tasks x methods x demo counts x seeds x variations, with per-method
options and option sweeps such as alpha), exclusions, the evaluation protocol, the checkpoint
selection strategy, resources per stage and per-profile overrides. The models check a value's
type (pydantic) and what it means (their validators: a known task, camera, simulator or method;
options that make the method's config), so everything is validated before anything runs.

Methods: a registered runner name or ``package.module:ClassName`` (a runner outside this project).
Anything else is an error.

A method's options may come from a tuning study (``harness tune``): ``{name: act, options_from:
runs/tune_act/best.yaml}`` takes the best trial's options, under the entry's own ``options`` (and
its ``sweep`` axes). The file is read once, when the spec is validated: what it gave is kept in the
entry's ``tuned`` (the study, its best value, the options), so the run folder's resolved spec
says which study the values came from and stays the same when the file later changes.
"""
from __future__ import annotations

import os
import re
from typing import Annotated, Any, Literal

import yaml
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, field_validator, model_validator
from pydantic_core import PydanticCustomError

from reports.schema import TABLE_IDS  # noqa: F401  (the report tables a results row may feed)

PROFILES = ("smoke", "cpu", "paper")
STRATEGIES = ("auto", "coordinate", "latest", "full_grid", "best")
NAME_RE = re.compile(r"^[A-Za-z0-9_.-]+$")


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


# ------------------------------------------------------------------ checks of meaning
# The models' validators check what a value means (a task, a camera, a method that exists; a
# method's options that make a config) where pydantic has checked its type. Each failure is one
# ``meaning`` error: :func:`validation_message` writes its path as pydantic's location of the
# model or field plus the error's own ``at`` (an item of a list, or a path from the spec's top
# for a check of the whole spec).
def meaning(msg: str, at: str = "") -> PydanticCustomError:
    return PydanticCustomError("meaning", "{msg}", {"msg": msg, "at": at})


def _known_name(value: str | None, known, what: str, at: str = "") -> None:
    if value is not None and value not in known:
        raise meaning(f"unknown {what} {value!r}; known: {', '.join(known)}", at)


def _backends():
    from tasks.sim import BACKENDS
    return BACKENDS


def _a_simulator(sim: str) -> str:
    _known_name(sim, _backends(), "simulator")
    return sim


def _a_table(table: str) -> str:
    _known_name(table, TABLE_IDS, "table")
    return table


#: a simulator backend's name (tasks.sim.BACKENDS) and a report table's (reports.schema.TABLE_IDS)
SimName = Annotated[str, AfterValidator(_a_simulator)]
TableName = Annotated[str, AfterValidator(_a_table)]


def _check_tasks(tasks: list) -> None:
    """A task list: at least one entry, each a known task or a non-empty group of known tasks."""
    from tasks.registry import TASK_NAMES
    if not tasks:
        raise meaning("at least one task is needed")
    for i, t in enumerate(tasks):
        group = [t] if isinstance(t, str) else t
        if not group:
            raise meaning("an empty task group", f"[{i}]")
        for j, name in enumerate(group):
            _known_name(name, TASK_NAMES, "task", f"[{i}]" if isinstance(t, str) else f"[{i}][{j}]")


def _check_demo_counts(demos: list[int] | None) -> None:
    for i, d in enumerate(demos or ()):
        if d <= 0:
            raise meaning(f"demo counts are positive, got {d}", f"[{i}]")


class Variation(Strict):
    """Variation knobs of a cell's data and evaluation (the report's ``variant`` is ``name``)."""
    name: str = ""
    fas: bool = False                 # fixed roles: right acting, left stabilizing
    nsv: bool = False                 # no size variation
    appearance: str | None = None     # a task appearance, or "random" (checked against the grid's tasks)
    cameras: list[str] = Field(default_factory=lambda: ["front", "left_wrist", "right_wrist"])
    sim: SimName | None = None        # train and validate on this simulator only (default: each of grid.sims)
    test_sim: SimName | None = None   # test on this simulator (default: the one the cell trains on)
    table: TableName | None = None    # report table override for this variation

    @field_validator("cameras")
    @classmethod
    def _cameras(cls, cameras):
        from tasks.scene import CAMERA_NAMES
        if not cameras:
            raise meaning("at least one camera is needed")
        for j, c in enumerate(cameras):
            _known_name(c, CAMERA_NAMES, "camera", f"[{j}]")
        return cameras



class MethodEntry(Strict):
    name: str
    label: str | None = None          # the method key in reports (default: name)
    options: dict[str, Any] = Field(default_factory=dict)         # the method config's fields
    options_from: str | None = None   # a tune study's best.yaml: its options, under ``options``
    tuned: dict[str, Any] | None = None   # filled from options_from: {study, value, options, ...}
    sweep: dict[str, list[Any]] = Field(default_factory=dict)     # option -> values (a grid axis)
    demos: list[int] | None = None    # restrict this method to these demo counts
    tasks: list[str | list[str]] | None = None   # restrict / replace the task list
    selection: Literal["auto", "coordinate", "latest", "full_grid", "best"] | None = None
    table: TableName | None = None

    @field_validator("name")
    @classmethod
    def _name(cls, name):
        status, _, msg = method_status(name)
        if status == "unknown":
            raise meaning(msg)
        return name

    @field_validator("tasks")
    @classmethod
    def _tasks(cls, tasks):
        if tasks is not None:
            _check_tasks(tasks)
        return tasks

    @field_validator("demos")
    @classmethod
    def _demos(cls, demos):
        _check_demo_counts(demos)
        return demos

    @model_validator(mode="after")
    def _sweep_and_tuned_options(self):
        for k, vals in self.sweep.items():
            if not vals:
                raise meaning("at least one value is needed", f".sweep.{k}")
            if k in self.options:
                raise meaning("also set in options; pick one", f".sweep.{k}")
        # options_from read into tuned once (an entry that has tuned keeps it: a run folder's
        # resolved spec says which study its values came from), merged under options; a sweep axis wins
        if self.tuned is None and self.options_from is not None:
            self.tuned = read_best(self.options_from, self.name)
        if self.tuned is not None:
            tuned = self.tuned.get("options")
            if not isinstance(tuned, dict):
                raise meaning("expected a mapping of the method's options", ".tuned.options")
            self.options = {**{k: v for k, v in tuned.items() if k not in self.sweep}, **self.options}
        return self


class Grid(Strict):
    tasks: list[str | list[str]]      # a list item is a task group: one policy for all, tested per task
    methods: list[MethodEntry]
    demos: list[int] = Field(default_factory=lambda: [10])
    seeds: list[int] = Field(default_factory=lambda: [0])
    variations: list[Variation] = Field(default_factory=lambda: [Variation()])
    sims: list[SimName] | None = None   # simulator axis: demos, training and validation on each (default: [spec.sim])

    @field_validator("tasks")
    @classmethod
    def _tasks(cls, tasks):
        _check_tasks(tasks)
        return tasks

    @field_validator("demos", "seeds")
    @classmethod
    def _values(cls, vals):
        if not vals:
            raise meaning("at least one value is needed")
        if len(set(vals)) != len(vals):
            raise meaning(f"repeated values {vals}")
        return vals

    @field_validator("demos")
    @classmethod
    def _demos(cls, demos):
        _check_demo_counts(demos)
        return demos

    @field_validator("methods")
    @classmethod
    def _methods(cls, methods):
        if not methods:
            raise meaning("at least one method is needed")
        return methods

    @field_validator("variations")
    @classmethod
    def _variation_names(cls, variations):
        names = []
        for i, v in enumerate(variations):
            if v.name in names:
                raise meaning(f"variation {v.name!r} is listed twice", f"[{i}].name")
            names.append(v.name)
        return variations

    @field_validator("sims")
    @classmethod
    def _sims(cls, sims):
        if sims is not None:
            if not sims or len(set(sims)) != len(sims):
                raise meaning(f"at least one simulator, none repeated; got {sims}")
        return sims

    @model_validator(mode="after")
    def _appearances(self):
        """A variation's appearance is one every task of the grid has (or "random"); a task whose
        appearances are its object's colour takes none (sweeps run the official colours)."""
        from tasks.registry import get_task
        for i, v in enumerate(self.variations):
            at = f".variations[{i}].appearance"
            if v.appearance not in (None, "random"):
                for t in _all_tasks(self.tasks):
                    apps = get_task(t).appearances
                    if v.appearance not in apps:
                        raise meaning(f"{v.appearance!r} is not an appearance of {t}; known: {', '.join(apps)}, random", at)
            if v.appearance is not None:
                for t in _all_tasks(self.tasks):
                    if get_task(t).appearance_is_colour:
                        raise meaning(f"{t}'s appearances are its object's colour, which the official colours "
                                      f"draw per episode", at)
        return self


class Exclusion(Strict):
    method: str | None = None         # a method label or name (checked against the grid's)
    task: str | None = None
    demos: int | None = None
    seed: int | None = None
    variation: str | None = None      # a variation name (checked against the grid's)

    @field_validator("task")
    @classmethod
    def _task(cls, task):
        from tasks.registry import TASK_NAMES
        _known_name(task, TASK_NAMES, "task")
        return task


class Evaluation(Strict):
    val_episodes: int = Field(25, ge=0)
    test_episodes: int = Field(25, ge=1)
    val_seed: int | None = None       # base of the val seed stream (default 43)
    test_seed: int | None = None      # base of the test seed stream (default 88)
    demo_seed: int | None = None      # base of the training demos' seed stream (default 0)
    image_size: int = Field(128, ge=8)   # cameras' resolution; a config with an image_size field uses its own
    max_steps: int | None = Field(None, ge=1)   # cap on policy steps per episode (default: the task's horizon)
    # episodes per Ray stage: a longer evaluation (test or validation) runs as near-equal contiguous
    # shards of the episode seeds, merged into one record (0: one stage per evaluation)
    shard_episodes: int = Field(5, ge=0, strict=True)
    # MP4s of this many test episodes per cell and task, failures first (harness/evaluation/video.py), under RUN/videos/
    videos: int = Field(0, ge=0, strict=True)
    # a video frame every this many control steps (2: 10 frames a second of the 20 Hz control)
    video_every: int = Field(2, ge=1, strict=True)
    # an episode still running after this many seconds ends as `timeout` (null: no limit)
    episode_timeout_s: float | None = Field(900.0, gt=0)


class Selection(Strict):
    strategy: Literal["auto", "coordinate", "latest", "full_grid", "best"] = "auto"


class Resource(Strict):
    cpus: float = Field(1.0, ge=0)
    gpus: float = Field(0.0, ge=0)
    memory_gb: float | None = Field(None, gt=0)


class Resources(Strict):
    demos: Resource = Field(default_factory=Resource)
    train: Resource = Field(default_factory=Resource)
    select: Resource = Field(default_factory=Resource)
    test: Resource = Field(default_factory=Resource)


class Spec(Strict):
    name: str
    description: str = ""
    profile: Literal["smoke", "cpu", "paper"] = "smoke"
    sim: SimName = "pybullet"         # the simulator backend (grid.sims makes it an axis)
    table: TableName = "sim-results"
    grid: Grid
    exclude: list[Exclusion] = Field(default_factory=list)
    evaluation: Evaluation = Field(default_factory=Evaluation)
    selection: Selection = Field(default_factory=Selection)
    resources: Resources = Field(default_factory=Resources)
    retries: int = Field(2, ge=0)     # re-runs of a stage whose worker died (or stalled)
    # a worker stage that shows no progress (no finished episode, no change in its output folder)
    # for this many seconds is cancelled and retried as a dead worker is (null: never)
    stall_s: float | None = Field(1800.0, gt=0)
    output: str | None = None         # default runs/<name>

    @field_validator("name")
    @classmethod
    def _name(cls, name):
        if not NAME_RE.match(name):
            raise meaning(f"{name!r} may hold only letters, digits, '_', '-', '.'")
        return name

    @model_validator(mode="after")
    def _methods_make_configs(self):
        """Every method's options, with each combination of its sweep axes and each variation,
        make a config of its runner; its selection strategy suits the policies it trains."""
        from harness.sweep.resolve import resolve_config
        from methods.config import ConfigError
        from methods.runner import get_runner
        g = self.grid
        for i, m in enumerate(g.methods):
            where = f"grid.methods[{i}]"
            cls = get_runner(m.name)
            policies: tuple = ()
            for combo in option_combos(m):
                for v in g.variations:
                    var = variation_dict(v, v.sim or sim_axis(self)[0])
                    try:
                        config, policies, _, size = resolve_config(cls, self.profile, {**m.options, **combo}, g.seeds[0],
                                                                   var, self.evaluation.image_size)
                    except ConfigError as e:
                        field, _, msg = str(e).partition(":")
                        sect = "sweep" if field in combo or (field == "auto_alpha" and "alpha" in combo) else "options"
                        raise meaning(msg.lstrip(), f"{where}.{sect}.{field}") from None
                    except (TypeError, ValueError) as e:
                        raise meaning(str(e), f"{where}.options") from None
                    _learned_detectors_train(m, g, config, var, size, where)
            strategy = m.selection or self.selection.strategy
            if strategy == "best" and len(policies) > 1:
                raise meaning(f"'best' is for single-policy methods; {m.name} trains {', '.join(policies)}: use "
                              f"coordinate, full_grid or latest", f"{where}.selection" if m.selection else "selection.strategy")
            if policies and strategy not in ("latest",) and self.evaluation.val_episodes == 0:
                raise meaning(f"checkpoint selection {strategy!r} needs validation episodes (or selection.strategy: "
                              f"latest)", "evaluation.val_episodes")
        return self

    @model_validator(mode="after")
    def _exclusions_name_the_grid(self):
        """An exclusion's method is one of the grid's (a method the grid does not run excludes
        nothing, as when an override narrowed grid.methods; a name that is no method is a typo);
        its variation is one of the grid's."""
        labels = {x for m in self.grid.methods for x in (m.label or m.name, m.name)}
        names = [v.name for v in self.grid.variations]
        for i, x in enumerate(self.exclude):
            where = f"exclude[{i}]"
            if x.method is not None and x.method not in labels and method_status(x.method)[0] == "unknown":
                raise meaning(f"{x.method!r} is not a method of this grid; known: {', '.join(sorted(labels))}",
                              f"{where}.method")
            if x.variation is not None and x.variation not in names:
                raise meaning(f"{x.variation!r} is not a variation of this grid; known: "
                              f"{', '.join(repr(n) for n in names)}", f"{where}.variation")
        return self

    def out_dir(self, root: str = ".") -> str:
        return os.path.join(root, self.output) if self.output and not os.path.isabs(self.output) else \
            (self.output or os.path.join(root, "runs", self.name))


def read_best(path: str, method: str) -> dict:
    """A tune study's best.yaml (harness/tune/ writes it): {study, method, value, options, ...};
    what is wrong with it is a :func:`meaning` error at ``.options_from``."""
    if not os.path.isfile(path):
        raise meaning(f"no such file {path!r} (python -m harness tune writes it)", ".options_from")
    try:
        with open(path) as f:
            doc = yaml.safe_load(f)
    except (OSError, yaml.YAMLError) as e:
        raise meaning(f"{path!r} is not readable YAML ({' '.join(str(e).split())})", ".options_from") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("options"), dict) or "method" not in doc:
        raise meaning(f"{path!r} is not a tune study's best.yaml (no method and options)", ".options_from")
    if doc["method"] != method:
        raise meaning(f"{path!r} holds options tuned for {doc['method']!r}, not {method!r}", ".options_from")
    return {"file": path, **{k: doc[k] for k in ("study", "tune_file", "profile", "value", "trial", "trials")
                             if k in doc}, "options": doc["options"]}


# ------------------------------------------------------------------ meaning
def method_status(name: str) -> tuple[str, type | None, str]:
    """("available", cls, "") | ("unknown", None, message)."""
    from methods.runner import get_runner
    try:
        return "available", get_runner(name), ""
    except KeyError as e:
        return "unknown", None, e.args[0]


def _learned_detectors_train(m: "MethodEntry", g, config: dict, var: dict, size: int, where: str) -> None:
    """A learned detector the sweep trains (no ``learned_path``: a detector stage) has a valid
    ``train`` entry for every task it is asked on."""
    from methods.perception.detection import DetectorConfigError
    from methods.perception.learned import slot_train_spec, trained_slots
    for slot in trained_slots(config):
        for entry in (m.tasks or g.tasks):
            for t in ((entry,) if isinstance(entry, str) else tuple(entry)):
                try:
                    slot_train_spec(config, slot, t, var["sim"], size, var["appearance"])
                except DetectorConfigError as e:
                    field, _, msg = str(e).partition(": ")
                    raise meaning(msg, f"{where}.options.{field}") from None


def option_combos(m: MethodEntry) -> list[dict]:
    import itertools
    keys = list(m.sweep)
    if not keys:
        return [{}]
    return [dict(zip(keys, vals)) for vals in itertools.product(*(m.sweep[k] for k in keys))]


def sim_axis(spec: Spec) -> list[str]:
    """The simulators a sweep's cells train (and validate) on."""
    return list(spec.grid.sims) if spec.grid.sims else [spec.sim]


def variation_dict(v: Variation, sim: str) -> dict:
    """What a cell's stages need of its variation: the data knobs and the simulators."""
    return {"fas": v.fas, "nsv": v.nsv, "appearance": v.appearance, "cameras": list(v.cameras),
            "sim": sim, "test_sim": v.test_sim or sim}


def _all_tasks(tasks) -> list[str]:
    out = []
    for t in tasks:
        out.extend([t] if isinstance(t, str) else t)
    return out


def spec_to_yaml(spec: Spec) -> str:
    return yaml.safe_dump(spec.model_dump(mode="json"), sort_keys=False)
