# Residual SAC on top of MSMC: u = u_MSMC + residual_scale * a, a in [-1, 1]^3 (force space).
algo: sac
n_envs: 16               # robots stepped together by the native vector env
residual_scale: 20.0     # N per unit action
initial_log_std: -1.5    # exploration std of the untrained policy, about 0.22 (SB3: about 1)
task:                    # reward of the training env (cable_env.sim.params.TaskParams)
  error_scale: 0.01      # reward -|e| / 1 cm
  tv_weight: 0.1         # weight of the tension total variation
  failure_penalty: 100.0
policy_kwargs:
  net_arch: [64, 64]
hyperparameters:         # passed to stable_baselines3.SAC
  learning_rate: 0.0003
  buffer_size: 300000
  learning_starts: 10000
  batch_size: 256
  tau: 0.005
  gamma: 0.98
  train_freq: 1
  gradient_steps: 2
  ent_coef: auto_0.01
eval_freq: 200000         # validate on held-out train seeds every this many steps
eval_seeds: [10000, 10001]
checkpoint_freq: 200000
torch_threads: 1
