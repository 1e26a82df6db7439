# Cross-simulator cells (no anchor in the paper): train on one simulator's demos, test on both.
# It measures how much a method leans on one renderer's pixels and one engine's contacts. A
# variation's `sim` is where its demos, training and validation run; `test_sim` where its test
# episodes run. The cross cells share training and checkpoint selection with the same-simulator
# ones (only their test stages differ).
name: cross_sim
table: cross-sim               # reports: the cross-sim table (variants as train->test columns)
grid:
  tasks: [open_drawer]
  methods:
    - name: voxact_b
    - name: act
  demos: [10]
  seeds: [0]
  variations:
    - {name: pybullet, sim: pybullet}
    - {name: sapien, sim: sapien}
    - {name: pybullet_to_sapien, sim: pybullet, test_sim: sapien}
    - {name: sapien_to_pybullet, sim: sapien, test_sim: pybullet}
evaluation: {val_episodes: 25, test_episodes: 25}
selection: {strategy: latest}
profiles:
  smoke:
    grid.demos: [2]
    evaluation: {val_episodes: 1, test_episodes: 2, image_size: 64, max_steps: 30}
  cpu:
    evaluation: {val_episodes: 10, test_episodes: 25}
  paper:
    resources: {train: {cpus: 4, gpus: 1}, select: {gpus: 0.25}, test: {gpus: 0.25}}
