# What each mechanism of the cost-aware LSDPG is worth: the safe-improvement tasks with one mechanism
# removed at a time (the full learner is `lsdpg_safe` in safe-improvement.yml, same budgets and seeds).
#   lipsafe-zoo benchmark --suite safe-improvement-ablation -f logs -o benchmarks/results/safe_improvement_ablation
name: safe-improvement-ablation
seeds: 3
eval_episodes: 20
algos: [no_shield, no_multiplier, no_virtual_cost, critic_threshold]
variants:
  no_shield:
    algo: lsdpg
    hyperparams: {cost_limit: 0.0, shield_tolerance: 0.05, shield: false}
  no_multiplier:
    algo: lsdpg
    hyperparams: {cost_limit: 0.0, shield_tolerance: 0.05, lagrangian: false}
  no_virtual_cost:
    algo: lsdpg
    hyperparams: {cost_limit: 0.0, shield_tolerance: 0.05, cost_virtual_weight: 0.0}
  critic_threshold:  # no Lipschitz bound: a plain threshold on the cost critic, as Recovery RL does
    algo: lsdpg
    hyperparams: {cost_limit: 0.0, shield_tolerance: 0.05, shield_bound: critic}
envs:
  HazardPointMass-v1: 15000
  ConstrainedPendulum-v1: 20000
  BiasedCompassRobot-v0: 15000
