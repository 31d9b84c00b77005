# rl-zoo3 hyperparameters for KLSPI (sb3_hapi.KLSPI: Gaussian kernels, ALD dictionary).
# Every key but n_timesteps and callback is a constructor keyword argument.
#   python -m sb3_hapi.experiments.zoo train --algo klspi --env MountainCar-HAPI-v0 --conf-file zoo_configs/klspi.yml -f logs
#
# Budget. rl-zoo3 calls model.learn(total_timesteps=n_timesteps), but the paper's budget is a number of
# collection *episodes*. So n_timesteps is an upper bound (episodes x the env's time limit, as if every episode
# timed out) and SB3's StopTrainingOnMaxEpisodes ends the collection after those episodes: the zoo run collects
# exactly what KLSPI(...).learn() collects without total_timesteps (collection_episodes episodes).
# `-n N -params callback:None` gives a plain budget of N steps instead.
#
# Defaults: only what the task fixes is set here; every other keyword argument is the library default,
# which goes beyond the paper (README, 'Defaults vs the paper'). The paper's settings: zoo_configs/klspi_paper.yml.

MountainCar-HAPI-v0: &mountain_car
  n_timesteps: 10000              # 10 episodes x 1000 steps, an upper bound (see above)
  policy: 'HAPIPolicy'
  callback:
    - stable_baselines3.common.callbacks.StopTrainingOnMaxEpisodes:
        max_episodes: 10          # the paper's N = 10 collection episodes
  collection_episodes: 10
  gamma: 0.9

# The paper's Models 2-5 (Table I): the same settings.
MountainCarGravityUniform-HAPI-v0: *mountain_car
MountainCarGravityGaussian-HAPI-v0: *mountain_car
MountainCarActionUniform-HAPI-v0: *mountain_car
MountainCarActionGaussian-HAPI-v0: *mountain_car

# Chain (section IV-A, Fig. 5): learning_starts = n_timesteps keeps every action uniformly random (no online
# solve), as the paper's uniformly drawn samples (10,000 on the stochastic chain). The budget is in samples here.
Chain-HAPI-v0: &chain
  n_timesteps: 10000
  policy: 'HAPIPolicy'
  learning_starts: 10000
  gamma: 0.9
  kernel_widths: [10.0]           # eq. (47): exp(-((x_i - x_j) / 10)^2) over the fixed dictionary {10 i | i = -9..9}
  dictionary: [-90.0, -80.0, -70.0, -60.0, -50.0, -40.0, -30.0, -20.0, -10.0, 0.0,
               10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0, 90.0]
StochasticChain-HAPI-v0: *chain

# P3-AT path tracker (section IV-C, Table III): 1000 collection episodes of at most 10 steps with uniformly
# random PD gains (learning_starts = n_timesteps: no online solve), as the paper and benchmarks/p3at_table3.py.
# Evaluate from (0, 0, 0) on P3ATTrackerEval-HAPI-v0 (zoo: --eval-env-kwargs start:"'evaluation'" command_noise:0.0).
P3ATTracker-HAPI-v0:
  n_timesteps: 10000              # 1000 episodes x 10 steps, an upper bound
  policy: 'HAPIPolicy'
  callback:
    - stable_baselines3.common.callbacks.StopTrainingOnMaxEpisodes:
        max_episodes: 1000
  collection_episodes: 1000
  learning_starts: 10000
  gamma: 0.9
  kernel_widths: [4.0, 4.0]       # the paper's RBF width 4 in (y, theta)
  ald_threshold: 0.01

# Beyond the paper: the 3-D mountain car and Gymnasium's goal tasks. These entries collect as KLSPI(...).learn()
# does without total_timesteps: N episodes, and more until N of them reached the goal, at most 30,000 steps
# (max_collection_steps); sb3_hapi.callbacks.GoalEpisodeBudget stops the run. On these tasks most early episodes
# time out, so a plain episode count (StopTrainingOnMaxEpisodes) could stop before the samples hold a goal.
# The 3-D car (4-D state, 5 actions, 2000-step limit): docs/results/generality.md measured HKLSPI at N = 20 (about
# 28,000 steps, success 1.00, 5 min on one core) and N = 10 (15,500 steps, success 0.93).
MountainCar3D-HAPI-v0:
  n_timesteps: 30000              # max_collection_steps, an upper bound (see above)
  policy: 'HAPIPolicy'
  callback:
    - sb3_hapi.callbacks.GoalEpisodeBudget:
        episodes: 20
        goal_episodes: 20
  collection_episodes: 20

# Gymnasium's MountainCar-v0 through rl-zoo3's env_wrapper: GoalReward gives -1 per step and +100 at the flag (the
# paper's absorbing goal), no new env id. generality.md: HKLSPI at N = 30 (about 5,900 steps) succeeds 1.00.
MountainCar-v0:
  env_wrapper: sb3_hapi.wrappers.GoalReward
  n_timesteps: 30000
  policy: 'HAPIPolicy'
  callback:
    - sb3_hapi.callbacks.GoalEpisodeBudget:
        episodes: 30
        goal_episodes: 30
  collection_episodes: 30

# Gymnasium's Acrobot-v1 through GoalReward, with the library's collection defaults (N = 10). Measured so far only
# on the raw Acrobot-v1 (docs/results/suite.md: HKLSPI about 5,200 steps, success 0.72): a starting point.
Acrobot-v1:
  env_wrapper: sb3_hapi.wrappers.GoalReward
  n_timesteps: 30000
  policy: 'HAPIPolicy'
  callback:
    - sb3_hapi.callbacks.GoalEpisodeBudget:
        episodes: 10
        goal_episodes: 10
  collection_episodes: 10
