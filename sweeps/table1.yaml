# Table "sim-results" (Table 1): 4 tasks x 5 methods x {10, 100} demos x 5 training seeds;
# Bimanual PerActs has no 100-demo column. expert and noop are reference rows (upper and lower
# bounds of the simulator's tasks; not in the paper's table).
name: table1
description: Table 1 of VoxAct-B (sim-results)
table: sim-results
profile: smoke
grid:
  tasks: [open_jar, open_drawer, put_item_in_drawer, hand_over_item]
  methods:
    - name: diffusion_policy
    - name: act
    - name: voxposer
    - name: bimanual_peracts
    - name: voxact_b
    - name: expert
    - name: noop
  demos: [10, 100]
  seeds: [0, 1, 2, 3, 4]
exclude:
  - {method: bimanual_peracts, demos: 100}
evaluation:
  val_episodes: 25
  test_episodes: 25
  image_size: 128
selection:
  strategy: auto          # best checkpoint for one-policy methods, the paper's coordinate search for two
resources:
  demos: {cpus: 1}
  train: {cpus: 1}
  select: {cpus: 1}
  test: {cpus: 1}
retries: 2
profiles:
  smoke:                  # the whole grid on 2 CPU cores in minutes (CI, `make run`)
    grid.demos: [10]         # the table's own 10-demo column, so the report shows the smoke cells
    grid.seeds: [0]
    evaluation: {val_episodes: 1, test_episodes: 2, image_size: 96, max_steps: 40}
  cpu:                    # honest small-scale numbers on a laptop
    grid.seeds: [0, 1, 2]
    evaluation: {val_episodes: 25, test_episodes: 25}   # the paper's 25 validation episodes (issue 18); only the seeds and budgets shrink
  paper:                  # the paper's protocol (GPU machines / a Ray cluster)
    resources:
      train: {cpus: 4, gpus: 1}
      select: {cpus: 1, gpus: 0.25}
      test: {cpus: 1, gpus: 0.25}
