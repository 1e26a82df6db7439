"""The tune file (``sweeps/tune_*.yaml``): its schema, read and checked like a sweep file, and a
trial as the one-method sweep it runs.

A tune file names the method, the task(s), the demo count, the training seed(s), the objective,
the number of trials and how many run at once (``parallel``), the sampler (TPE or random, seeded),
the pruner (median by default), the per-trial budget (the ``profile`` and ``budget.options``:
method options every trial trains with) and, optionally, a search space narrower than the
runner's (harness/tune/space.py). Its ``evaluation`` and ``resources`` are the sweep spec's own
models (harness/sweep/spec.py's ``Evaluation`` and ``Resources``, through :func:`narrowed`) less what a
study never runs, with a study's defaults. A bad key, an unknown parameter or a range outside the
runner's names its path and exits 2, before anything is written.
"""
from __future__ import annotations

import copy
import os
from typing import Any, Literal

from pydantic import Field, ValidationError, create_model

from harness.cli.errors import InputError
from harness.sweep.spec import NAME_RE, Evaluation, Resource, Resources, Strict, Variation, method_status
from harness.sweep.load import origin_of, read_yaml, resolve_doc, validate_doc, validation_message
from harness.tune.space import dist_json, dist_values, first_value, options_for, space_of


class Objective(Strict):
    metric: Literal["val_success"] = "val_success"     # mean success over the validation episodes
    checkpoint: Literal["best", "last"] = "best"       # the trial's value: its best checkpoint's, or its last's


class Sampler(Strict):
    name: Literal["tpe", "random"] = "tpe"
    seed: int = Field(0, ge=0)
    n_startup_trials: int = Field(5, ge=0)             # TPE: random trials before the model


class Pruner(Strict):
    name: Literal["median", "none"] = "median"
    n_startup_trials: int = Field(5, ge=0)             # complete trials before pruning starts
    n_warmup_steps: int = Field(0, ge=0)               # training steps before a trial can be pruned


class Budget(Strict):
    options: dict[str, Any] = Field(default_factory=dict)   # method options of every trial (steps, ...)


def narrowed(base: type[Strict], name: str, *, drop: tuple[str, ...] = (), **fields) -> type[Strict]:
    """A model of ``base``'s fields, in its order, less those in ``drop``: each as ``base`` declares
    it (type, default, bounds, so its validation messages) unless ``fields`` declares it anew (a
    ``Field``), then the new fields of ``fields`` (``(type, Field)``)."""
    kept = {k: (f.annotation, fields.pop(k) if k in fields else copy.copy(f))
            for k, f in base.model_fields.items() if k not in drop}
    return create_model(name, __base__=Strict, __module__=__name__, __doc__=f"{base.__name__}, for a study",
                        **kept, **fields)


# A study evaluates the validation split only: the sweep spec's evaluation (harness/sweep/spec.py) less
# the test split and its videos, and 10 validation episodes by default (at least one: the objective)
TuneEvaluation = narrowed(Evaluation, "TuneEvaluation", drop=("test_episodes", "test_seed", "videos", "video_every"),
                          val_episodes=Field(10, ge=1))
# Where a study's stages run: the sweep spec's demos and train entries, and ``eval`` for every
# validation evaluation (what a sweep's select and test entries hold)
TuneResources = narrowed(Resources, "TuneResources", drop=("select", "test"),
                         eval=(Resource, Field(default_factory=Resource)))


class TuneSpec(Strict):
    name: str
    description: str = ""
    method: str
    tasks: list[str | list[str]]       # a list item is a task group (one multi-task policy)
    demos: int = Field(ge=1)
    seeds: list[int] = Field(default_factory=lambda: [0])
    profile: Literal["smoke", "cpu", "paper"] = "smoke"
    trials: int = Field(ge=1)
    parallel: int = Field(1, ge=1)     # trials in flight (part of the study: it decides what each slot sees)
    objective: Objective = Field(default_factory=Objective)
    sampler: Sampler = Field(default_factory=Sampler)
    pruner: Pruner = Field(default_factory=Pruner)
    budget: Budget = Field(default_factory=Budget)
    search_space: dict[str, Any] = Field(default_factory=dict)
    variation: Variation = Field(default_factory=Variation)
    evaluation: TuneEvaluation = Field(default_factory=TuneEvaluation)
    resources: TuneResources = Field(default_factory=TuneResources)
    retries: int = Field(2, ge=0)
    output: str | None = None          # default runs/<name>

    @property
    def study_name(self) -> str:
        return f"{self.name}.{self.profile}"

    def out_dir(self, root: str = ".") -> str:
        return os.path.join(root, self.output) if self.output and not os.path.isabs(self.output) else \
            (self.output or os.path.join(root, "runs", self.name))

    def definition(self) -> dict:
        """What makes the study: everything but its length and where and how fast it runs."""
        d = self.model_dump(mode="json", exclude={"trials", "resources", "retries", "output", "description"})
        d["search_space"] = {k: dist_json(v) for k, v in space_of(self).items()}
        return d


def load_tune(path: str, profile: str | None = None, overrides: list[str] = (), trials: int | None = None) -> TuneSpec:
    """Reads, applies the profile and ``key=value`` overrides, validates; an InputError names the path."""
    doc, origin = resolve_doc(read_yaml(path, "tune"), profile, overrides)
    if trials is not None:
        doc["trials"] = trials
        origin["trials"] = "--trials: "
    try:
        tune = TuneSpec.model_validate(doc)
    except ValidationError as e:
        raise InputError(validation_message(e, origin, TuneSpec)) from None
    try:
        check_tune(tune)
    except InputError as e:
        raise InputError(f"{origin_of(str(e).split(':', 1)[0], origin)}{e}") from None
    return tune


def check_tune(tune: TuneSpec) -> None:
    if not NAME_RE.match(tune.name):
        raise InputError(f"name: {tune.name!r} may hold only letters, digits, '_', '-', '.'")
    status, cls, msg = method_status(tune.method)
    if status != "available":
        raise InputError(f"method: {msg}")
    if not cls.policies:
        raise InputError(f"method: {tune.method} trains nothing; there is nothing to tune")
    if not tune.seeds or len(set(tune.seeds)) != len(tune.seeds):
        raise InputError(f"seeds: at least one seed, none repeated, got {tune.seeds}")
    space = space_of(tune)    # checks search_space against the runner's
    for k in tune.budget.options:
        if k in space:
            raise InputError(f"budget.options.{k}: {k} is a search-space parameter; "
                             f"fix it with search_space.{k}: VALUE")
    # every value of every parameter, beside the others' first, makes a valid config; the rest of the
    # file is checked as the one-method sweep a trial runs (its messages' paths named as this file's)
    first = {k: first_value(d) for k, d in space.items()}
    for k, d in space.items():
        for v in dist_values(d):
            checked_trial_spec(tune, {**first, k: v}, f"search_space.{k}")


def checked_trial_spec(tune: TuneSpec, params: dict, where: str):
    try:
        return trial_spec(tune, options_for(tune, params))
    except InputError as e:
        msg = str(e)
        for a, b in (("grid.methods[0].options.", "budget.options."), ("grid.methods[0].sweep.", "budget.options."),
                     ("grid.methods[0].", "method."), ("grid.variations[0]", "variation"), ("grid.tasks", "tasks"),
                     ("grid.demos", "demos"), ("grid.seeds", "seeds"), ("resources.select", "resources.eval"),
                     ("selection.strategy", "evaluation.val_episodes")):
            if msg.startswith(a):
                msg = b + msg[len(a):]
                break
        field = msg.split(":", 1)[0].removeprefix("budget.options.")
        if field in params and field not in tune.budget.options:
            msg = f"{where}: {params[field]!r} makes an invalid {tune.method} config ({msg.split(':', 1)[1].strip()})"
        raise InputError(msg) from None


def trial_spec(tune: TuneSpec, options: dict):
    """A trial as a one-method sweep: its cells (one per task entry and seed) and stage ids are the
    ones a sweep of these options would have (harness/sweep/plan.py), so records are shared with it."""
    ev = tune.evaluation
    res = tune.resources
    doc = {"name": tune.name, "profile": tune.profile,
           "grid": {"tasks": tune.tasks, "demos": [tune.demos], "seeds": list(tune.seeds),
                    "methods": [{"name": tune.method, "options": {**tune.budget.options, **options}}],
                    "variations": [tune.variation.model_dump(mode="json")]},
           "evaluation": {**ev.model_dump(mode="json"), "test_episodes": 1},
           "selection": {"strategy": "latest"},       # no select stage runs: the trial evaluates every checkpoint
           "resources": {"demos": res.demos.model_dump(), "train": res.train.model_dump(),
                         "select": res.eval.model_dump(), "test": res.eval.model_dump()},
           "retries": tune.retries}
    return validate_doc(doc)
