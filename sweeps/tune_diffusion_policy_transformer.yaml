# Optuna tuning of Diffusion Policy with the time-series diffusion transformer (issue 16; the
# paper's better variant on Open Drawer): open_drawer, 10 demos, training seed 0; each trial is
# scored by its best checkpoint's mean validation success (never the test split). The search
# space is Diffusion Policy's search_space (methods/diffusion_policy/runner.py).
#   python -m harness tune sweeps/tune_diffusion_policy_transformer.yaml --profile cpu
# A sweep then uses:
#   {name: diffusion_policy_transformer, options_from: runs/tune_diffusion_policy_transformer/best.yaml}
name: tune_diffusion_policy_transformer
description: Diffusion Policy (transformer) hyperparameters on open_drawer, 10 demos
method: diffusion_policy_transformer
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
search_space: {}               # lr, horizon, ema_power, p_drop_attn, crop_ratio
profiles:
  smoke:
    output: runs/tune_diffusion_policy_transformer_smoke
    trials: 4
    demos: 2
    sampler: {n_startup_trials: 2}
    pruner: {n_startup_trials: 1, n_warmup_steps: 0}
    evaluation: {val_episodes: 2, max_steps: 10, shard_episodes: 0}
  paper:
    output: runs/tune_diffusion_policy_transformer_paper
    trials: 50
    parallel: 8
    evaluation: {val_episodes: 25}
    pruner: {n_warmup_steps: 20000}
    resources: {train: {cpus: 4, gpus: 1}, eval: {gpus: 0.25}}
