name: appearance
description: ''
profile: cpu
sim: pybullet
table: new-appearances
grid:
  tasks:
  - open_jar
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
  - name: voxact_b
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
  - 10
  seeds:
  - 0
  - 1
  - 2
  variations:
  - name: new_appearance
    fas: false
    nsv: false
    appearance: random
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
