# Tuned against default ACT (issue 16): the options the Optuna study found (its best.yaml, read
# through options_from) trained in full at the profile's budget beside ACT's own profile options,
# on the same demos, the same validation episodes for checkpoint selection (the paper's protocol
# for a one-policy method: the best checkpoint) and the same test episodes. Report table
# "tuned-vs-default".
#   python -m harness sweep sweeps/tuned_act.yaml --profile cpu
# The study it reads is committed (results/tune_act-cpu, from
# `python -m harness tune sweeps/tune_act.yaml --profile cpu`); point options_from at your own
# study's best.yaml to compare another.
name: tuned_act
table: tuned-vs-default
grid:
  tasks: [open_drawer]
  methods:
    - {name: act}
    - {name: act, label: act_tuned, options_from: results/tune_act-cpu/best.yaml}
  demos: [10]
  seeds: [0]
evaluation: {val_episodes: 25, test_episodes: 25}
selection: {strategy: best}
profiles:
  smoke:
    grid.demos: [2]
    evaluation: {val_episodes: 1, test_episodes: 2, image_size: 64, max_steps: 30}
  cpu:                       # 5 checkpoints a policy, each scored on 10 validation episodes
    evaluation: {val_episodes: 10, test_episodes: 25}
  paper:
    grid.seeds: [0, 1, 2]
    resources: {train: {cpus: 4, gpus: 1}, select: {gpus: 0.25}, test: {gpus: 0.25}}
