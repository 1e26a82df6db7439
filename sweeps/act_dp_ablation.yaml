# Table "ablation_act_diffusion": ACT and Diffusion Policy with fixed acting/stabilizing arms
# (FAS) and with FAS and no size variation (FAS+NSV); 100 demos, 5 training seeds.
name: act_dp_ablation
table: ablation_act_diffusion
grid:
  tasks: [open_jar, open_drawer, put_item_in_drawer]
  methods:
    - name: diffusion_policy
    - name: act
  demos: [100]
  seeds: [0, 1, 2, 3, 4]
  variations:
    - {name: fas, fas: true}
    - {name: fas_nsv, fas: true, nsv: true}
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
