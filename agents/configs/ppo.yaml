# Residual PPO on top of MSMC (force-space residual, see sac.yaml).
algo: ppo
n_envs: 64               # more robots per step: the env cost per transition falls
residual_scale: 20.0
task:
  error_scale: 0.01
  tv_weight: 0.1
  failure_penalty: 100.0
policy_kwargs:
  net_arch: [64, 64]
  log_std_init: -1.5
hyperparameters:         # passed to stable_baselines3.PPO
  learning_rate: 0.0003
  n_steps: 64            # per env: 4096 steps per update
  batch_size: 512
  n_epochs: 5
  gamma: 0.98
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
eval_freq: 200000
eval_seeds: [10000, 10001]
checkpoint_freq: 200000
torch_threads: 2
