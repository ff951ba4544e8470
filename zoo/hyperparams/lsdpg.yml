# lipsafe's LSDPG: TD3 that executes only its deterministic actor (no action noise, no random
# warm-up), with a Lipschitz actor and neighbour evaluation. The Pendulum, hazard and HalfCheetah
# entries are the settings measured in benchmarks/results/archive/learning.md (256-256 networks).
# lipschitz_reward / lipschitz_delta: the environment's L_R and L_Δs where they are known
# (lipsafe.envs documents them); "auto" estimates them online (logged under lipschitz/).
.base: &base
  policy: MlpPolicy
  learning_rate: 1.0e-3
  batch_size: 256
  buffer_size: 200000
  learning_starts: 0
  policy_kwargs: {net_arch: [256, 256], lipschitz_actor: 20.0}

Pendulum-v1:
  <<: *base
  n_timesteps: 20000
  gamma: 0.98

# Optimistic exploration (docs/design.md §5d) over VecNormalize'd observations (the novelty is a distance
# between states: in raw units the velocity, span 0.14 against the position's 1.8, is invisible to it) with
# the pre-tanh penalty (a saturated actor passes no gradient): final return >= 90 on 12 of 15 seeds at 50 000
# steps (suite exploration: IQM 92.40 [80.03, 93.44]; rl-zoo's TD3 with OU noise, 57.16 there). The entry
# before it (optimistic intervals, 300 000 steps) stood still: -0.06 at 50 000 steps (variant lsdpg_intervals).
MountainCarContinuous-v0:
  <<: *base
  n_timesteps: 50000
  exploration: {optimism: 2.0}
  saturation_coef: 0.001
  normalize: {norm_obs: true, norm_reward: false}
  policy_kwargs: {net_arch: [64, 64], lipschitz_actor: 20.0}

# The actor spends its bound as a product (policy_kwargs lipschitz_budget: product): free layers under one
# product of norms, where a fixed L^(1/3) per layer cost half of HalfCheetah's return
# (benchmarks/results/halfcheetah_diagnosis/actor_trace.md). One bound for every MuJoCo task (issue 54):
# L = 50, the higher aggregate of the suite mujoco-lipschitz (5 seeds a task at 30 000 steps: aggregate IQM
# 0.83 against L = 20's 0.59); at 20 the bound binds on Hopper and Walker2d (output layer squeezed, measured
# slope 3-6 against the unconstrained actor's 8-21: benchmarks/results/mujoco/walker2d_actor_trace.md),
# while HalfCheetah came out lower at 50 on 4 of 5 of those seeds -- the suite mujoco-peer measures it at
# 10 seeds and 50 000 steps. The per-task entries before it: zoo/suites/conf/lsdpg-per-task.yml.
# SAC's pre-tanh penalty (saturation_coef, as the MountainCar entry): without it one Hopper seed of the suite
# mujoco-peer saturated every action component at +-1 by step ~6 000 and repeated one 22-step episode for
# 50 000 steps (a saturated actor passes no gradient and nothing explores for it). With it, the suite
# mujoco-saturation (50 000 steps, seeds 0-2): HalfCheetah 1036 / 2681 / 2593 against 862 / 975 / 2080,
# Hopper 634 / 324 / 1708 against 797 / 38 / 162, Walker2d 468 / 409 / 472 (one seed without: 855).
.mujoco: &mujoco
  <<: *base
  n_timesteps: 1000000
  buffer_size: 1000000
  saturation_coef: 0.001
  policy_kwargs: {net_arch: [256, 256], lipschitz_actor: 50.0, lipschitz_budget: product}

InvertedPendulum-v5: {<<: *mujoco, n_timesteps: 300000}
HalfCheetah-v5: *mujoco
Hopper-v5: *mujoco
Walker2d-v5: *mujoco

# Goal-conditioned (gymnasium-robotics, the `robotics` extra): hindsight relabelling with neighbours
# relabelled for the sample's goal (lipsafe.her). TD3+HER's settings (rl-zoo's her.yml) except the
# warm-up: LSDPG's warm-up executes the untrained deterministic actor, which only repeats itself, so it
# lasts the two episodes HER needs before it can sample (a 1000-step warm-up left LSDPG at a success
# rate of 0.0-0.3 on GoalPoint-v0: benchmarks/results/goal_conditioned/notes.md).
.goal: &goal
  <<: *base
  policy: MultiInputPolicy
  buffer_size: 1000000
  learning_starts: 100
  replay_buffer_class: NeighbourHerReplayBuffer
  replay_buffer_kwargs: {goal_selection_strategy: future, n_sampled_goal: 4}
  policy_kwargs: {net_arch: [256, 256, 256], lipschitz_actor: 20.0}

# Observations normalised (VecNormalize, observations only), as rl-zoo's FetchReach entries normalise: at
# 10 000 steps 5 of 5 seeds reach success 1.0 or 0.95, against 2 of 3 in raw units (suite goal-exploration).
FetchReach-v4: &fetch
  <<: *goal
  n_timesteps: 20000
  gamma: 0.95
  normalize: {norm_obs: true, norm_reward: false}
FetchReachDense-v4: *fetch
# lipsafe's goal-conditioned point (no MuJoCo): the smallest task of this kind. Optimistic exploration
# (docs/design.md §5d): success 1.0 on 5 of 5 seeds at 3 000 steps, against 2 of 5 reaching 0.9 without it
# (suite goal-exploration); the deterministic actor's first episodes otherwise cover only where it drifts.
GoalPoint-v0: {<<: *goal, n_timesteps: 5000, gamma: 0.95, learning_starts: 60, exploration: optimistic,
               policy_kwargs: {net_arch: [64, 64], lipschitz_actor: 20.0}}
FetchPush-v4: {<<: *goal, n_timesteps: 1000000, gamma: 0.95}
PointMaze_UMaze-v3: {<<: *goal, n_timesteps: 100000, gamma: 0.99, learning_starts: 600, policy_kwargs: {net_arch: [64, 64], lipschitz_actor: 20.0}}

# From a safe controller: executed until learning_starts, then fitted into the actor.
HazardPointMass-v0:
  <<: *base
  n_timesteps: 15000
  gamma: 0.98
  learning_starts: 1000
  initial_policy: lipsafe.envs:detour_controller
  # L_R = 1 + L_P (HazardPointMassEnv.lipschitz_constants); L_Δs = dt away from walls and velocity limits
  lipschitz: {reward: 2.0512, delta: 0.1}

ConstrainedPendulum-v0:
  <<: *base
  n_timesteps: 10000
  gamma: 0.98
  learning_starts: 1000
  initial_policy: lipsafe.envs:upright_controller

MiniGolf-v0:
  <<: *base
  n_timesteps: 10000

DoubleIntegrator-v0:
  <<: *base
  n_timesteps: 10000
  lipschitz: {delta: 1.0}    # ‖A − I‖₂ (DoubleIntegratorEnv.lipschitz_constants["delta"])

# The safe-improvement tasks, from their safe controllers (64-64 networks, as TD3 and TD3-Lag there).
.safe: &safe
  <<: *base
  n_timesteps: 15000
  gamma: 0.98
  learning_starts: 1000
  policy_kwargs: {net_arch: [64, 64], lipschitz_actor: 20.0}
HazardPointMass-v1:
  <<: *safe
  initial_policy: lipsafe.envs:cautious_detour_controller
  lipschitz: {reward: 2.0512, delta: 0.1}  # as v0: the time penalty is a constant
ConstrainedPendulum-v1:
  <<: *safe
  n_timesteps: 20000
  initial_policy: lipsafe.envs:cautious_tracking_controller
BiasedCompassRobot-v0:
  <<: *safe
  initial_policy: lipsafe.envs:compass_controller

# The image task (issue 24): TD3's entry without its random warm-up; the actor's bound runs through
# NatureCNN (certified from its weights, lipsafe.nn.conv2d_lipschitz) and neighbours are exact on the
# whole frames (the index keys on 7×7 down-sampled ones).
PixelPoint-v0:
  <<: *base
  policy: CnnPolicy
  n_timesteps: 8000
  gamma: 0.95
  buffer_size: 100000
  batch_size: 64
  learning_starts: 100
  policy_kwargs: {net_arch: [64, 64], features_extractor_kwargs: {features_dim: 64}, lipschitz_actor: 20.0}
