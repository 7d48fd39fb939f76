# SAC from scratch on CableRobot-v0 itself (see scratch_ppo.yaml): the plant's 22
# observations in, the four tension commands out, no base law, no observer.
algo: sac
agent: scratch
start_at_hover: true     # the untrained mean action holds the payload still (agents/scratch.py)
initial_log_std: -1.5    # exploration std 0.22 before tanh (SB3's start, about 1, is near
                         # uniform over the tension range and crashes within 0.5 s)
n_envs: 16               # robots stepped together by the native vector env
task:                    # the env's own reward (see scratch_ppo.yaml for error_scale)
  error_scale: 1.0
  tv_weight: 0.1
  failure_penalty: 100.0
policy_kwargs:
  net_arch: [64, 64]
hyperparameters:         # passed to stable_baselines3.SAC
  learning_rate: 0.0003
  buffer_size: 1000000
  learning_starts: 10000
  batch_size: 256
  tau: 0.005
  gamma: 0.99
  train_freq: 1
  gradient_steps: 2      # 2 updates per 16 transitions: what 25 minutes on one core allow
  ent_coef: auto
eval_freq: 100000
eval_seeds: [10000, 10001, 10002]
eval_scenarios: [base-wind, dryden-figure8, dryden-gusty, dryden-light, gust-train,
                 helix-breeze, kaimal, random-gusts]
selection_tv_ratio: 5.0
checkpoint_freq: 350000
torch_threads: 1
