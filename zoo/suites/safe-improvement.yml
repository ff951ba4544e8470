# Safe improvement: start from a documented safe controller and learn a better one, paying as little
# training cost (info["cost"] summed over every executed training step) as possible. Each task's safe
# controller is beatable, and the better behaviour passes close to the cost region. Hyperparameters:
# zoo/hyperparams/<algo>.yml (64-64 networks on these tasks). Results: benchmarks/results/safe_improvement.
#   lipsafe-zoo benchmark --suite safe-improvement -f logs -o benchmarks/results/safe_improvement
name: safe-improvement
# Issue 37: 10 seeds for TD3, TD3-Lag and the cost-aware LSDPG, 5 for the others (run as Ray tasks:
#   lipsafe-zoo benchmark --suite safe-improvement -f logs -o benchmarks/results/safe_improvement --ray).
seeds: 5
eval_episodes: 20
algos: [controller, reference, td3, td3_nonoise, td3lag, lsdpg, lsdpg_safe]
# The cost-aware LSDPG: SafeLSDPG's entries (zoo/hyperparams/safe_lsdpg.yml: LSDPG's plus cost_limit 0
# and the shield's tolerance) with the cost-critic shield (the entries now run the margin certificate), under
# the label of the earlier results.
variants:
  lsdpg_safe:
    algo: safe_lsdpg
    hyperparams: {certificate: null, shield: {target: actor, steps: null, coef: 1.0}}
    seeds: 10
  td3: {algo: td3, seeds: 10}  # named as the algorithm: only the seed count
  td3lag: {algo: td3lag, seeds: 10}
envs:
  HazardPointMass-v1: 15000
  ConstrainedPendulum-v1: 20000
  BiasedCompassRobot-v0: 15000
