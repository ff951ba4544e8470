# lipsafe's REINFORCE (GPOMDP with the Peters-Schaal baseline) on a Gaussian policy: every executed
# action is sampled. Linear mean policies for the low-dimensional tasks (DoubleIntegrator is
# benchmarks/baselines.py's setting), an RBF one for MiniGolf, an MLP for MuJoCo.
# Dict-observation tasks (FetchReach) need a Box: not listed.
.base: &base
  policy: LinearPolicy
  learning_rate: 0.01
  n_episodes: 10
  gamma: 0.99
  policy_kwargs: {log_std_init: -1.0}

Pendulum-v1: {<<: *base, n_timesteps: 200000, policy: MlpPolicy}
MountainCarContinuous-v0: {<<: *base, n_timesteps: 200000, policy_kwargs: {log_std_init: 0.0}}
InvertedPendulum-v5: {<<: *base, n_timesteps: 200000}
HalfCheetah-v5: &mujoco {<<: *base, n_timesteps: 1000000, policy: MlpPolicy}
Hopper-v5: *mujoco
HazardPointMass-v0: {<<: *base, n_timesteps: 100000}
ConstrainedPendulum-v0: {<<: *base, n_timesteps: 100000}
MiniGolf-v0:
  <<: *base
  n_timesteps: 20000
  policy: RBFPolicy
  policy_kwargs: {log_std_init: -1.0, mean_policy_kwargs: {n_centres: 5}}
DoubleIntegrator-v0: {<<: *base, n_timesteps: 50000}
