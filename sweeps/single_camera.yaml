# Appendix "single camera" (table "single-camera"): VoxAct-B on open_drawer with the front camera
# only vs front + both wrist cameras; 10 demos, 3 training seeds.
name: single_camera
table: single-camera
grid:
  tasks: [open_drawer]
  methods:
    - name: voxact_b
  demos: [10]
  seeds: [0, 1, 2]
  variations:
    - {name: "", cameras: [front, left_wrist, right_wrist]}
    - {name: single_camera, cameras: [front]}
evaluation: {val_episodes: 25, test_episodes: 25}
profiles:
  smoke:
    grid.demos: [2]
    grid.seeds: [0]
    evaluation: {val_episodes: 1, test_episodes: 2, image_size: 96, max_steps: 40}
  cpu:
    evaluation: {val_episodes: 25, test_episodes: 25}   # the paper's 25 validation episodes (issue 18); only the seeds and budgets shrink
  paper:
    resources: {train: {cpus: 4, gpus: 1}, select: {gpus: 0.25}, test: {gpus: 0.25}}
