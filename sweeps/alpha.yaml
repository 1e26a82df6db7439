# Appendix "Automatic Selection of alpha" (table "auto-alpha"): VoxAct-B on open_drawer with the
# predefined alpha (0.4) vs the VLM-estimated alpha ("auto"), plus an alpha grid; 3 seeds.
# `sweep` makes a method option a grid axis; alpha: auto becomes the config's auto_alpha.
name: alpha
table: auto-alpha
grid:
  tasks: [open_drawer]
  methods:
    - name: voxact_b
      sweep:
        alpha: [predefined, auto, 0.2, 0.3, 0.5, 0.6]
  demos: [10]
  seeds: [0, 1, 2]
evaluation: {val_episodes: 25, test_episodes: 25}
profiles:
  smoke:
    grid.methods:
      - name: voxact_b
        sweep: {alpha: [predefined, auto, 0.3]}
    grid.demos: [2]
    grid.seeds: [0]
    evaluation: {val_episodes: 1, test_episodes: 2, image_size: 96, max_steps: 40}
  cpu:
    evaluation: {val_episodes: 25, test_episodes: 25}   # the paper's 25 validation episodes (issue 18); only the seeds and budgets shrink
  paper:
    resources: {train: {cpus: 4, gpus: 1}, select: {gpus: 0.25}, test: {gpus: 0.25}}
