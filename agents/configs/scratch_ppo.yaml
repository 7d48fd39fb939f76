# PPO from scratch on CableRobot-v0 itself: the plant's 22 observations in, the four
# tension commands out (Box(-1, 1, (4,)) onto [5, 250] N), no base law, no observer.
algo: ppo
agent: scratch
start_at_hover: true     # the untrained mean action holds the payload still (agents/scratch.py)
n_envs: 64               # the plant alone steps about 10^5 robot-steps/s: the network dominates
task:                    # the env's own reward, -|e|/error_scale - tv_weight TV - failure
  error_scale: 1.0       # m; at the default 0.1 m, -10|e| per step outweighed the failure
                         # penalty within the horizon, so ending an episode early paid
  tv_weight: 0.1         # the env's default weight of the tension variation
  failure_penalty: 100.0
policy_kwargs:
  net_arch: [64, 64]
  log_std_init: -1.5     # exploration std 0.22 of the action range (27 N per cable)
hyperparameters:         # passed to stable_baselines3.PPO
  learning_rate: 0.0003
  n_steps: 128           # per env: 8192 steps per update
  batch_size: 1024
  n_epochs: 5
  gamma: 0.99            # horizon about 1 s: the payload's response to a tension step
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
# Model selection on held-out train seeds over the same validation set as the residual
# (agents/configs/ppo.yaml), the same score: RMSE ratio to msmc, TV ratio above the budget
# paid for squared. The budget is wide: a from-scratch policy chatters.
eval_freq: 500000
eval_seeds: [10000, 10001, 10002]
eval_scenarios: [base-wind, dryden-figure8, dryden-gusty, dryden-light, gust-train,
                 helix-breeze, kaimal, random-gusts]
selection_tv_ratio: 5.0
checkpoint_freq: 1000000
torch_threads: 1
