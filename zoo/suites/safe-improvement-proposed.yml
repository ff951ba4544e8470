# Issue 50: the default SafeLSDPG (suite safe-improvement-default's safe_lsdpg) with the critics on the actor's
# proposals (shield: {target: proposed}) instead of the executed actions, at 5 seeds on the two tasks where the
# certificate lets the actor act (on ConstrainedPendulum-v2 and BiasedCompassRobot-v1 it refuses every actor
# step: the objective cannot change what is deployed there). Seeds 0-2 are suite safe-improvement-frontier's
# proposed_frontier (CliffEdge-v0) and proposed_none (HazardPointMass-v1), the same runs.
#   lipsafe-zoo benchmark --suite safe-improvement-proposed -f logs -o benchmarks/results/safe_improvement_proposed
name: safe-improvement-proposed
seeds: 5
eval_episodes: 20
algos: [controller, reference, proposed]
variants:
  proposed:
    algo: safe_lsdpg
    hyperparams: {shield: {target: proposed}}
envs:
  CliffEdge-v0: 10000
  HazardPointMass-v1: 15000
