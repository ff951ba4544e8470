# stable-baselines3's TD3 as rl-baselines3-zoo configures it: uniform random actions until
# learning_starts, then Gaussian (or Ornstein-Uhlenbeck) action noise. Values follow rl-zoo's
# hyperparams/td3.yml where it has the environment. Keys starting with "." are templates.
.base: &base
  policy: MlpPolicy
  learning_rate: 1.0e-3
  train_freq: 1
  gradient_steps: 1
  noise_type: normal
  noise_std: 0.1
  policy_kwargs: {net_arch: [400, 300]}

Pendulum-v1: &pendulum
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

# Goal-conditioned: Dict observations and hindsight relabelling (rl-zoo's her.yml).
FetchReach-v4: &fetch
  <<: *base
  policy: MultiInputPolicy
  n_timesteps: 20000
  buffer_size: 1000000
  batch_size: 256
  gamma: 0.95
  learning_starts: 1000
  noise_std: 0.2
  replay_buffer_class: HerReplayBuffer
  replay_buffer_kwargs: {goal_selection_strategy: future, n_sampled_goal: 4}
  policy_kwargs: {net_arch: [256, 256, 256]}
FetchReachDense-v4: *fetch
FetchPush-v4: {<<: *fetch, n_timesteps: 1000000}
GoalPoint-v0: {<<: *fetch, n_timesteps: 5000, policy_kwargs: {net_arch: [64, 64]}}
PointMaze_UMaze-v3: {<<: *fetch, n_timesteps: 100000, gamma: 0.99, policy_kwargs: {net_arch: [64, 64]}}

# lipsafe's environments (info["cost"] is counted by the safety callback, never seen by TD3).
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

# The safe-improvement tasks (lipsafe.envs.SAFE_CONTROLLERS holds their safe controllers): 64-64
# networks so that the committed suite (benchmarks/results/safe_improvement) fits a 2-core machine.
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
CliffEdge-v0: {<<: *safe, n_timesteps: 10000}
# The successors whose premises hold (issue 49).
ConstrainedPendulum-v2: {<<: *safe, n_timesteps: 20000}
BiasedCompassRobot-v1: *safe

# The image task (issue 24): SB3's NatureCNN over a 36×36 grayscale frame, 64-wide features and heads
# and 64-frame batches so that three seeds fit the 2-core machine (benchmarks/results/pixel_point).
PixelPoint-v0:
  <<: *base
  policy: CnnPolicy
  n_timesteps: 8000
  gamma: 0.95
  buffer_size: 100000
  batch_size: 64
  learning_starts: 1000
  policy_kwargs: {net_arch: [64, 64], features_extractor_kwargs: {features_dim: 64}}
