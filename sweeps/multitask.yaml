# Table "multi-task-results": one policy for three tasks (10 demos each), tested on each task;
# 3 training seeds. A task group (a list inside grid.tasks) is trained jointly.
name: multitask
table: multi-task-results
grid:
  tasks:
    - [open_jar, open_drawer, put_item_in_drawer]
  methods:
    - name: act
    - name: voxact_b
  demos: [10]
  seeds: [0, 1, 2]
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
