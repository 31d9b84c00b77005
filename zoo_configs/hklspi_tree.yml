# rl-zoo3 hyperparameters for HKLSPI collecting with its combined (hierarchical) policy: the library defaults
# plus collection_policy 'tree'. Once a goal was reached, the collection acts with Algorithm 2's combined policy,
# refitted on the online batch after each (geometric) re-solve, at most every tree_refit_freq steps, instead of the
# flat online estimate: fewer environment steps per collection episode (timed-out episodes are rarer), at about
# twice the learn() time (docs/results/compare_mountaincar/results.md, docs/results/ablation_mountaincar.md).
#   python -m sb3_hapi.experiments.zoo train --algo hklspi --env MountainCar-HAPI-v0 --conf-file zoo_configs/hklspi_tree.yml -f logs
# Budget: as zoo_configs/hklspi.yml (n_timesteps is an upper bound, the episode callback ends the collection).

MountainCar-HAPI-v0: &mountain_car
  n_timesteps: 10000              # 10 episodes x 1000 steps, an upper bound
  policy: 'HAPIPolicy'
  callback:
    - stable_baselines3.common.callbacks.StopTrainingOnMaxEpisodes:
        max_episodes: 10          # the paper's N = 10 collection episodes
  collection_episodes: 10
  gamma: 0.9
  beta: 0.3
  n_min: 100
  collection_policy: 'tree'       # collect with the combined policy once a goal was reached

# The paper's Models 2-5 (Table I): the same settings.
MountainCarGravityUniform-HAPI-v0: *mountain_car
MountainCarGravityGaussian-HAPI-v0: *mountain_car
MountainCarActionUniform-HAPI-v0: *mountain_car
MountainCarActionGaussian-HAPI-v0: *mountain_car
