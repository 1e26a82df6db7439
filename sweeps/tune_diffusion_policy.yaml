# Optuna tuning of Diffusion Policy, CNN U-Net backbone (issue 16): open_drawer, 10 demos, training
# seed 0; each trial is scored by its best checkpoint's mean validation success (never the test
# split). The search space is Diffusion Policy's search_space (methods/diffusion_policy/runner.py),
# with the transformer's attention dropout fixed: the U-Net has no attention to drop.
#   python -m harness tune sweeps/tune_diffusion_policy.yaml --profile cpu
# A sweep then uses: {name: diffusion_policy, options_from: runs/tune_diffusion_policy/best.yaml}
name: tune_diffusion_policy
description: Diffusion Policy (CNN) hyperparameters on open_drawer, 10 demos
method: diffusion_policy
tasks: [open_drawer]
demos: 10
seeds: [0]
profile: cpu
trials: 16
parallel: 2
objective: {metric: val_success, checkpoint: best}
sampler: {name: tpe, seed: 0, n_startup_trials: 5}
pruner: {name: median, n_startup_trials: 4, n_warmup_steps: 1000}
budget:
  options: {}                  # the profile's (cpu: 3000 steps, a checkpoint every 500)
evaluation: {val_episodes: 10}
search_space:
  p_drop_attn: 0.3             # transformer-only: fixed for the U-Net
profiles:
  smoke:
    output: runs/tune_diffusion_policy_smoke
    trials: 4
    demos: 2
    sampler: {n_startup_trials: 2}
    pruner: {n_startup_trials: 1, n_warmup_steps: 0}
    evaluation: {val_episodes: 2, max_steps: 10, shard_episodes: 0}
  paper:
    output: runs/tune_diffusion_policy_paper
    trials: 50
    parallel: 8
    evaluation: {val_episodes: 25}
    pruner: {n_warmup_steps: 20000}
    resources: {train: {cpus: 4, gpus: 1}, eval: {gpus: 0.25}}
