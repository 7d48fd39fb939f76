# Residual TD3 on MSMC, the residual task of ppo.yaml (5 N, tau 0.03 s, log error, CAPS).
# (SB3's TD3 has no gSDE.)
algo: td3
n_envs: 32
residual_scale: 5.0
residual:
  filter_tau: 0.03
  previous_residual: true
  history: 2
  history_stride: 5
  fine_error: true
  log_error: 0.0002
  command_lag: false
caps:
  temporal: 0.3
  spatial: 0.3
  sigma: 0.05
  batch_size: 256
task:
  error_scale: 1.0
  tv_weight: 100.0
  failure_penalty: 100.0
policy_kwargs:
  net_arch: [64, 64]
hyperparameters:
  learning_rate: 0.0003
  buffer_size: 300000
  learning_starts: 10000
  batch_size: 256
  tau: 0.005
  gamma: 0.98
  train_freq: 1
  gradient_steps: 2
  policy_delay: 2
  action_noise_std: 0.1
eval_freq: 50000
eval_seeds: [10000, 10001, 10002]
eval_scenarios: [base-wind, dryden-figure8, dryden-gusty, dryden-light, gust-train,
                 helix-breeze, kaimal, random-gusts]
selection_tv_ratio: 1.1
checkpoint_freq: 50000
torch_threads: 1
