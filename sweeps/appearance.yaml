# Appendix "new appearances" (table "new-appearances"): trained on 10 demos over the task's 3
# appearances (a random one per episode), 25 val + 25 test episodes, 3 training seeds.
name: appearance
table: new-appearances
grid:
  tasks: [open_jar, open_drawer]
  methods:
    - name: act
    - name: voxact_b
  demos: [10]
  seeds: [0, 1, 2]
  variations:
    - {name: new_appearance, appearance: random}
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
