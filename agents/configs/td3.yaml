# Residual TD3 on top of MSMC (force-space residual, see sac.yaml).
algo: td3
n_envs: 16
residual_scale: 20.0
task:
  error_scale: 0.01
  tv_weight: 0.1
  failure_penalty: 100.0
policy_kwargs:
  net_arch: [64, 64]
hyperparameters:         # passed to stable_baselines3.TD3
  learning_rate: 0.0003
  buffer_size: 300000
  learning_starts: 10000
  batch_size: 256
  tau: 0.005
  gamma: 0.98
  train_freq: 1
  gradient_steps: 2
  policy_delay: 2
  action_noise_std: 0.1  # Gaussian exploration noise, in action units
eval_freq: 200000
eval_seeds: [10000, 10001]
checkpoint_freq: 200000
torch_threads: 1
