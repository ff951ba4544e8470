# Goal-conditioned tasks with hindsight relabelling: LSDPG (NeighbourHerReplayBuffer, zero random
# actions) with and without its neighbour terms, against TD3+HER (rl-zoo's settings: 1000 uniform
# random warm-up steps, then Gaussian noise 0.2). Success rate: info["is_success"] at the end of each
# deterministic evaluation episode, evaluated every eval_freq steps for the curves. FetchReach and
# PointMaze need the `robotics` extra. Budgets: what fits this project's 2-core CPU machine.
#   lipsafe-zoo benchmark --suite goal-conditioned -o benchmarks/results/goal_conditioned
name: goal-conditioned
seeds: 3
eval_episodes: 20
eval_freq: 1000
algos: [td3, lsdpg, lsdpg_noterms]
variants:
  # The ablation: only the Lipschitz actor and deterministic execution, no neighbour term.
  lsdpg_noterms:
    algo: lsdpg
    hyperparams: {virtual_weight: 0.0, proximal_coef: 0.0}
envs:
  GoalPoint-v0: 3000
  FetchReach-v4: 6000
  PointMaze_UMaze-v3: 10000
