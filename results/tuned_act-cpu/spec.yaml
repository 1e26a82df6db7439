name: tuned_act
description: ''
profile: cpu
sim: pybullet
table: tuned-vs-default
grid:
  tasks:
  - open_drawer
  methods:
  - name: act
    label: null
    options: {}
    options_from: null
    tuned: null
    sweep: {}
    demos: null
    tasks: null
    selection: null
    table: null
  - name: act
    label: act_tuned
    options:
      lr: 0.0002566092324151371
      chunk_size: 50
      kl_weight: 1.0
      dropout: 0.1
      temporal_agg: false
    options_from: results/tune_act-cpu/best.yaml
    tuned:
      file: results/tune_act-cpu/best.yaml
      study: tune_act.cpu
      tune_file: sweeps/tune_act.yaml
      profile: cpu
      value: 0.2
      trial: 2
      trials:
        finished: 16
        complete: 11
        pruned: 5
        failed: 0
        of: 16
      options:
        lr: 0.0002566092324151371
        chunk_size: 50
        kl_weight: 1.0
        dropout: 0.1
        temporal_agg: false
    sweep: {}
    demos: null
    tasks: null
    selection: null
    table: null
  demos:
  - 10
  seeds:
  - 0
  variations:
  - name: ''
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
  sims: null
exclude: []
evaluation:
  val_episodes: 10
  test_episodes: 25
  val_seed: null
  test_seed: null
  demo_seed: null
  image_size: 128
  max_steps: null
  shard_episodes: 5
  videos: 0
selection:
  strategy: best
resources:
  demos:
    cpus: 1.0
    gpus: 0.0
    memory_gb: null
  train:
    cpus: 1.0
    gpus: 0.0
    memory_gb: null
  select:
    cpus: 1.0
    gpus: 0.0
    memory_gb: null
  test:
    cpus: 1.0
    gpus: 0.0
    memory_gb: null
retries: 2
output: null
