# rl-zoo3 hyperparameters for SB3's PPO on the HAPI tasks (the baselines of sb3_hapi.experiments.compare).
#   python -m sb3_hapi.experiments.zoo train --algo ppo --env MountainCar-HAPI-v0 --conf-file zoo_configs/ppo.yml -f logs
# MountainCar: rl-zoo3 2.9.2's tuned MountainCar-v0 entry (rl_zoo3/hyperparams/ppo.yml), unchanged: 16 envs,
# VecNormalize, 1e6 steps. Our task differs from Gymnasium's (see dqn.yml); a starting point, not tuned for it.

MountainCar-HAPI-v0: &mountain_car
  normalize: true
  n_envs: 16
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  n_steps: 16
  gae_lambda: 0.98
  gamma: 0.99
  n_epochs: 4
  ent_coef: 0.0

MountainCarGravityUniform-HAPI-v0: *mountain_car
MountainCarGravityGaussian-HAPI-v0: *mountain_car
MountainCarActionUniform-HAPI-v0: *mountain_car
MountainCarActionGaussian-HAPI-v0: *mountain_car

# Chain: rl-zoo3's CartPole-v1-like settings with observation normalisation.
Chain-HAPI-v0: &chain
  normalize: "dict(norm_obs=True, norm_reward=False)"
  n_envs: 8
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  n_steps: 32
  batch_size: 256
  gae_lambda: 0.8
  gamma: 0.98
  n_epochs: 20
  ent_coef: 0.0
  learning_rate: lin_0.001
  clip_range: lin_0.2
StochasticChain-HAPI-v0: *chain

P3ATTracker-HAPI-v0:
  normalize: true
  n_envs: 8
  n_timesteps: !!float 2e5
  policy: 'MlpPolicy'
  n_steps: 64
  batch_size: 256
  gae_lambda: 0.95
  gamma: 0.99
  n_epochs: 10
  ent_coef: 0.0

# Gymnasium's MountainCar-v0 with the paper's absorbing-goal reward, through rl-zoo3's env_wrapper (no new env id);
# otherwise rl-zoo3 2.9.2's tuned MountainCar-v0 entry, unchanged.
MountainCar-v0:
  <<: *mountain_car
  env_wrapper: sb3_hapi.wrappers.GoalReward

# The 3-D mountain car: the 2-D car's tuned settings, not tuned for it.
MountainCar3D-HAPI-v0: *mountain_car

# Gymnasium's Acrobot-v1 through GoalReward (-1 per step, +100 at the goal), as the HAPI entries; otherwise rl-zoo3
# 2.9.2's tuned Acrobot-v1 entry (rl_zoo3/hyperparams/ppo.yml), unchanged: tuned on the raw reward, not on this one.
Acrobot-v1:
  env_wrapper: sb3_hapi.wrappers.GoalReward
  normalize: true
  n_envs: 16
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  n_steps: 256
  gae_lambda: 0.94
  gamma: 0.99
  n_epochs: 4
  ent_coef: 0.0
