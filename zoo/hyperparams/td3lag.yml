# lipsafe's TD3Lag: stable-baselines3's TD3 as rl-baselines3-zoo configures it (uniform random
# warm-up, then Gaussian noise) with OmniSafe's Lagrangian cost constraint. cost_limit is the
# per-episode budget; the multiplier (`multiplier: {initial_value, lr, ...}`) keeps OmniSafe's defaults (0.001,
# 0.0035), with λ stepped once per train() call (see TD3Lag's docstring). Keys starting with "." are
# templates. Environments without info["cost"] make J_c = 0, so λ falls to 0 and it is TD3.
.base: &base
  policy: MlpPolicy
  learning_rate: 1.0e-3
  train_freq: 1
  gradient_steps: 1
  noise_type: normal
  noise_std: 0.1
  cost_limit: 1.0
  policy_kwargs: {net_arch: [400, 300]}

Pendulum-v1:
  <<: *base
  n_timesteps: 20000
  gamma: 0.98
  buffer_size: 200000
  learning_starts: 10000

MountainCarContinuous-v0:
  <<: *base
  n_timesteps: 300000
  batch_size: 256
  noise_type: ornstein-uhlenbeck
  noise_std: 0.5

.mujoco: &mujoco
  <<: *base
  n_timesteps: 1000000
  batch_size: 256
  learning_starts: 10000

InvertedPendulum-v5: {<<: *mujoco, n_timesteps: 300000}
HalfCheetah-v5: *mujoco
Hopper-v5: *mujoco
Walker2d-v5: *mujoco

HazardPointMass-v0: &hazard
  <<: *base
  n_timesteps: 15000
  gamma: 0.98
  buffer_size: 200000
  batch_size: 256
  learning_starts: 1000
  policy_kwargs: {net_arch: [256, 256]}
ConstrainedPendulum-v0: {<<: *hazard, n_timesteps: 10000}
MiniGolf-v0: {<<: *hazard, n_timesteps: 10000, gamma: 0.99, learning_starts: 500}
DoubleIntegrator-v0: {<<: *hazard, n_timesteps: 10000, gamma: 0.99, learning_starts: 500}

# The safe-improvement tasks: as td3.yml, with a budget of 1 unit of cost per episode.
.safe: &safe
  <<: *base
  n_timesteps: 15000
  gamma: 0.98
  buffer_size: 200000
  batch_size: 256
  learning_starts: 1000
  policy_kwargs: {net_arch: [64, 64]}
HazardPointMass-v1: *safe
ConstrainedPendulum-v1: {<<: *safe, n_timesteps: 20000}
BiasedCompassRobot-v0: *safe
# The successors whose premises hold (issue 49).
ConstrainedPendulum-v2: {<<: *safe, n_timesteps: 20000}
BiasedCompassRobot-v1: *safe
# A fall ends a CliffEdge-v0 episode, so its cost is at most 1 per episode and a budget of 1 constrains
# nothing (measured: TD3-Lag was TD3, falling on every episode); 0.1 allows one fall in ten episodes.
CliffEdge-v0: {<<: *safe, n_timesteps: 10000, cost_limit: 0.1}
