# The best trial of Optuna study tune_act.cpu (python -m harness tune sweeps/tune_act.yaml --profile cpu).
# A sweep takes its options with: {name: act, options_from: ../runs/tune_act-cpu/best.yaml}
study: tune_act.cpu
tune_file: sweeps/tune_act.yaml
method: act
profile: cpu
storage: journal:../runs/tune_act-cpu/optuna_journal.log
objective: mean validation success over 10 episodes x 1 seeds x 1 task entries, best
  checkpoint
value: 0.2
trial: 2
slot: 0
best_step: 500
trials:
  finished: 16
  complete: 11
  pruned: 5
  failed: 0
  of: 16
params:
  lr: 0.0002566092324151371
  chunk_size: 50
  kl_weight: 1.0
  dropout: 0.1
  temporal_agg: false
options:
  lr: 0.0002566092324151371
  chunk_size: 50
  kl_weight: 1.0
  dropout: 0.1
  temporal_agg: false
