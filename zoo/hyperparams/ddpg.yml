# stable-baselines3's DDPG as rl-baselines3-zoo configures it (uniform warm-up, Gaussian noise).
.base: &base
  policy: MlpPolicy
  learning_rate: 1.0e-3
  train_freq: 1
  gradient_steps: 1
  noise_type: normal
  noise_std: 0.1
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
