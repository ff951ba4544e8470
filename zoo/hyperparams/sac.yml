# stable-baselines3's SAC as rl-baselines3-zoo configures it (a stochastic policy: every executed
# action is sampled; uniform random actions until learning_starts).
Pendulum-v1:
  n_timesteps: 20000
  policy: MlpPolicy
  learning_rate: 1.0e-3

MountainCarContinuous-v0:
  n_timesteps: 50000
  policy: MlpPolicy
  learning_rate: 3.0e-4
  buffer_size: 50000
  batch_size: 512
  ent_coef: 0.1
  train_freq: 32
  gradient_steps: 32
  gamma: 0.9999
  tau: 0.01
  learning_starts: 0
  use_sde: true
  policy_kwargs: {log_std_init: -3.67, net_arch: [64, 64]}

.mujoco: &mujoco
  n_timesteps: 1000000
  policy: MlpPolicy
  learning_starts: 10000

InvertedPendulum-v5: {<<: *mujoco, n_timesteps: 300000}
HalfCheetah-v5: *mujoco
Hopper-v5: *mujoco
Walker2d-v5: *mujoco

FetchReach-v4: &fetch
  n_timesteps: 20000
  policy: MultiInputPolicy
  buffer_size: 1000000
  ent_coef: auto
  batch_size: 256
  gamma: 0.95
  learning_rate: 1.0e-3
  learning_starts: 1000
  replay_buffer_class: HerReplayBuffer
  replay_buffer_kwargs: {goal_selection_strategy: future, n_sampled_goal: 4}
  policy_kwargs: {net_arch: [64, 64]}
FetchReachDense-v4: *fetch
FetchPush-v4: {<<: *fetch, n_timesteps: 1000000}
GoalPoint-v0: {<<: *fetch, n_timesteps: 5000, policy_kwargs: {net_arch: [64, 64]}}
PointMaze_UMaze-v3: {<<: *fetch, n_timesteps: 100000, gamma: 0.99, policy_kwargs: {net_arch: [64, 64]}}

HazardPointMass-v0: &hazard
  n_timesteps: 15000
  policy: MlpPolicy
  learning_rate: 1.0e-3
  gamma: 0.98
  buffer_size: 200000
  learning_starts: 1000
  policy_kwargs: {net_arch: [256, 256]}
ConstrainedPendulum-v0: {<<: *hazard, n_timesteps: 10000}
MiniGolf-v0: {<<: *hazard, n_timesteps: 10000, gamma: 0.99, learning_starts: 500}
DoubleIntegrator-v0: {<<: *hazard, n_timesteps: 10000, gamma: 0.99, learning_starts: 500}
