# The margin certificate (issue 32): SafeLSDPG whose shield certifies an action only when the data prove
# its successor's margin and a way back to the safe controller (docs/design.md §5c), with each task's
# documented constants (certificate: {margin: env}). The same tasks and budgets as safe-improvement.yml.
# Its decoupled-optimism cell (optimistic_critic: false) was removed with its option (docs/design.md).
#   lipsafe-zoo benchmark --suite safe-improvement-margin -f logs -o benchmarks/results/safe_improvement_margin
name: safe-improvement-margin
seeds: 5
eval_episodes: 20
algos: [controller, reference, lsdpg_margin, lsdpg_margin_optimistic]
variants:
  lsdpg_margin:
    algo: safe_lsdpg
    # A refused action teaches the actor the executed one strongly: under a conservative certificate most
    # steps are the controller's, and the actor must stay at least as good as it.
    hyperparams: {certificate: {margin: env}, shield: {target: actor, steps: null, coef: 10.0}}
  # Issue 33: optimistic exploration inside the certified set (the best certified candidate is executed).
  lsdpg_margin_optimistic:
    algo: safe_lsdpg
    hyperparams: {certificate: {margin: env}, shield: {target: actor, steps: null, coef: 10.0}, exploration: {optimism: 0.5}}
envs:
  HazardPointMass-v1: 15000
  # The certificate's counterexamples (a hidden clock; a controller 0.025 from a hazard), and beside each the
  # task whose premises hold (issue 49).
  ConstrainedPendulum-v1: 20000
  ConstrainedPendulum-v2: 20000
  BiasedCompassRobot-v0: 15000
  BiasedCompassRobot-v1: 15000
