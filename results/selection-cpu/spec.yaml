name: selection
description: ''
profile: cpu
sim: pybullet
table: checkpoint-selection
grid:
  tasks:
  - open_drawer
  - open_jar
  - put_item_in_drawer
  - hand_over_item
  methods:
  - name: voxact_b
    label: voxact_b_latest
    options: {}
    options_from: null
    tuned: null
    sweep: {}
    demos: null
    tasks: null
    selection: latest
    table: null
  - name: voxact_b
    label: null
    options: {}
    options_from: null
    tuned: null
    sweep: {}
    demos: null
    tasks: null
    selection: coordinate
    table: null
  - name: voxact_b
    label: voxact_b_full_grid
    options: {}
    options_from: null
    tuned: null
    sweep: {}
    demos: null
    tasks: null
    selection: full_grid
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
