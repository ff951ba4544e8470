# benchmarks/baselines.py: REINFORCE/GPOMDP and PGPE with a linear policy on DoubleIntegrator-v0, all
# from the stabilising but poor gain K = [0.2, 0.8] (u = -K s, i.e. a = θᵀ s with θ = -K).
start_gain: {initial_gain: [[-0.2, -0.8]], bias: false}
variants:
  REINFORCE gpomdp + peters:
    algo: REINFORCE
    kwargs: {learning_rate: 0.01}
    policy_kwargs: {log_std_init: -1.0}
  REINFORCE gpomdp, no baseline:
    algo: REINFORCE
    kwargs: {learning_rate: 0.01, baseline: none}
    policy_kwargs: {log_std_init: -1.0}
  PGPE symmetric, ClipUp:
    algo: PGPE
    kwargs: {center_learning_rate: 0.01, stdev_init: 0.05}
# PGPE on InvertedPendulum-v5 (linear policy from zero), with the MuJoCo extra.
inverted_pendulum: {center_learning_rate: 0.05, stdev_init: 0.1}
