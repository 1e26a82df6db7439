# Table "learned-detector" (not in the paper): VoxAct-B with the detector learned from the training
# scenes at validation and test, beside its sim_mask cell (the same trainings: test_detector is an
# evaluation-only field, so the gap is perception's cost), and the w/o Segment Anything ablation on
# both (sim_box; learned_box: the learned mask's bounding box). The learned detector trains in the
# sweep's own detector stage, once per task (its default spec: 20 training-split episodes, 1,000
# steps). Its voxact_b trainings are Table 1's and its voxact_b_wo_sam ones the ablations': a run
# folder seeded with those records and checkpoints reuses them.
name: learned_detector
table: learned-detector
grid:
  tasks: [open_jar, open_drawer, put_item_in_drawer, hand_over_item]
  methods:
    - name: voxact_b
    - name: voxact_b
      label: voxact_b_learned
      options: {test_detector: learned}
    - name: voxact_b_wo_sam
    - name: voxact_b_wo_sam
      label: voxact_b_wo_sam_learned
      options: {test_detector: learned_box}
  demos: [10]
  seeds: [0]
evaluation: {val_episodes: 25, test_episodes: 25}
profiles:
  smoke:
    grid.demos: [2]
    grid.tasks: [open_drawer]
    grid.methods:
      - name: voxact_b
      - name: voxact_b
        label: voxact_b_learned
        options: {test_detector: learned, test_detector_config: {train: {episodes: 1, every: 1000, steps: 20, width: 8, batch_size: 4}}}
    evaluation: {val_episodes: 1, test_episodes: 2, image_size: 96, max_steps: 40}
  cpu:
    evaluation: {val_episodes: 25, test_episodes: 25}
  paper:
    resources: {train: {cpus: 4, gpus: 1}, select: {gpus: 0.25}, test: {gpus: 0.25}}
