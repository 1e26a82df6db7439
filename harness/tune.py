"""``python -m harness tune FILE``: an Optuna study of one method's hyperparameters, its trials run
as Ray stages through the sweep machinery (harness/sweep/execute.py).

A tune file (``sweeps/tune_*.yaml``) names the method, the task(s), the demo count, the training
seed(s), the objective, the number of trials and how many run at once (``parallel``), the sampler
(TPE or random, seeded), the pruner (median by default), the per-trial budget (the ``profile`` and
``budget.options``: method options every trial trains with) and, optionally, a search space
narrower than the runner's ``search_space(trial)``: a parameter maps to ``{low, high}`` (inside
the runner's range), a list (some of the runner's choices, or values inside its range) or one
value (fixed). It is validated like a sweep file: a bad key, an unknown parameter or a range
outside the runner's names its path and exits 2, before anything is written.

How a study runs, top to bottom in :func:`run_study`:

1. The study: Optuna's ``JournalStorage`` file in the run folder (``RUN/optuna_journal.log``, no
   server) or ``--storage URL`` (``sqlite:///...``, any URL Optuna's RDB storage takes). Its name
   is ``<tune name>.<profile>``; the study remembers the tune file's definition (everything but
   ``trials``, ``resources`` and ``output``) and a storage holding a study of another definition
   under that name is refused.
2. Slots: the study has ``trials`` slots, each finished by one trial (complete, pruned, or failed
   with an error). A trial left running by a killed driver is told FAIL (``interrupted``) when the
   same command runs again, and its slot runs again.
3. Ask/tell, ``parallel`` at a time: slot ``s`` is asked once slots ``0..s-parallel`` are finished,
   and its sampler and pruner see exactly those (:class:`History`); the sampler is rebuilt for
   each slot with a seed hashed from (``sampler.seed``, ``s``). So a slot's parameters and its
   pruning depend on the seed and the slots before it, never on timing: a killed and resumed
   study ends where an uninterrupted one does.
4. A trial is the cells of a one-method sweep (:func:`trial_spec`, harness/sweep/plan.py) run through
   the same ``Sweep`` stages: the demos (one dataset shared by every trial), one train stage per
   policy and seed, and a validation evaluation of each checkpoint as soon as training saves it
   (the ids a sweep's checkpoint selection uses; evaluations shard as a sweep's do). The mean
   validation success over the cells' validation episodes at each checkpoint is the trial's
   intermediate value at that training step; when the pruner prunes, the trial's training is
   cancelled. The objective is the best checkpoint's value (``objective.checkpoint: best``) or
   the last one's (``last``). The test split is never run.
5. Output, after each trial: ``RUN/trials.parquet``, ``RUN/best.yaml`` (the best trial's options;
   a sweep takes them with ``{name: act, options_from: RUN/best.yaml}``; ties go to the lower
   slot), ``RUN/tune_status.json``; at the end ``RUN/figures/optimization_history.png`` and
   ``param_importances.png`` (Optuna's matplotlib plots; PED-ANOVA importances, which need no
   scikit-learn) and ``RUN/summary.json``.
"""
from __future__ import annotations

import copy
import hashlib
import json
import math
import os
import shutil
import signal
import sys
import threading
import time
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor
from concurrent.futures import wait as fwait
from typing import Any, Literal

import yaml
from pydantic import Field, ValidationError

from harness.cli.errors import InputError
from harness.cli.inputs import writable_dir
from harness.sweep.spec import (NAME_RE, Resource, Strict, Variation, origin_of, method_status, read_yaml, resolve_doc,
                          validate_doc, validation_message)
from harness.cli.text import fmt_duration
from tasks.atomic import atomic_path, atomic_write

JOURNAL = "optuna_journal.log"
STORAGE_FILE = "storage.txt"          # where the run folder's study lives: "journal:FILE" or "rdb:URL"


# ------------------------------------------------------------------ the tune file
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


class TuneEvaluation(Strict):
    val_episodes: int = Field(10, ge=1)
    val_seed: int | None = None        # base of the val seed stream (default 43)
    demo_seed: int | None = None       # base of the training demos' seed stream (default 0)
    image_size: int = Field(128, ge=8)
    max_steps: int | None = Field(None, ge=1)
    shard_episodes: int = Field(5, ge=0, strict=True)


class TuneResources(Strict):
    demos: Resource = Field(default_factory=Resource)
    train: Resource = Field(default_factory=Resource)
    eval: Resource = Field(default_factory=Resource)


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
        d["search_space"] = {k: _dist_json(v) for k, v in space_of(self).items()}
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
    first = {k: _first(d) for k, d in space.items()}
    for k, d in space.items():
        for v in _values(d):
            _checked_trial_spec(tune, {**first, k: v}, f"search_space.{k}")


def _checked_trial_spec(tune: TuneSpec, params: dict, where: str):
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


# ------------------------------------------------------------------ the search space
class _Recorder:
    """Stands in for an Optuna trial to record what a runner's ``search_space`` suggests."""

    def __init__(self):
        self.space: dict = {}

    def suggest_float(self, name, low, high, *, step=None, log=False):
        from optuna.distributions import FloatDistribution
        self.space[name] = FloatDistribution(low, high, log=log, step=step)
        return low

    def suggest_int(self, name, low, high, *, step=1, log=False):
        from optuna.distributions import IntDistribution
        self.space[name] = IntDistribution(low, high, log=log, step=step)
        return low

    def suggest_categorical(self, name, choices):
        from optuna.distributions import CategoricalDistribution
        self.space[name] = CategoricalDistribution(list(choices))
        return list(choices)[0]


def runner_space(cls) -> dict:
    """The runner's search space as Optuna distributions, in the order it suggests them."""
    if not cls.implements("search_space"):
        raise InputError(f"method: {cls.name} declares no search_space(trial) to tune")
    rec = _Recorder()
    cls.search_space(rec)
    return rec.space


def space_of(tune: TuneSpec) -> dict:
    """The study's space: the runner's, each parameter the tune file names narrowed as it says."""
    from optuna.distributions import CategoricalDistribution, FloatDistribution, IntDistribution
    _, cls, _ = method_status(tune.method)
    base = runner_space(cls)
    for k in tune.search_space:
        if k not in base:
            raise InputError(f"search_space.{k}: unknown parameter {k!r}; {cls.name}'s search space: {', '.join(base)}")
    out = {}
    for k, d in base.items():
        if k not in tune.search_space:
            out[k] = d
            continue
        v, where = tune.search_space[k], f"search_space.{k}"
        if isinstance(v, dict):
            if isinstance(d, CategoricalDistribution):
                raise InputError(f"{where}: {k} is a choice among {_fmt_choices(d.choices)}, not a range; give a list")
            extra = set(v) - {"low", "high", "step"}
            if extra or not {"low", "high"} <= set(v):
                raise InputError(f"{where}: a range is {{low, high}} (optional step), "
                                 f"got keys {', '.join(map(str, v))}")
            lo, hi = (_number(v[b], f"{where}.{b}", isinstance(d, IntDistribution)) for b in ("low", "high"))
            for b, x in (("low", lo), ("high", hi)):
                if not d.low <= x <= d.high:
                    raise InputError(f"{where}.{b}: {x!r} is outside {cls.name}'s range [{d.low}, {d.high}]")
            if lo > hi:
                raise InputError(f"{where}: low {lo!r} is above high {hi!r}")
            step = _number(v["step"], f"{where}.step", isinstance(d, IntDistribution)) if "step" in v else d.step
            try:
                out[k] = (IntDistribution(int(lo), int(hi), log=d.log, step=int(step or 1))
                          if isinstance(d, IntDistribution) else FloatDistribution(lo, hi, log=d.log, step=step))
            except ValueError as e:
                raise InputError(f"{where}: {e}") from None
            continue
        choices = v if isinstance(v, list) else [v]
        if not choices:
            raise InputError(f"{where}: at least one value is needed")
        if isinstance(d, CategoricalDistribution):
            if any(isinstance(x, (int, float)) and not isinstance(x, bool) for x in d.choices):
                choices = [_number(c, where, False) if isinstance(c, str) else c for c in choices]   # YAML's 1e-5
            for i, c in enumerate(choices):
                if not any(_same(c, x) for x in d.choices):
                    raise InputError(f"{where}{f'[{i}]' if isinstance(v, list) else ''}: {c!r} is not one of "
                                     f"{cls.name}'s choices {_fmt_choices(d.choices)}")
        else:
            choices = [_number(c, f"{where}[{i}]", isinstance(d, IntDistribution)) for i, c in enumerate(choices)]
            for i, c in enumerate(choices):
                if not d.low <= c <= d.high:
                    raise InputError(f"{where}[{i}]: {c!r} is outside {cls.name}'s range [{d.low}, {d.high}]")
        if len(set(map(repr, choices))) != len(choices):
            raise InputError(f"{where}: repeated values {choices}")
        out[k] = CategoricalDistribution(choices)
    return out


def _number(x, where: str, integer: bool):
    if isinstance(x, str):          # YAML 1.1 reads 1e-5 as a string
        try:
            x = float(x)
        except ValueError:
            pass
    if isinstance(x, bool) or not isinstance(x, (int, float)) or (integer and not float(x).is_integer()):
        raise InputError(f"{where}: expected {'an integer' if integer else 'a number'}, got {x!r}")
    return int(x) if integer else float(x)


def _same(a, b) -> bool:
    """Equal and of the same kind (True is not 1)."""
    return a == b and (isinstance(a, bool) == isinstance(b, bool)) and (a is None) == (b is None)


def _fmt_choices(choices) -> str:
    return ", ".join(repr(c) for c in choices)


def _values(d) -> list:
    from optuna.distributions import CategoricalDistribution
    return list(d.choices) if isinstance(d, CategoricalDistribution) else [d.low, d.high]


def _first(d):
    return _values(d)[0]


def _dist_json(d) -> dict:
    from optuna.distributions import distribution_to_json
    return json.loads(distribution_to_json(d))


class NarrowedTrial:
    """An Optuna trial as a runner's ``search_space`` sees it: each suggestion uses the study's
    distribution of that parameter (the tune file's narrowing) in place of the runner's."""

    def __init__(self, trial, space: dict):
        self._trial, self._space = trial, space

    def _suggest(self, name: str, fallback):
        from optuna.distributions import CategoricalDistribution, IntDistribution
        d = self._space.get(name) or fallback()
        if isinstance(d, CategoricalDistribution):
            return self._trial.suggest_categorical(name, list(d.choices))
        if isinstance(d, IntDistribution):
            return self._trial.suggest_int(name, d.low, d.high, step=d.step, log=d.log)
        return self._trial.suggest_float(name, d.low, d.high, step=d.step, log=d.log)

    def suggest_float(self, name, low, high, *, step=None, log=False):
        from optuna.distributions import FloatDistribution
        return self._suggest(name, lambda: FloatDistribution(low, high, log=log, step=step))

    def suggest_int(self, name, low, high, *, step=1, log=False):
        from optuna.distributions import IntDistribution
        return self._suggest(name, lambda: IntDistribution(low, high, log=log, step=step))

    def suggest_categorical(self, name, choices):
        from optuna.distributions import CategoricalDistribution
        return self._suggest(name, lambda: CategoricalDistribution(list(choices)))

    def __getattr__(self, name):
        return getattr(self._trial, name)


def options_for(tune: TuneSpec, params: dict) -> dict:
    """The method options a trial trains with, beyond ``budget.options``: the runner's
    ``search_space`` run on fixed parameters (it may also set options it does not suggest)."""
    from optuna.trial import FixedTrial
    _, cls, _ = method_status(tune.method)
    return cls.search_space(NarrowedTrial(FixedTrial(params), {}))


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


# ------------------------------------------------------------------ the study and its storage
def storage_of(tune: TuneSpec, run_dir: str, url: str | None) -> tuple[str, str]:
    """(kind, where): ("journal", file) by default or for a file path; ("rdb", URL) for a URL."""
    if url is None:
        return "journal", os.path.join(os.path.abspath(run_dir), JOURNAL)
    if "://" in url:
        return "rdb", url
    return "journal", os.path.abspath(url)


def open_storage(kind: str, where: str):
    import optuna
    if kind == "journal":
        from optuna.storages.journal import JournalFileBackend, JournalStorage
        return JournalStorage(JournalFileBackend(where))
    try:
        return optuna.storages.RDBStorage(where)
    except Exception as e:   # noqa: BLE001 - any driver error is the URL's
        raise InputError(f"--storage: cannot open {where!r} ({' '.join(str(e).split())[:200]})") from None


def repair_journal(path: str) -> None:
    """What a SIGKILLed driver can leave in a journal file: its lock (only ever called with the run
    folder's lock held, so no live driver owns it) and a last line cut short."""
    for lock in (path + ".lock",):
        if os.path.lexists(lock):
            os.remove(lock)
    if not os.path.isfile(path) or os.path.getsize(path) == 0:
        return
    with open(path, "rb+") as f:
        data = f.read()
        if not data.endswith(b"\n"):
            f.truncate(data.rfind(b"\n") + 1)


def check_existing(tune: TuneSpec, kind: str, where: str) -> int:
    """The finished trials of this tune file's study in the storage (0 when it has none); an
    InputError when the storage holds a study of another definition under its name."""
    if kind == "journal" and not os.path.isfile(where):
        return 0
    import optuna
    storage = open_storage(kind, where)
    try:
        sid = storage.get_study_id_from_name(tune.study_name)
    except KeyError:
        return 0
    attrs = storage.get_study_user_attrs(sid)
    mine = tune.definition()
    theirs = attrs.get("tune_definition")
    if theirs != mine:
        diff = sorted(k for k in set(mine) | set(theirs or {}) if (theirs or {}).get(k) != mine.get(k))
        what = f"it differs in {', '.join(diff)}" if theirs else "it was not made by harness tune"
        raise InputError(f"--storage: {where} holds a study {tune.study_name!r} of another tune file ({what}); "
                         f"use another --storage, or another name")
    S = optuna.trial.TrialState
    return sum(1 for t in storage.get_all_trials(sid, deepcopy=False)
               if t.state in (S.COMPLETE, S.PRUNED) or (t.state == S.FAIL and "error" in t.user_attrs))


class History:
    """The study as slot ``s`` sees it: only the trials of slots below ``limit = s - parallel + 1``
    (all finished before ``s`` was asked), in slot order and numbered by slot, as an uninterrupted
    study numbers them (TPE orders and weights trials by number); attempts a killed driver left
    are not in it. Samplers and pruners read trials through it."""

    def __init__(self, study, limit: int):
        self._study, self._limit = study, limit

    def __getattr__(self, name):
        return getattr(self._study, name)

    def _keep(self, trials):
        out = []
        for t in sorted((t for t in trials if t.user_attrs.get("slot", math.inf) < self._limit
                         and not (t.state.name == "FAIL" and "error" not in t.user_attrs)),
                        key=lambda t: t.user_attrs["slot"]):
            t = copy.copy(t)            # the storage's own object stays as it is
            t.number = t.user_attrs["slot"]
            out.append(t)
        return out

    def get_trials(self, deepcopy=True, states=None):
        return self._keep(self._study.get_trials(deepcopy=deepcopy, states=states))

    def _get_trials(self, deepcopy=True, states=None, use_cache=False):
        return self._keep(self._study._get_trials(deepcopy=deepcopy, states=states, use_cache=use_cache))

    @property
    def trials(self):
        return self.get_trials()


def make_sampler(tune: TuneSpec):
    import optuna

    class SlotSampler(optuna.samplers.BaseSampler):
        """The tune file's sampler, rebuilt per slot with seed (seed, slot), reading the slot's History."""

        def __init__(self):
            self.prepare(0)

        def prepare(self, slot: int) -> None:
            self.slot = slot
            seed = int(hashlib.sha256(f"{tune.sampler.seed}:{slot}".encode()).hexdigest()[:8], 16)
            self.inner = (optuna.samplers.TPESampler(seed=seed, n_startup_trials=tune.sampler.n_startup_trials)
                          if tune.sampler.name == "tpe" else optuna.samplers.RandomSampler(seed=seed))

        def _seen(self, study):
            return History(study, self.slot - tune.parallel + 1)

        def infer_relative_search_space(self, study, trial):
            return self.inner.infer_relative_search_space(self._seen(study), trial)

        def sample_relative(self, study, trial, search_space):
            return self.inner.sample_relative(self._seen(study), trial, search_space)

        def sample_independent(self, study, trial, param_name, param_distribution):
            return self.inner.sample_independent(self._seen(study), trial, param_name, param_distribution)

        def before_trial(self, study, trial):
            self.inner.before_trial(self._seen(study), trial)

        def after_trial(self, study, trial, state, values):
            self.inner.after_trial(study, trial, state, values)

    return SlotSampler()


def make_pruner(tune: TuneSpec):
    import optuna

    class SlotPruner(optuna.pruners.BasePruner):
        """The tune file's pruner, reading the History of the trial's slot."""
        inner = (optuna.pruners.MedianPruner(n_startup_trials=tune.pruner.n_startup_trials,
                                             n_warmup_steps=tune.pruner.n_warmup_steps)
                 if tune.pruner.name == "median" else optuna.pruners.NopPruner())

        def prune(self, study, trial):
            return self.inner.prune(History(study, trial.user_attrs["slot"] - tune.parallel + 1), trial)

    return SlotPruner()


def open_study(tune: TuneSpec, kind: str, where: str, tune_file: str):
    import optuna
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    if kind == "journal":
        repair_journal(where)
    study = optuna.create_study(study_name=tune.study_name, storage=open_storage(kind, where), direction="maximize",
                                sampler=make_sampler(tune), pruner=make_pruner(tune), load_if_exists=True)
    if "tune_definition" not in study.user_attrs:
        study.set_user_attr("tune_definition", tune.definition())
        study.set_user_attr("tune_file", tune_file)
    return study


def slot_states(study) -> tuple[set[int], int]:
    """Marks the trials a killed driver left running as failed (``interrupted``: no ``error``);
    returns the finished slots (complete, pruned, or failed with an error) and how many it marked."""
    from optuna.trial import TrialState
    marked = 0
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        study.tell(t.number, state=TrialState.FAIL)
        marked += 1
    done = {t.user_attrs["slot"] for t in study.get_trials(deepcopy=False)
            if "slot" in t.user_attrs and (t.state in (TrialState.COMPLETE, TrialState.PRUNED)
                                           or (t.state == TrialState.FAIL and "error" in t.user_attrs))}
    return done, marked


# ------------------------------------------------------------------ one trial
class Trials:
    """What the driver's trial threads share: the sweep's stage machinery, which trials train what."""

    def __init__(self, tune: TuneSpec, sweep, poll_s: float = 0.5):
        self.tune, self.sweep, self.store = tune, sweep, sweep.store
        self.poll_s = poll_s
        self.lock = threading.Lock()
        self.train_users: dict[str, set[int]] = {}
        self.headers: dict[str, dict] = {}
        self.stopping = threading.Event()

    # -------------------------------------------- demos and training
    def start_training(self, cells, slot: int) -> dict:
        """(cell id, policy) -> (train stage id, future); the demos first (shared by all trials)."""
        from harness.sweep.execute import Stopped
        sweep, store = self.sweep, self.store
        trains = {}
        for cell in cells:
            ds = sweep.wait([sweep.demos(cell, d) for d in cell.demo_stages])
            paths = [store.path(r["dataset"]) for r in ds]
            for t in cell.train_stages:
                if self.stopping.is_set():
                    raise Stopped()
                sid = t["id"]
                with self.lock:
                    self.train_users.setdefault(sid, set()).add(slot)
                    with sweep.lock:
                        known = sid in sweep.futures
                    if not known and not store.has(sid):    # a fresh run: no checkpoints of a killed one
                        shutil.rmtree(store.path("checkpoints", sid), ignore_errors=True)
                    fut = sweep.train(cell, t, paths)
                trains[(cell.id, t["policy"])] = (sid, fut)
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
        import ray
        mine = []
        with self.lock:
            for sid, fut in trains.values():
                users = self.train_users.get(sid, set())
                users.discard(slot)
                if not users and not fut.done():
                    mine.append((sid, fut))
        cancelled = []
        for sid, fut in mine:
            deadline = time.time() + 10          # a stage is on Ray a moment after its thread starts
            while not fut.done() and time.time() < deadline:
                with self.sweep.lock:
                    ref = (self.sweep.running.get(sid) or {}).get("ref")
                if ref is not None:
                    try:
                        ray.cancel(ref, force=True)
                        cancelled.append((sid, fut))
                    except Exception:   # noqa: BLE001 - finished meanwhile
                        pass
                    break
                time.sleep(0.05)
        for sid, fut in cancelled:
            fwait([fut], timeout=30)
            if fut.done() and fut.exception() is not None:
                with self.lock, self.sweep.lock:      # a later trial of the same options trains it afresh
                    if self.sweep.futures.get(sid) is fut:
                        del self.sweep.futures[sid]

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
                if self.stopping.is_set():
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


# ------------------------------------------------------------------ the driver
def run_study(tune: TuneSpec, run_dir: str, *, tune_file: str = "", storage: str | None = None,
              address: str | None = None, num_cpus: int | None = None, progress: bool = True) -> dict:
    from optuna.trial import TrialState

    from harness.sweep.cluster import start_ray, stop_ray
    from harness.sweep.execute import Sweep
    from harness.sweep.plan import Plan
    from harness.sweep.store import Store

    # 1. the study (a storage holding another tune file's study is refused before anything is written)
    kind, where = storage_of(tune, run_dir, storage)
    check_existing(tune, kind, where)
    space = space_of(tune)
    base = _checked_trial_spec(tune, {k: _first(d) for k, d in space.items()}, "search_space")
    writable_dir(run_dir, "output")
    store = Store(run_dir)
    store.lock()
    started = False
    try:
        store.clean_partials()
        study = open_study(tune, kind, where, tune_file)
        done, interrupted = slot_states(study)
        atomic_write(store.path("tune.yaml"), yaml.safe_dump(tune.model_dump(mode="json"), sort_keys=False))
        atomic_write(store.path(STORAGE_FILE), store.portable(f"{kind}:{where}") + "\n")
        started = start_ray(store, address, num_cpus)
        sweep = Sweep(Plan(spec=base, cells=[]), store, progress=False)
        trials = Trials(tune, sweep)
        t0 = time.time()
        session_walls: list[float] = []

        def stop(*_a):
            trials.stopping.set()
            sweep.request_stop()
        old = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)} \
            if threading.current_thread() is threading.main_thread() else {}

        # 2. ask / run / tell, `parallel` slots in flight; slot s waits for slots 0..s-parallel
        todo = [s for s in range(tune.trials) if s not in done]
        inflight: dict[int, tuple[Any, Future, float]] = {}
        pool = ThreadPoolExecutor(max_workers=tune.parallel, thread_name_prefix="trial")
        last = {"t": 0.0, "line": ""}
        try:
            while (todo or inflight) and not (trials.stopping.is_set() and not inflight):
                while (todo and not trials.stopping.is_set() and len(inflight) < tune.parallel
                       and all(x in done for x in range(todo[0] - tune.parallel + 1))):
                    slot = todo.pop(0)
                    study.sampler.prepare(slot)
                    trial = study.ask()
                    trial.set_user_attr("slot", slot)
                    options = tune_options(tune, trial, space)
                    trial.set_user_attr("options", options)
                    inflight[slot] = (trial, pool.submit(trials.run, trial, slot, options), time.time())
                fwait([f for _, f, _ in inflight.values()], timeout=1.0, return_when=FIRST_COMPLETED)
                for slot in sorted(inflight):
                    trial, fut, since = inflight[slot]
                    if not fut.done():
                        continue
                    del inflight[slot]
                    out = fut.result()
                    if out[0] == "complete":
                        study.tell(trial, out[1])
                    elif out[0] == "pruned":
                        study.tell(trial, state=TrialState.PRUNED)
                    elif out[0] == "failed":
                        trial.set_user_attr("error", out[1][:500])
                        study.tell(trial, state=TrialState.FAIL)
                    else:                      # stopped: the slot runs again (next time, when the driver stops)
                        study.tell(trial, state=TrialState.FAIL)
                        todo = sorted([*todo, slot])
                        continue
                    done.add(slot)
                    session_walls.append(time.time() - since)
                    write_outputs(tune, study, store, kind, where, tune_file)
                status = progress_status(tune, study, inflight, sweep, t0, session_walls)
                atomic_write(store.path("tune_status.json"), json.dumps(status, default=str))
                if progress:
                    _render(status, last)
        except BaseException:
            stop()                             # the trial threads end before the pools are shut
            raise
        finally:
            for s, h in old.items():
                signal.signal(s, h)
            pool.shutdown(wait=True)
            sweep.merge_pool.shutdown(wait=True)
            sweep.stage_pool.shutdown(wait=True)

        # 3. the outputs
        write_outputs(tune, study, store, kind, where, tune_file)
        figures = write_figures(study, store)
        status = progress_status(tune, study, {}, sweep, t0, session_walls)
        summary = {**status, "run_dir": store.root, "storage": f"{kind}:{where}", "interrupted_marked": interrupted,
                   "stopped": trials.stopping.is_set() and status["finished"] < tune.trials,
                   "best_yaml": store.path("best.yaml") if os.path.isfile(store.path("best.yaml")) else None,
                   "trials_parquet": store.path("trials.parquet"), "figures": figures,
                   "session_trial_s": session_walls, "elapsed_s": time.time() - t0}
        store.write_summary(summary)
        return summary
    finally:
        stop_ray(store, started)


def tune_options(tune: TuneSpec, trial, space: dict) -> dict:
    """The trial's options: the runner's ``search_space`` on the study's (narrowed) distributions."""
    _, cls, _ = method_status(tune.method)
    return cls.search_space(NarrowedTrial(trial, space))


# ------------------------------------------------------------------ progress and outputs
def study_counts(study) -> dict:
    """Trials by outcome: a slot is finished by a complete, pruned or failed (with an error) trial;
    ``interrupted`` counts the attempts a stopped or killed driver left (their slots ran again)."""
    from optuna.trial import TrialState
    ts = study.get_trials(deepcopy=False)
    n = {s: sum(1 for t in ts if t.state == s) for s in (TrialState.COMPLETE, TrialState.PRUNED, TrialState.FAIL)}
    errored = sum(1 for t in ts if t.state == TrialState.FAIL and "error" in t.user_attrs)
    return {"finished": n[TrialState.COMPLETE] + n[TrialState.PRUNED] + errored, "complete": n[TrialState.COMPLETE],
            "pruned": n[TrialState.PRUNED], "failed": errored, "interrupted": n[TrialState.FAIL] - errored}


def progress_status(tune: TuneSpec, study, inflight: dict, sweep, t0: float, walls: list[float]) -> dict:
    c = study_counts(study)
    best = best_trial(study)
    with sweep.lock:
        kinds: dict[str, int] = {}
        for r in sweep.running.values():
            kinds[r["kind"]] = kinds.get(r["kind"], 0) + 1
    left = tune.trials - c["finished"]
    eta = left * sum(walls) / len(walls) / tune.parallel if walls and left > 0 else None
    return {"study": tune.study_name, "trials": tune.trials, **c, "running": sorted(inflight),
            "best_value": best.value if best else None, "best_slot": best.user_attrs["slot"] if best else None,
            "best_params": best.params if best else None, "stages_running": kinds,
            "elapsed_s": time.time() - t0, "eta_s": eta, "updated": time.time(), "pid": os.getpid()}


def _render(s: dict, last: dict) -> None:
    best = f"best {s['best_value']:.3f} (slot {s['best_slot']})" if s["best_value"] is not None else "best -"
    stages = ", ".join(f"{k} {v}" for k, v in sorted(s["stages_running"].items())) or "none"
    line = (f"[{s['study']}] trials {s['finished']}/{s['trials']} done ({s['complete']} complete, "
            f"{s['pruned']} pruned, "
            f"{s['failed']} failed), {len(s['running'])} running | {best} | stages running: {stages} | "
            f"{fmt_duration(s['elapsed_s'])} elapsed" + (f", ETA {fmt_duration(s['eta_s'])}" if s["eta_s"] else ""))
    now = time.time()
    head = line.split(" | ")[:2]
    if head != last["line"].split(" | ")[:2] or now - last["t"] > 30:
        print(line, file=sys.stderr, flush=True)
        last["t"], last["line"] = now, line


def study_status(run_dir: str, storage: str | None = None) -> dict:
    """What ``harness status`` says of a tune run folder: the study's trials by outcome, the best
    so far, and what a live driver is running (read from the storage; nothing is written)."""
    import optuna

    from harness.sweep.store import Store
    store = Store(run_dir)
    try:
        with open(store.path("tune.yaml")) as f:
            tune = TuneSpec.model_validate(yaml.safe_load(f))
    except (OSError, yaml.YAMLError, ValidationError) as e:
        raise InputError(f"{run_dir}: unreadable tune.yaml ({' '.join(str(e).split())[:200]})") from None
    if storage is None and os.path.isfile(store.path(STORAGE_FILE)):
        recorded = open(store.path(STORAGE_FILE)).read().strip()
        k, _, w = recorded.partition(":")
        storage = (w if os.path.isabs(w) else store.path(w)) if k == "journal" else w
    kind, where = storage_of(tune, run_dir, storage)
    if kind == "journal" and not os.path.isfile(where):
        raise InputError(f"{run_dir}: no study journal at {where} (pass --storage URL for a study kept elsewhere)")
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    holder = store.lock_holder()
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        read_from = where
        if kind == "journal":             # a copy: a live or killed driver's journal is never touched
            read_from = os.path.join(tmp, JOURNAL)
            shutil.copyfile(where, read_from)
            repair_journal(read_from)
        try:
            study = optuna.load_study(study_name=tune.study_name, storage=open_storage(kind, read_from))
        except KeyError:
            raise InputError(f"--storage: {where} holds no study {tune.study_name!r}") from None
        counts, best = study_counts(study), best_trial(study)
    live = {}
    if holder and os.path.isfile(store.path("tune_status.json")):
        try:
            live = json.load(open(store.path("tune_status.json")))
        except (OSError, ValueError):
            live = {}
    return {"study": tune.study_name, "method": tune.method, "run_dir": store.root, "storage": f"{kind}:{where}",
            "state": "running" if holder else "stopped", "pid": holder, "trials": tune.trials, **counts,
            "running": live.get("running", []), "stages_running": live.get("stages_running", {}),
            "eta_s": live.get("eta_s"), "best_value": best.value if best else None,
            "best_slot": best.user_attrs["slot"] if best else None, "best_params": best.params if best else None}


def study_status_text(s: dict) -> str:
    lines = [f"study {s['study']} ({s['method']}; {s['state']}{', pid ' + str(s['pid']) if s['pid'] else ''}): "
             f"{s['finished']}/{s['trials']} trials finished ({s['complete']} complete, {s['pruned']} pruned, "
             f"{s['failed']} failed), {len(s['running'])} running; {s['interrupted']} interrupted attempts"]
    if s["best_value"] is not None:
        lines.append(f"  best value {s['best_value']:.3f} (slot {s['best_slot']}): "
                     + ", ".join(f"{k}={v}" for k, v in s["best_params"].items()))
    else:
        lines.append("  no complete trial yet")
    if s["running"]:
        lines.append(f"  running slots {s['running']}" + (f", ETA {fmt_duration(s['eta_s'])}" if s["eta_s"] else ""))
    if s["state"] == "stopped" and s["finished"] < s["trials"]:
        lines.append("  stopped: rerun the same `harness tune` command to resume")
    return "\n".join(lines)


def best_trial(study):
    """The complete trial of the highest value; a tie goes to the lower slot."""
    from optuna.trial import TrialState
    ts = [t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)) if "slot" in t.user_attrs]
    return max(ts, key=lambda t: (t.value, -t.user_attrs["slot"])) if ts else None


def trials_frame(study):
    import pandas as pd
    rows = []
    for t in study.get_trials(deepcopy=False):
        iv = dict(sorted(t.intermediate_values.items()))
        rows.append({"number": t.number, "slot": t.user_attrs.get("slot"), "state": t.state.name.lower(),
                     "interrupted": t.state.name == "FAIL" and "error" not in t.user_attrs,
                     "value": t.value, "best_step": t.user_attrs.get("best_step"),
                     "last_step": max(iv) if iv else None, "intermediate_values": json.dumps(iv),
                     "wall_s": t.user_attrs.get("wall_s"), "error": t.user_attrs.get("error"),
                     "options": json.dumps(t.user_attrs.get("options"), sort_keys=True),
                     **{f"params_{k}": v for k, v in t.params.items()},
                     "started": t.datetime_start, "finished": t.datetime_complete})
    df = pd.DataFrame(rows)
    for k in ("slot", "best_step", "last_step"):      # integers, missing where a trial has none
        if k in df:
            df[k] = df[k].astype("Int64")
    return df


def write_outputs(tune: TuneSpec, study, store, kind: str, where: str, tune_file: str) -> None:
    with atomic_path(store.path("trials.parquet"), suffix=".parquet") as tmp:
        trials_frame(study).to_parquet(tmp, index=False)
    best = best_trial(study)
    if best is None:
        return
    s = study_counts(study)
    rel = os.path.relpath(store.path("best.yaml"))
    doc = {"study": tune.study_name, "tune_file": tune_file, "method": tune.method, "profile": tune.profile,
           "storage": store.portable(f"{kind}:{where}"),     # a journal file: relative to the run folder
           "objective": f"mean validation success over {tune.evaluation.val_episodes} episodes x "
                        f"{len(tune.seeds)} seeds x {len(tune.tasks)} task entries, "
                        f"{tune.objective.checkpoint} checkpoint",
           "value": best.value, "trial": best.number, "slot": best.user_attrs["slot"],
           "best_step": best.user_attrs.get("best_step"),
           "trials": {k: s[k] for k in ("finished", "complete", "pruned", "failed")} | {"of": tune.trials},
           "params": best.params, "options": best.user_attrs["options"]}
    text = (f"# The best trial of Optuna study {tune.study_name} (python -m harness tune {tune_file} --profile "
            f"{tune.profile}).\n# A sweep takes its options with: {{name: {tune.method}, options_from: {rel}}}\n"
            + yaml.safe_dump(doc, sort_keys=False))
    atomic_write(store.path("best.yaml"), text)


def write_figures(study, store) -> dict:
    """Optuna's matplotlib plots: the optimisation history and the parameters' importances."""
    import warnings

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from optuna.importance import PedAnovaImportanceEvaluator
    from optuna.visualization import matplotlib as ovm
    out = {}
    for name, plot in (("optimization_history", lambda: ovm.plot_optimization_history(study)),
                       ("param_importances", lambda: ovm.plot_param_importances(
                           study, evaluator=PedAnovaImportanceEvaluator()))):
        path = store.path("figures", f"{name}.png")
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                ax = plot()
                fig = ax.figure
                with atomic_path(path, suffix=".png") as tmp:
                    fig.savefig(tmp, dpi=120, bbox_inches="tight")
                plt.close(fig)
            out[name] = path
        except Exception as e:   # noqa: BLE001 - too few trials, or no variation to attribute
            out[name] = f"not drawn: {type(e).__name__}: {' '.join(str(e).split())[:200]}"
    return out


# ------------------------------------------------------------------ dry run
def dry_run(tune: TuneSpec, run_dir: str, storage: str | None) -> dict:
    kind, where = storage_of(tune, run_dir, storage)
    finished = check_existing(tune, kind, where)
    space = space_of(tune)
    base = _checked_trial_spec(tune, {k: _first(d) for k, d in space.items()}, "search_space")
    from harness.sweep.plan import build_plan
    cells = build_plan(base).runnable
    c0 = cells[0]
    ck = c0.config.get("checkpoint_every")
    steps = c0.config.get("steps")
    n_ck = (steps // ck + (steps % ck != 0)) if isinstance(steps, int) and isinstance(ck, int) and ck > 0 else None
    from harness.sweep.cost import measured_rates, record_dirs, trial_seconds
    per_trial_s, unmeasured = trial_seconds(cells, tune.evaluation.val_episodes, measured_rates(record_dirs(run_dir)))
    left = max(tune.trials - finished, 0)
    cost = {"per_trial_cpu_hours": None if per_trial_s is None else per_trial_s * tune.resources.train.cpus / 3600.0,
            "unmeasured": unmeasured}
    cost["study_cpu_hours_at_most"] = None if per_trial_s is None else cost["per_trial_cpu_hours"] * left
    cost["study_wall_hours_at_most"] = None if per_trial_s is None else \
        per_trial_s * -(-left // tune.parallel) / 3600.0
    return {"study": tune.study_name, "storage": f"{kind}:{where}", "run_dir": run_dir, "method": tune.method,
            "profile": tune.profile, "tasks": tune.tasks, "demos": tune.demos, "seeds": tune.seeds,
            "trials": tune.trials, "finished": finished, "parallel": tune.parallel,
            "sampler": tune.sampler.model_dump(), "pruner": tune.pruner.model_dump(),
            "objective": tune.objective.model_dump(), "val_episodes": tune.evaluation.val_episodes,
            "search_space": {k: _dist_json(d) for k, d in space.items()},
            "budget": {k: c0.config.get(k) for k in ("steps", "checkpoint_every", "batch_size") if k in c0.config}
            | dict(tune.budget.options),
            "per_trial": {"cells": len(cells), "train_stages": sum(len(c.train_stages) for c in cells),
                          "checkpoints_per_train": n_ck,
                          "validation_evaluations_at_most": (n_ck * sum(len(c.tasks) for c in cells)) if n_ck else None,
                          "demo_stages_shared": sorted({d["id"] for c in cells for d in c.demo_stages})},
            "cost": cost}


def dry_run_text(d: dict) -> str:
    lines = [f"study {d['study']} ({d['method']}, profile {d['profile']}) -> {d['run_dir']}",
             f"storage: {d['storage']} ({d['finished']} of {d['trials']} trials finished)",
             f"tasks {d['tasks']}, {d['demos']} demos, seeds {d['seeds']}; {d['parallel']} trials at once; "
             f"sampler {d['sampler']['name']} (seed {d['sampler']['seed']}), pruner {d['pruner']['name']}",
             f"objective: mean validation success over {d['val_episodes']} episodes, "
             f"{d['objective']['checkpoint']} checkpoint",
             "budget: " + ", ".join(f"{k}={v}" for k, v in d["budget"].items()),
             "search space:"]
    for k, v in d["search_space"].items():
        a = v["attributes"]
        lines.append(f"  {k:<16} " + (f"one of {a['choices']}" if "choices" in a else
                                      f"[{a['low']}, {a['high']}]" + (" log" if a.get("log") else "")))
    p = d["per_trial"]
    lines.append(f"per trial: {p['train_stages']} train stages, {p['checkpoints_per_train'] or '?'} checkpoints each, "
                 f"at most {p['validation_evaluations_at_most'] or '?'} validation evaluations (fewer when pruned); "
                 f"demos shared: {', '.join(p['demo_stages_shared'])}")
    c = d["cost"]
    if c["per_trial_cpu_hours"] is None:
        lines.append(f"cost: not estimated, no measured rate: {', '.join(c['unmeasured'])}")
    else:
        lines.append(f"cost estimate from measured stage timings, without pruning: {c['per_trial_cpu_hours']:.2f} "
                     f"CPU-hours a trial; the {d['trials'] - d['finished']} trials left at most "
                     f"{c['study_cpu_hours_at_most']:.2f} CPU-hours, {c['study_wall_hours_at_most']:.2f} h wall "
                     f"at {d['parallel']} at once")
    return "\n".join(lines)


def summary_text(s: dict) -> str:
    lines = [f"study {s['study']}: {s['finished']}/{s['trials']} trials finished ({s['complete']} complete, "
             f"{s['pruned']} pruned, {s['failed']} failed; {s['interrupted']} interrupted attempts, "
             f"their slots run again); "
             f"{fmt_duration(s['elapsed_s'])}"]
    if s["stopped"]:
        lines.append("stopped: rerun the same command to resume")
    if s["best_value"] is not None:
        lines.append(f"best: {s['best_value']:.4f} (slot {s['best_slot']}) "
                     + ", ".join(f"{k}={v}" for k, v in (s["best_params"] or {}).items()))
    if s["best_yaml"]:
        lines.append(f"best.yaml: {os.path.relpath(s['best_yaml'])}")
    lines.append(f"trials: {os.path.relpath(s['trials_parquet'])}")
    for k, v in s["figures"].items():
        lines.append(f"figure {k}: {os.path.relpath(v) if os.path.isabs(v) else v}")
    return "\n".join(lines)
