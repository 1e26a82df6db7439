# Table "abl-results": VoxAct-B and its four ablations on open_drawer, 10 demos, 5 training seeds.
name: ablations
table: abl-results
grid:
  tasks: [open_drawer]
  methods:
    - name: voxact_b
    - name: voxact_b_wo_vlm
    - name: voxact_b_wo_sam
    - name: voxact_b_wo_acting_stabilizing
    - name: voxact_b_wo_arm_id
  demos: [10]
  seeds: [0, 1, 2, 3, 4]
evaluation: {val_episodes: 25, test_episodes: 25}
profiles:
  smoke:
    grid.demos: [2]
    grid.seeds: [0]
    evaluation: {val_episodes: 1, test_episodes: 2, image_size: 96, max_steps: 40}
  cpu:
    grid.seeds: [0, 1, 2]
    evaluation: {val_episodes: 25, test_episodes: 25}   # the paper's 25 validation episodes (issue 18); only the seeds and budgets shrink
  paper:
    resources: {train: {cpus: 4, gpus: 1}, select: {gpus: 0.25}, test: {gpus: 0.25}}
