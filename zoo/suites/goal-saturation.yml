# The pre-tanh penalty (saturation_coef, docs/design.md §5d) on the goal tasks of goal-conditioned, where
# LSDPG's failed FetchReach seeds ended far from every goal (returns -43.9 and -46.5 of -50). lsdpg's
# cells are goal-conditioned's own runs (benchmarks/adopt_runs.py: same settings, seeds and budgets).
#   python benchmarks/adopt_runs.py --suite goal-saturation -o benchmarks/results/goal_saturation \
#       --from benchmarks/results/goal_conditioned/runs.jsonl
#   lipsafe-zoo benchmark --suite goal-saturation -o benchmarks/results/goal_saturation
name: goal-saturation
seeds: 3
eval_episodes: 20
eval_freq: 1000
algos: [lsdpg, lsdpg_sat]
variants:
  lsdpg_sat:
    algo: lsdpg
    hyperparams: {saturation_coef: 0.001}
envs:
  GoalPoint-v0: 3000
  FetchReach-v4: 6000
