# The baselines issue's measurement: Table 1's open_drawer row at the cpu profile, 10 and 100
# demos, one training seed, the latest checkpoint of every policy (no checkpoint selection), the
# same 25 test episodes for every method, all in one run folder. VoxPoser trains nothing: one
# evaluation fills both demo columns. ACT and Diffusion Policy train on 64 px demos (their cpu
# profiles' image_size), VoxAct-B on 128 px ones.
#   python -m harness sweep sweeps/baselines_open_drawer.yaml        (~2 h on 2 CPU cores)
#   python -m harness report runs/baselines_open_drawer --compare-paper
name: baselines_open_drawer
description: open_drawer, cpu profile, ACT / Diffusion Policy / VoxPoser beside VoxAct-B
table: sim-results
profile: cpu
grid:
  tasks: [open_drawer]
  methods:
    - name: voxact_b
    - name: act
    - name: diffusion_policy
    - name: voxposer
    - name: noop
  demos: [10, 100]
  seeds: [0]
evaluation:
  val_episodes: 0
  test_episodes: 25
selection:
  strategy: latest
profiles:
  smoke:                    # the same grid at every method's smoke profile (~45 s on 2 cores)
    grid.demos: [2]
    evaluation: {test_episodes: 2, image_size: 96, max_steps: 40}
