# lipsafe's DPO (docs/design.md §4): deterministic execution, a grid of macrostates, pessimistic IVI on the
# transferred actions, projected regression. Grid-based, so only low-dimensional tasks (at most 4
# observation dimensions) are listed. L_Δs bounds how much the displacement s' − s of one action
# changes across states: MiniGolf's is about 0.3 (friction varies with distance); the double
# integrator's is |A − I| per coordinate. The MiniGolf and DoubleIntegrator entries follow
# benchmarks/dpo_minigolf.py and benchmarks/dpo_linear.py; the others are untuned.
.base: &base
  policy: LinearPolicy
  n_episodes: 10
  bins: 10
  gamma: 0.99
  learning_rate: 0.01

Pendulum-v1: {<<: *base, n_timesteps: 20000}
MountainCarContinuous-v0: {<<: *base, n_timesteps: 20000}
HazardPointMass-v0: {<<: *base, n_timesteps: 20000, bins: 6}
ConstrainedPendulum-v0: {<<: *base, n_timesteps: 20000}
MiniGolf-v0:
  <<: *base
  n_timesteps: 3000
  policy: RBFPolicy
  n_episodes: 20
  lipschitz_delta: 0.3
  policy_kwargs: {n_centres: 8}
DoubleIntegrator-v0:
  <<: *base
  n_timesteps: 5000
  n_episodes: 5
  clip_low: [-5, -5]
  clip_high: [5, 5]
  lipschitz_delta: [[0, 1], [0, 0]]
  policy_kwargs: {initial_gain: [[-0.2, -0.8]], bias: false}
