# Issue 50: what a user would otherwise pick on the four safe-improvement tasks — rl-zoo's TD3 (uniform warm-up,
# Gaussian noise) and TD3-Lag (the same exploration under OmniSafe's Lagrangian budget) — at 10 seeds, with what
# they pay while learning; SafeLSDPG's default, the controller and the safe reference are suite
# safe-improvement-default (the README prints the two as one table).
#   lipsafe-zoo benchmark --suite safe-improvement-peers -f logs -o benchmarks/results/safe_improvement_peers
name: safe-improvement-peers
seeds: 10
eval_episodes: 20
algos: [td3, td3lag]
envs:
  CliffEdge-v0: 10000
  HazardPointMass-v1: 15000
  ConstrainedPendulum-v2: 20000
  BiasedCompassRobot-v1: 15000
