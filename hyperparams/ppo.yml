# RL Baselines3 Zoo hyperparameters (its own format, keyed by env id), e.g.
#   python -m rl_zoo3.train --algo ppo --env CableRobotResidual-v0 --gym-packages cable_env \
#       --conf-file hyperparams/ppo.yml
# normalize is false on purpose: both envs scale their observations already (errors in cm,
# forces in 100 N), and a model without VecNormalize statistics is scored by evaluate.py
# as it is. A run with normalize: true also works: evaluate.py --trust-pickle reads the
# vecnormalize.pkl RL Zoo saves next to the model (a pickle: see docs/security.md).

# The residual agent on top of MSMC: action = a force residual in [-1, 1]^3.
CableRobotResidual-v0:
  n_envs: 8
  n_timesteps: !!float 2e6
  policy: 'MlpPolicy'
  normalize: false
  n_steps: 256             # per env: 2048 steps per update
  batch_size: 512
  n_epochs: 5
  gamma: 0.98
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  learning_rate: !!float 3e-4
  policy_kwargs: "dict(net_arch=[64, 64], log_std_init=-1.5)"

# Raw tension control from scratch (four normalised tensions), on the train split.
CableRobot-v0:
  env_kwargs:
    scenario: [base-wind, calm, dryden-light, gust-train, helix-breeze, hover-gust, kaimal,
               random-gusts, reach-train]
  n_envs: 8
  n_timesteps: !!float 5e6
  policy: 'MlpPolicy'
  normalize: false
  n_steps: 256
  batch_size: 512
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  learning_rate: !!float 3e-4
  policy_kwargs: "dict(net_arch=[128, 128], log_std_init=-1.0)"
