"""Shared parts of the algorithms' docstrings."""

COMMON_DOC = """
    Common keyword arguments (all algorithms):

    :param gamma: discount factor (paper: 0.9).
    :param ridge: relative ridge of every LSTDQ solve (times the mean diagonal of ``Phi^T Phi``).
    :param max_iterations: cap on policy iterations per API solve.
    :param tol: relative weight-change tolerance that stops policy iteration.
    :param bound_values: re-solve an API fit (a node, the flat fit, the online estimate) whose values leave the range
        its rewards allow with a 10 x, then 100 x ridge (default True; False: the paper's LSPI, each solve once).
    :param exploration_rate: eta of the epsilon-greedy collection (paper: 0.1).
    :param sticky_steps: steps a random exploratory action is held (default 10; until the samples can rank
        policies, a geometric number of steps of this mean, so short and long holds mix; 1: the paper's plain
        epsilon-greedy). Held actions explore a swing-up much further than single random steps.
    :param collection_episodes: episodes (per environment) collected by ``learn()`` without ``total_timesteps`` (paper: 10).
    :param goal_episodes: ``learn()`` without ``total_timesteps`` goes on collecting until this many episodes (per
        environment) reached the goal (default ``None``: as many as ``collection_episodes``; 0: exactly
        ``collection_episodes`` episodes, the paper's protocol).
    :param max_collection_steps: the most environment steps ``learn()`` without ``total_timesteps`` collects while it
        waits for ``goal_episodes`` (default 30,000); a warning says when it ran out.
    :param collection_policy: ``"online"`` (the paper: online flat API) or ``"tree"`` (hierarchical algorithms:
        collect with the combined policy once a goal was reached, refitted at most every ``tree_refit_freq`` steps and
        only after a re-solve grew the online batch).
    :param train_freq: the online API is re-solved on the buffer at most every ``train_freq`` steps.
    :param resolve_growth: ... and only once the buffer grew by this fraction since the last solve (default 0.2;
        0: every ``train_freq`` steps). A geometric schedule keeps the total re-solve cost linear in the samples.
    :param learning_starts: steps of uniformly random actions before the first online solve.
    :param buffer_size: replay buffer capacity.
    :param blas_threads: BLAS threads while fitting (default 1: fastest for these small systems on a
        shared machine; ``None`` leaves the BLAS default, better for 10^6-sample fits on many cores).
    :param seed: seeds exploration, the random initial policies and the environment.
    :param policy_kwargs: not taken (HAPI's policy is the tree; a non-empty dict raises a ValueError).
    :param tensorboard_log: TensorBoard log folder, as in SB3.
    :param verbose: 0 silent, 1 the SB3 logger's table after each fit.
    :param device: torch device of the (parameter-free) policy, as in SB3.
"""

HIERARCHY_DOC = """
    Hierarchy (Algorithm 1):

    :param beta: threshold factor of eq. (19), ``mu_i = beta * max V_i`` (paper: 0.3).
    :param n_min: the decomposition stops when at most ``n_min`` samples remain (paper: 100; chain: 20).
    :param max_depth: cap on the number of nodes.
    :param terminal_reward: ``r_T`` given to boundary samples (eq. 16); ``"auto"``: the largest terminal reward seen.
    :param shared_features: every node uses the root's features (dictionary); ``False``: each node builds its own
        ALD dictionary from its samples, as KLSPI run on the sub-MDP would (measured: no loss in success, fewer steps).
    :param node_init: initial policy of each node's policy iteration: ``"parent"`` (the parent's final policy, a warm
        start; default) or ``"random"`` (a fresh seeded random policy, as the root's).
    :param split_tolerance: beyond the paper: a node whose greedy action differs from its parent's on fewer than this
        fraction of its samples (its split changed almost nothing) becomes the last node (default 0.01; 0: the paper's
        rule, stop at ``n_min`` samples only). Each node's fraction is ``TreeNode.changed_actions``.

    Choice of the final tree (beyond the paper; **model-based**, :mod:`sb3_hapi.core.selection`):

    :param selection: ``"model"`` (default): fit one tree per candidate on the same samples, roll each tree's policy out
        in a k-nearest-neighbour local-linear model of the samples from the collected episodes' start states, and keep
        the tree with the fewest predicted steps to the goal (no environment interaction). ``None``: one tree (the paper).
        Without terminal samples or identifiable start states the model's own settings are fitted alone.
    :param candidates: the candidate trees, dicts of ``beta``, ``gamma`` (a discount other than the model's) and
        (HKLSPI) ``width_scale`` (a factor on the kernel widths); ``{}`` is the model's own settings, always the first
        candidate.
    :param model_neighbours: neighbours of each local-linear fit of the selection's model.
    :param selection_threads: threads fitting the candidates (``None``, the default: one per core, at most one per
        candidate; 1: inline). The choice is the same either way.
"""
