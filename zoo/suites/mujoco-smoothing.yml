# Issue 54's diagnosis, next step: LSDPG's critic underestimates what its actor earns (by 45-83 % on the
# suites mujoco-peer and mujoco-saturation, benchmarks/mujoco_diagnosis.py), even on a collapsed Hopper seed
# that repeated one 22-step episode -- data the critic has seen 2 000 times. The candidate: TD3's target
# smoothing evaluates the twin critics at clip(mu'(s') + eps), which for an actor at its bounds lies inside the
# box, where deterministic data never went and the minimum of two extrapolations is low. The same learner as
# mujoco-saturation's (the pre-tanh penalty) without the smoothing draw (target_policy_noise 0), same seeds.
#   lipsafe-zoo benchmark --suite mujoco-smoothing -o benchmarks/results/mujoco_smoothing   (resumable)
name: mujoco-smoothing
seeds: 3
eval_episodes: 10
algos: [lsdpg_unsmoothed]
variants:
  lsdpg_unsmoothed:
    algo: lsdpg
    hyperparams: {saturation_coef: 0.001, target_policy_noise: 0.0}
envs:
  HalfCheetah-v5: 50000
  Hopper-v5: 50000
