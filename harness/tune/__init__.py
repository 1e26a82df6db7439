"""``python -m harness tune FILE``: an Optuna study of one method's hyperparameters, its trials run
as Ray stages through the sweep machinery (harness/sweep/execute.py's ``Sweep``).

The modules, in the order a study uses them (each reads top to bottom):

- ``spec.py``: the tune file's schema (``TuneSpec``, whose ``evaluation`` and ``resources`` are
  the sweep spec's own models with a study's defaults), ``load_tune`` and its checks, and a trial
  as the one-method sweep it runs (``trial_spec``).
- ``space.py``: the search space, the runner's ``search_space(trial)`` as Optuna distributions
  narrowed as the tune file says, and the trial a runner's ``search_space`` sees.
- ``study.py``: the study's storage (a journal file in the run folder, or an RDB URL), the repair
  of a journal a killed driver left, the slots, and the sampler and pruner that see only the
  slots before theirs, so that a killed and resumed study ends where an uninterrupted one does.
- ``trials.py``: one trial on the sweep's stages: demos, training, a validation evaluation of
  each checkpoint as it is saved, the pruner's verdict, a pruned trial's training cancelled.
- ``driver.py``: ``run_study``, the ask / run / tell loop, ``parallel`` trials at a time.
- ``outputs.py``: the live status, ``harness status`` of a tune run folder, and the files
  (``trials.parquet``, ``best.yaml``, the figures, ``summary.json``).
- ``preview.py``: ``--dry-run``, the study, its space, budget and cost, nothing written.

The names below are what the command line (harness/cli/runs.py) and the tests use.
"""
from harness.tune.driver import run_study
from harness.tune.outputs import study_status, study_status_text, summary_text
from harness.tune.preview import dry_run, dry_run_text
from harness.tune.space import NarrowedTrial, first_value, options_for, runner_space, space_of
from harness.tune.spec import TuneSpec, checked_trial_spec, load_tune, trial_spec
from harness.tune.study import JOURNAL, STORAGE_FILE, open_storage, repair_journal

__all__ = ["JOURNAL", "STORAGE_FILE", "NarrowedTrial", "TuneSpec", "checked_trial_spec", "dry_run", "dry_run_text",
           "first_value", "load_tune", "open_storage", "options_for", "repair_journal", "run_study", "runner_space",
           "space_of", "study_status", "study_status_text", "summary_text", "trial_spec"]
