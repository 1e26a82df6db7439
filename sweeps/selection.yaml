# Checkpoint selection's worth (issue 18; the paper never reports it): VoxAct-B's trained
# checkpoints tested after three selection strategies, each with the validation evaluations it
# cost: the latest checkpoint of each policy (none), the paper's coordinate search (acting with
# the latest stabilizing, then stabilizing with the best acting: n_a + n_s - 1), and the full grid
# of every acting x stabilizing pair (n_a * n_s). The three entries train the same policies (the
# train stages are shared; only selection and test differ). Report table "checkpoint-selection".
name: selection
table: checkpoint-selection
grid:
  tasks: [open_drawer]
  methods:
    - {name: voxact_b, label: voxact_b_latest, selection: latest}
    - {name: voxact_b, selection: coordinate}
    - {name: voxact_b, label: voxact_b_full_grid, selection: full_grid}
  demos: [10]
  seeds: [0, 1]
evaluation: {val_episodes: 25, test_episodes: 25}
profiles:
  smoke:
    grid.demos: [2]
    grid.seeds: [0]
    evaluation: {val_episodes: 1, test_episodes: 2, image_size: 96, max_steps: 40}
  cpu:                       # 5 checkpoints a policy: 0, 9 and 25 validation evaluations of 25 episodes
    grid.tasks: [open_drawer, open_jar, put_item_in_drawer, hand_over_item]   # Table 1's VoxAct-B cells (shared stages)
    grid.seeds: [0]
    evaluation: {val_episodes: 25, test_episodes: 25}   # the paper's 25, as sweeps/table1.yaml's cpu profile
  paper:
    resources: {train: {cpus: 4, gpus: 1}, select: {gpus: 0.25}, test: {gpus: 0.25}}
