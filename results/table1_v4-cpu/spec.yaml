name: table1
description: Table 1 of VoxAct-B (sim-results)
profile: cpu
sim: pybullet
table: sim-results
grid:
  tasks:
  - open_drawer
  - open_jar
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
  - name: voxposer
    label: null
    options: {}
    options_from: null
    tuned: null
    sweep: {}
    demos: null
    tasks: null
    selection: null
    table: null
  - name: bimanual_peracts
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
  - name: expert
    label: null
    options: {}
    options_from: null
    tuned: null
    sweep: {}
    demos: null
    tasks: null
    selection: null
    table: null
  - name: noop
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
exclude:
- method: bimanual_peracts
  task: null
  demos: 100
  seed: null
  variation: null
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
  video_every: 2
  episode_timeout_s: 900.0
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
stall_s: 1800.0
output: null
