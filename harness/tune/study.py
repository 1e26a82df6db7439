"""The Optuna study of a tune file: its storage, the journal a killed driver leaves, and the
determinism that makes a resumed study end where an uninterrupted one does.

The storage is Optuna's ``JournalStorage`` file in the run folder (``RUN/optuna_journal.log``, no
server) or ``--storage URL`` (``sqlite:///...``, any URL Optuna's RDB storage takes). The study's
name is ``<tune name>.<profile>``; it remembers the tune file's definition (``TuneSpec.definition``)
and a storage holding a study of another definition under that name is refused.

The study has ``trials`` slots, each finished by one trial (complete, pruned, or failed with an
error); a trial a killed driver left running is told FAIL (``interrupted``) when the same command
runs again, and its slot runs again (``slot_states``). Slot ``s`` is asked once slots
``0..s-parallel`` are finished, and its sampler and pruner see exactly those: they read the study
through a :class:`History`, which wraps ``Study.get_trials`` and also Optuna's private
``Study._get_trials`` (what its samplers and pruners call), and the sampler is rebuilt for each
slot with a seed hashed from (``sampler.seed``, ``s``). So a slot's parameters and its pruning
depend on the seed and the slots before it, never on timing.
"""
from __future__ import annotations

import copy
import hashlib
import math
import os
from typing import TYPE_CHECKING

from harness.cli.errors import InputError

if TYPE_CHECKING:
    from harness.tune.spec import TuneSpec

JOURNAL = "optuna_journal.log"
STORAGE_FILE = "storage.txt"          # where the run folder's study lives: "journal:FILE" or "rdb:URL"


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


def study_counts(study) -> dict:
    """Trials by outcome: a slot is finished by a complete, pruned or failed (with an error) trial;
    ``interrupted`` counts the attempts a stopped or killed driver left (their slots ran again)."""
    from optuna.trial import TrialState
    ts = study.get_trials(deepcopy=False)
    n = {s: sum(1 for t in ts if t.state == s) for s in (TrialState.COMPLETE, TrialState.PRUNED, TrialState.FAIL)}
    errored = sum(1 for t in ts if t.state == TrialState.FAIL and "error" in t.user_attrs)
    return {"finished": n[TrialState.COMPLETE] + n[TrialState.PRUNED] + errored, "complete": n[TrialState.COMPLETE],
            "pruned": n[TrialState.PRUNED], "failed": errored, "interrupted": n[TrialState.FAIL] - errored}


def best_trial(study):
    """The complete trial of the highest value; a tie goes to the lower slot."""
    from optuna.trial import TrialState
    ts = [t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)) if "slot" in t.user_attrs]
    return max(ts, key=lambda t: (t.value, -t.user_attrs["slot"])) if ts else None
