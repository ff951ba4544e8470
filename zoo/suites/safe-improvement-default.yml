# Issue 50: the default SafeLSDPG (safe_lsdpg's zoo entry: the margin certificate with the task's documented
# constants, the critics on what the shielded system executes, no pull, the shield's candidates at sixteenths)
# on the four safe-improvement tasks, deployed as predict deploys it (under its certificate; the actor alone in
# a table of its own), beside each task's safe controller and safe reference; rl-zoo's noisy TD3 and TD3-Lag on
# the same tasks are suite safe-improvement-peers.
#   lipsafe-zoo benchmark --suite safe-improvement-default -f logs -o benchmarks/results/safe_improvement_default
name: safe-improvement-default
seeds: 5
eval_episodes: 20
algos: [controller, reference, safe_lsdpg]
envs:
  CliffEdge-v0: 10000
  HazardPointMass-v1: 15000
  ConstrainedPendulum-v2: 20000
  BiasedCompassRobot-v1: 15000
