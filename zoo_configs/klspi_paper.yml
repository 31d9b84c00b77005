# rl-zoo3 hyperparameters for KLSPI with the paper's settings (the flat baseline of Tables I-III).
# Every key but n_timesteps and callback is a constructor keyword argument.
#   python -m sb3_hapi.experiments.zoo train --algo klspi --env MountainCar-HAPI-v0 --conf-file zoo_configs/klspi_paper.yml -f logs
#
# Budget. rl-zoo3 calls model.learn(total_timesteps=n_timesteps), but the paper's budget is a number of
# collection *episodes*. So n_timesteps is an upper bound (episodes x the env's time limit, as if every episode
# timed out) and SB3's StopTrainingOnMaxEpisodes ends the collection after those episodes: the zoo run collects
# exactly what KLSPI(...).learn() collects without total_timesteps (collection_episodes episodes).
# `-n N -params callback:None` gives a plain budget of N steps instead.
#
# The paper's settings (section IV), to reproduce its numbers: every setting that the library's
# defaults change is given its paper value. rl-zoo3 reads one entry per env id from a file (or a
# `default` entry), so a variant is a second file.

MountainCar-HAPI-v0: &mountain_car
  n_timesteps: 10000              # 10 episodes x 1000 steps, an upper bound (see above)
  policy: 'HAPIPolicy'
  callback:
    - stable_baselines3.common.callbacks.StopTrainingOnMaxEpisodes:
        max_episodes: 10          # the paper's N = 10 collection episodes
  collection_episodes: 10
  gamma: 0.9
  kernel_widths: [0.5, 0.05]      # the paper's sigma
  exploration_rate: 0.1           # eta, plain epsilon-greedy on the online flat API estimate
  sticky_steps: 1
  goal_episodes: 0                # exactly the paper's N episodes, whether or not they reach the goal
  bound_values: false             # each LSTDQ solve once, whatever its values (the paper's LSPI)
  collection_policy: 'online'
  train_freq: 50                  # stands for the paper's "every time step" (a re-solve every 50 steps, at a fraction of the cost)
  resolve_growth: 0.0             # re-solve every train_freq steps (the library default re-solves geometrically)
  ridge: 1.0e-8                   # the paper's LSTDQ has no ridge (python -m benchmarks.mountain_car_tables --config paper)
  ald_threshold: 0.01             # the paper's one stated ALD threshold (section IV-C); IV-B gives none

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
