# rl-zoo3 hyperparameters for SB3's DQN on the HAPI tasks (the baselines of sb3_hapi.experiments.compare).
#   python -m sb3_hapi.experiments.zoo train --algo dqn --env MountainCar-HAPI-v0 --conf-file zoo_configs/dqn.yml -f logs
# MountainCar: rl-zoo3 2.9.2's tuned MountainCar-v0 entry (rl_zoo3/hyperparams/dqn.yml), unchanged. Our task
# differs from Gymnasium's (2 actions, goal 0.45, reward -1 / +100, 1000-step limit, paper eq. 48), so these are
# a starting point, not tuned for it. sb3_hapi.experiments.zoo runs torch with --num-threads 1 by default.

MountainCar-HAPI-v0: &mountain_car
  n_timesteps: !!float 1.2e5
  policy: 'MlpPolicy'
  learning_rate: !!float 4e-3
  batch_size: 128
  buffer_size: 10000
  learning_starts: 1000
  gamma: 0.98
  target_update_interval: 600
  train_freq: 16
  gradient_steps: 8
  exploration_fraction: 0.2
  exploration_final_eps: 0.07
  policy_kwargs: "dict(net_arch=[256, 256])"

MountainCarGravityUniform-HAPI-v0: *mountain_car
MountainCarGravityGaussian-HAPI-v0: *mountain_car
MountainCarActionUniform-HAPI-v0: *mountain_car
MountainCarActionGaussian-HAPI-v0: *mountain_car

# Chain: observations are integers in [-100, 100], so they are normalised (rewards are not); otherwise
# rl-zoo3's Acrobot-v1-like small discrete-control settings.
Chain-HAPI-v0: &chain
  n_timesteps: !!float 5e4
  policy: 'MlpPolicy'
  normalize: "dict(norm_obs=True, norm_reward=False)"
  learning_rate: !!float 1e-3
  batch_size: 64
  buffer_size: 50000
  learning_starts: 1000
  gamma: 0.99
  target_update_interval: 500
  train_freq: 4
  gradient_steps: 1
  exploration_fraction: 0.3
  exploration_final_eps: 0.05
  policy_kwargs: "dict(net_arch=[64, 64])"
StochasticChain-HAPI-v0: *chain

# P3-AT: 10-step collection episodes from random starts (evaluate on P3ATTrackerEval-HAPI-v0).
P3ATTracker-HAPI-v0:
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  learning_rate: !!float 6.3e-4
  batch_size: 128
  buffer_size: 50000
  learning_starts: 1000
  gamma: 0.99
  target_update_interval: 250
  train_freq: 4
  gradient_steps: -1
  exploration_fraction: 0.12
  exploration_final_eps: 0.1
  policy_kwargs: "dict(net_arch=[256, 256])"

# Gymnasium's MountainCar-v0 with the paper's absorbing-goal reward (-1 per step, +100 at the flag): rl-zoo3's
# env_wrapper, no new env id. Otherwise rl-zoo3 2.9.2's tuned MountainCar-v0 entry, unchanged (120,000 steps).
MountainCar-v0:
  <<: *mountain_car
  env_wrapper: sb3_hapi.wrappers.GoalReward

# The 3-D mountain car (4-D, 5 actions, 2000-step limit): the 2-D car's tuned settings, not tuned for it, with
# 100,000 steps; the wider state asks for longer exploration (uniform random actions never reach its goal).
MountainCar3D-HAPI-v0:
  <<: *mountain_car
  n_timesteps: !!float 1e5
  exploration_fraction: 0.3

# Gymnasium's Acrobot-v1 through GoalReward (-1 per step, +100 at the goal), as the HAPI entries; otherwise rl-zoo3
# 2.9.2's tuned Acrobot-v1 entry (rl_zoo3/hyperparams/dqn.yml), unchanged: tuned on the raw reward, not on this one.
Acrobot-v1:
  env_wrapper: sb3_hapi.wrappers.GoalReward
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  learning_rate: !!float 6.3e-4
  batch_size: 128
  buffer_size: 50000
  learning_starts: 0
  gamma: 0.99
  target_update_interval: 250
  train_freq: 4
  gradient_steps: -1
  exploration_fraction: 0.12
  exploration_final_eps: 0.1
  policy_kwargs: "dict(net_arch=[256, 256])"
