# RL Baselines3 Zoo hyperparameters for SAC (see ppo.yml for the command and the reasons).

CableRobotResidual-v0:
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  normalize: false
  learning_rate: !!float 3e-4
  buffer_size: 300000
  learning_starts: 10000
  batch_size: 256
  tau: 0.005
  gamma: 0.98
  train_freq: 1
  gradient_steps: 1
  ent_coef: 'auto_0.01'
  policy_kwargs: "dict(net_arch=[64, 64], log_std_init=-1.5)"

CableRobot-v0:
  env_kwargs:
    scenario: [base-wind, calm, dryden-light, gust-train, helix-breeze, hover-gust, kaimal,
               random-gusts, reach-train]
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  normalize: false
  learning_rate: !!float 3e-4
  buffer_size: 300000
  learning_starts: 10000
  batch_size: 256
  tau: 0.005
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  ent_coef: 'auto'
  policy_kwargs: "dict(net_arch=[256, 256])"
