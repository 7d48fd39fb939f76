# ppo.yaml with mpc as the base law instead of msmc.
algo: ppo
n_envs: 64               # more robots per step: the env cost per transition falls
residual_scale: 5.0      # N per unit action: MSMC tracks to about a millimetre, 20 N was coarse
residual:
  filter_tau: 0.03       # s, low-pass of the residual (0.1 s gave up tracking, 0 raised TV)
  previous_residual: true  # the filter's state is part of the agent's state
  history: 2             # past (error, d-hat) pairs ...
  history_stride: 5      # ... 50 ms apart
  fine_error: true       # error also in mm (MSMC's steady error is sub-millimetre)
  log_error: 0.0002      # m; reward -log(1 + |e|/0.2 mm): relative error, as the ratios score
  command_lag: false     # T_cmd - T observed: slowed learning, did not stop the oscillation
  base: mpc              # the law the residual corrects (default msmc)
caps:                    # CAPS smoothness regulariser (agents/smoothness.py)
  temporal: 0.3          # weight of |pi(s_t) - pi(s_t+1)|^2
  spatial: 0.3           # weight of |pi(s) - pi(s + noise)|^2
  sigma: 0.05            # noise std, observation units
  batch_size: 256
task:
  error_scale: 1.0       # m: the linear error term is negligible next to the log term
  tv_weight: 100.0       # tension variation weighed against the log error (0.1 did nothing)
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
# Model selection on held-out train seeds, over the train scenarios of the tracking track
# (the audit's) plus random-gusts (its randomised winch lag is where a residual oscillates).
eval_freq: 250000
eval_seeds: [10000, 10001, 10002]
eval_scenarios: [base-wind, dryden-figure8, dryden-gusty, dryden-light, gust-train,
                 helix-breeze, kaimal, random-gusts]
selection_tv_ratio: 1.1  # checkpoints whose TV ratio exceeds this pay for it squared
checkpoint_freq: 500000
torch_threads: 1
