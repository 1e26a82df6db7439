name: act_dp_ablation
description: ''
profile: cpu
sim: pybullet
table: ablation_act_diffusion
grid:
  tasks:
  - open_jar
  - open_drawer
  - put_item_in_drawer
  methods:
  - name: diffusion_policy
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
    label: null
    options: {}
    options_from: null
    tuned: null
    sweep: {}
    demos: null
    tasks: null
    selection: null
    table: null
  demos:
  - 100
  seeds:
  - 0
  - 1
  - 2
  variations:
  - name: fas
    fas: true
    nsv: false
    appearance: null
    cameras:
    - front
    - left_wrist
    - right_wrist
    sim: null
    test_sim: null
    table: null
  - name: fas_nsv
    fas: true
    nsv: true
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
  val_episodes: 25
  test_episodes: 25
  val_seed: null
  test_seed: null
  demo_seed: null
  image_size: 128
  max_steps: null
  shard_episodes: 5
  videos: 0
selection:
  strategy: auto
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
