name: baselines_open_drawer
description: open_drawer, cpu profile, ACT / Diffusion Policy / VoxPoser beside VoxAct-B
profile: cpu
sim: pybullet
table: sim-results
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
exclude: []
evaluation:
  val_episodes: 0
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
stall_s: 1800.0
output: null
