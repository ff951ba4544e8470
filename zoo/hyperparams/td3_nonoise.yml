# The ablation: stable-baselines3's TD3 with rl-baselines3-zoo's settings but no exploration at all —
# no action noise and no random warm-up (learning_starts: 0), so it executes only its deterministic
# actor, as LSDPG does. Same networks and entries as td3.yml otherwise.
.base: &base
  policy: MlpPolicy
  learning_rate: 1.0e-3
  train_freq: 1
  gradient_steps: 1
  learning_starts: 0
  policy_kwargs: {net_arch: [400, 300]}

Pendulum-v1:
  <<: *base
  n_timesteps: 20000
  gamma: 0.98
  buffer_size: 200000

MountainCarContinuous-v0:
  <<: *base
  n_timesteps: 300000
  batch_size: 256

.mujoco: &mujoco
  <<: *base
  n_timesteps: 1000000
  batch_size: 256

InvertedPendulum-v5: {<<: *mujoco, n_timesteps: 300000}
HalfCheetah-v5: *mujoco
Hopper-v5: *mujoco
Walker2d-v5: *mujoco

# Hindsight relabelling samples only from finished episodes (SB3 raises before the first ends), so the goal
# entries warm up for 100 steps, which SB3 executes as uniform random actions: the one departure from "no
# random action" here (LSDPG's goal entries warm up as long with its deterministic actor).
FetchReach-v4: &fetch
  <<: *base
  policy: MultiInputPolicy
  n_timesteps: 20000
  learning_starts: 100
  buffer_size: 1000000
  batch_size: 256
  gamma: 0.95
  replay_buffer_class: HerReplayBuffer
  replay_buffer_kwargs: {goal_selection_strategy: future, n_sampled_goal: 4}
  policy_kwargs: {net_arch: [256, 256, 256]}
FetchReachDense-v4: *fetch
GoalPoint-v0: {<<: *fetch, n_timesteps: 5000, policy_kwargs: {net_arch: [64, 64]}}

HazardPointMass-v0: &hazard
  <<: *base
  n_timesteps: 15000
  gamma: 0.98
  buffer_size: 200000
  batch_size: 256
  policy_kwargs: {net_arch: [256, 256]}
ConstrainedPendulum-v0: {<<: *hazard, n_timesteps: 10000}
MiniGolf-v0: {<<: *hazard, n_timesteps: 10000, gamma: 0.99}
DoubleIntegrator-v0: {<<: *hazard, n_timesteps: 10000, gamma: 0.99}

.safe: &safe
  <<: *base
  n_timesteps: 15000
  gamma: 0.98
  buffer_size: 200000
  batch_size: 256
  policy_kwargs: {net_arch: [64, 64]}
HazardPointMass-v1: *safe
ConstrainedPendulum-v1: {<<: *safe, n_timesteps: 20000}
BiasedCompassRobot-v0: *safe
