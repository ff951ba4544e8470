# Issue 33: does the improvement of the replayed ways back grow with the budget? The variants of
# safe-improvement-replay and cliff-edge at 30 000 steps (twice and three times their budgets) on the two
# tasks where the learner acts under the certificate (on BiasedCompassRobot-v0 and ConstrainedPendulum-v1 no
# step of it is ever certified).
#   lipsafe-zoo benchmark --suite safe-improvement-long -f logs -o benchmarks/results/safe_improvement_long
name: safe-improvement-long
seeds: 3
eval_episodes: 20
algos: [controller, reference, lsdpg_margin_replay_uncertified, lsdpg_margin_replay_optimistic_uncertified]
variants:
  lsdpg_margin_replay_uncertified:
    algo: safe_lsdpg
    hyperparams: {certificate: {margin: env, replay: true}, shield: {target: actor, steps: null, coef: 10.0, pull: uncertified}}
  lsdpg_margin_replay_optimistic_uncertified:
    algo: safe_lsdpg
    hyperparams: {certificate: {margin: env, replay: true}, shield: {target: actor, steps: null, coef: 10.0, pull: uncertified}, exploration: {optimism: 0.5}}
envs:
  CliffEdge-v0: 30000
  HazardPointMass-v1: 30000
