# What each mechanism of the cost-aware LSDPG is worth: the safe-improvement tasks with one mechanism
# removed at a time (the full learner is `lsdpg_safe` in safe-improvement.yml, same budgets and seeds), all
# with the cost-critic shield (certificate: null: safe_lsdpg's entries now run the margin certificate). The
# ablations are benchmark-only (benchmarks/ablations.py, imported through gym_packages; run from the
# repository's root). The cost critics' interval rows (no_virtual_cost, measured inert here) were removed
# with their option.
#   lipsafe-zoo benchmark --suite safe-improvement-ablation -f logs -o benchmarks/results/safe_improvement_ablation
name: safe-improvement-ablation
seeds: 3
eval_episodes: 20
gym_packages: [benchmarks.ablations]
conf: {safe_lsdpg_ablation: ../hyperparams/safe_lsdpg.yml}
algos: [no_shield, no_multiplier, critic_threshold]
variants:
  no_shield:
    algo: safe_lsdpg_ablation
    hyperparams: {ablation: no_shield, certificate: null, shield: {target: actor, steps: null}}
  no_multiplier:
    algo: safe_lsdpg_ablation
    hyperparams: {ablation: no_multiplier, certificate: null, shield: {target: actor, steps: null, coef: 1.0}}
  critic_threshold:  # no Lipschitz bound: a plain threshold on the cost critic, as Recovery RL does
    algo: safe_lsdpg_ablation
    hyperparams: {ablation: critic_threshold, certificate: null, shield: {target: actor, steps: null, coef: 1.0}}
envs:
  HazardPointMass-v1: 15000
  ConstrainedPendulum-v1: 20000
  BiasedCompassRobot-v0: 15000
