# Optuna tuning of ACT (issue 16): ACT on open_drawer from 10 demos, training seed 0; each trial
# trains with the profile's budget and is scored by its best checkpoint's mean validation success
# (the validation episodes only: the test split is never run). Trials run as Ray stages, two at
# once; the median pruner stops a trial whose checkpoint falls below the median of the finished
# trials at the same training step. The search space is ACT's search_space (methods/act/runner.py)
# unless search_space below narrows it.
#   python -m harness tune sweeps/tune_act.yaml --profile cpu      (the measured study: 16 trials)
#   python -m harness tune sweeps/tune_act.yaml --dry-run          (the study, its space and budget)
# A sweep then uses the best trial's options: {name: act, options_from: runs/tune_act/best.yaml}
# On SAPIEN: `variation: {sim: sapien}` here (or `variation={sim: sapien}` on the command line).
name: tune_act
description: ACT's hyperparameters on open_drawer, 10 demos
method: act
tasks: [open_drawer]
demos: 10
seeds: [0]
profile: cpu
trials: 16
parallel: 2
objective: {metric: val_success, checkpoint: best}
sampler: {name: tpe, seed: 0, n_startup_trials: 5}
pruner: {name: median, n_startup_trials: 4, n_warmup_steps: 2000}
budget:
  options: {}                  # the profile's steps and checkpoints (profiles below may shorten them)
evaluation: {val_episodes: 10}
search_space: {}               # ACT's: lr, chunk_size, kl_weight, dropout, temporal_agg
profiles:
  cpu:                         # the measured study on a 2-core machine: each trial trains 2000 of the cpu
                               # profile's 5000 steps (checkpoints every 500), so 16 trials fit about 2.5 h
                               # wall at 2 at once (`--dry-run` prints the estimate); the tuned options are
                               # then trained in full beside the default, in a sweep whose tuned entry
                               # reads the study's best.yaml (options_from)
    budget: {options: {steps: 2000, checkpoint_every: 500}}
    pruner: {n_warmup_steps: 1000}
  smoke:                       # a few trials of tiny ACT (CI: tests/test_tune.py)
    output: runs/tune_act_smoke
    trials: 4
    demos: 2
    sampler: {n_startup_trials: 2}
    pruner: {n_startup_trials: 1, n_warmup_steps: 0}
    evaluation: {val_episodes: 2, max_steps: 10, shard_episodes: 0}
  paper:
    output: runs/tune_act_paper
    trials: 50
    parallel: 8
    evaluation: {val_episodes: 25}
    pruner: {n_warmup_steps: 20000}
    resources: {train: {cpus: 4, gpus: 1}, eval: {gpus: 0.25}}
