# Issue 50: the critics learn the value of the shielded system (shield: {target: executed}: where the shield
# handed control over, the next action of their targets is the one executed next, the controller's or a
# replay's), with and without the pull toward the executed action. The pulls alone are each task's zoo entry
# (the cells cliff-edge.yml's lsdpg_margin_replay_uncertified and safe-improvement-margin.yml's lsdpg_margin,
# the same configuration and seeds).
#   lipsafe-zoo benchmark --suite safe-improvement-objective -f logs -o benchmarks/results/safe_improvement_objective
name: safe-improvement-objective
seeds: 3
eval_episodes: 20
algos: [controller, reference, executed, executed_no_pull]
variants:
  executed:
    algo: safe_lsdpg
    # The runs of ccdd009 inherited each entry's pull (CliffEdge-v0's 'uncertified'); the entries pull no more.
    hyperparams: {shield: {target: executed, coef: 10.0, steps: null}}
  executed_no_pull:
    algo: safe_lsdpg
    hyperparams: {shield: {target: executed, coef: 0.0, steps: null}}
envs:
  CliffEdge-v0: 10000
  HazardPointMass-v1: 15000
  ConstrainedPendulum-v2: 20000
  BiasedCompassRobot-v1: 15000
