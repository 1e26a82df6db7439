name: tune_act
description: ACT's hyperparameters on open_drawer, 10 demos
method: act
tasks:
- open_drawer
demos: 10
seeds:
- 0
profile: cpu
trials: 16
parallel: 2
objective:
  metric: val_success
  checkpoint: best
sampler:
  name: tpe
  seed: 0
  n_startup_trials: 5
pruner:
  name: median
  n_startup_trials: 4
  n_warmup_steps: 1000
budget:
  options:
    steps: 2000
    checkpoint_every: 500
search_space: {}
variation:
  name: ''
  fas: false
  nsv: false
  appearance: null
  cameras:
  - front
  - left_wrist
  - right_wrist
  sim: null
  test_sim: null
  table: null
evaluation:
  val_episodes: 10
  val_seed: null
  demo_seed: null
  image_size: 128
  max_steps: null
  shard_episodes: 5
resources:
  demos:
    cpus: 1.0
    gpus: 0.0
    memory_gb: null
  train:
    cpus: 1.0
    gpus: 0.0
    memory_gb: null
  eval:
    cpus: 1.0
    gpus: 0.0
    memory_gb: null
retries: 2
output: null
