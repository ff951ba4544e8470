# lipsafe's PGPE (symmetric sampling, centred ranks, ClipUp): each episode runs one deterministic
# policy drawn around the centre. Dict-observation tasks (FetchReach) need a Box: not listed.
.base: &base
  policy: LinearPolicy
  pop_size: 10
  center_learning_rate: 0.05
  stdev_init: 0.1

Pendulum-v1: {<<: *base, n_timesteps: 200000, policy: MlpPolicy}
MountainCarContinuous-v0: {<<: *base, n_timesteps: 200000, stdev_init: 0.5}
InvertedPendulum-v5: {<<: *base, n_timesteps: 200000}
HalfCheetah-v5: &mujoco {<<: *base, n_timesteps: 1000000, policy: MlpPolicy}
Hopper-v5: *mujoco
HazardPointMass-v0: {<<: *base, n_timesteps: 100000}
ConstrainedPendulum-v0: {<<: *base, n_timesteps: 100000}
MiniGolf-v0: {<<: *base, n_timesteps: 20000, policy: RBFPolicy}
DoubleIntegrator-v0: {<<: *base, n_timesteps: 50000, center_learning_rate: 0.01, stdev_init: 0.05}
