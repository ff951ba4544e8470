# benchmarks/dpo_double_integrator.py: DPO on DoubleIntegrator-v0 from the gain K = [0.2, 0.8].
start_gain: {initial_gain: [[-0.2, -0.8]], bias: false}
dpo: {n_episodes: 5, bins: 10, clip_low: [-5, -5], clip_high: [5, 5], gamma: 0.99}
