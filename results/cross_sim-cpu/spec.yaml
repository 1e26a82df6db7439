name: cross_sim
description: ''
profile: cpu
sim: pybullet
table: cross-sim
grid:
  tasks:
  - open_drawer
  methods:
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
  - 10
  seeds:
  - 0
  variations:
  - name: pybullet
    fas: false
    nsv: false
    appearance: null
    cameras:
    - front
    - left_wrist
    - right_wrist
    sim: pybullet
    test_sim: null
    table: null
  - name: sapien
    fas: false
    nsv: false
    appearance: null
    cameras:
    - front
    - left_wrist
    - right_wrist
    sim: sapien
    test_sim: null
    table: null
  - name: pybullet_to_sapien
    fas: false
    nsv: false
    appearance: null
    cameras:
    - front
    - left_wrist
    - right_wrist
    sim: pybullet
    test_sim: sapien
    table: null
  - name: sapien_to_pybullet
    fas: false
    nsv: false
    appearance: null
    cameras:
    - front
    - left_wrist
    - right_wrist
    sim: sapien
    test_sim: pybullet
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
  strategy: latest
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
