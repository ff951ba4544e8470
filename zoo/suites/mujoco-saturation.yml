# Issue 54's diagnosis: LSDPG's actor at the zoo's MuJoCo entry (the product budget at L = 50) saturates its
# tanh where nothing explores for it -- on Hopper-v5 seed 1 of the suite mujoco-peer every action component
# sat at +-1 from step ~6 000 on, its measured slope 0, and all 50 000 steps repeated one 22-step episode
# (benchmarks/mujoco_diagnosis.py: benchmarks/results/mujoco_peer/notes.md). SAC's pre-tanh penalty
# (saturation_coef, which the MountainCar entry uses) keeps the actor where its gradient lives: the same
# seeds and budget as mujoco-peer, Hopper first. Since then the zoo's MuJoCo entry (its runs fill mujoco-peer's
# LSDPG cells: benchmarks/adopt_runs.py).
#   lipsafe-zoo benchmark --suite mujoco-saturation -o benchmarks/results/mujoco_saturation   (resumable)
name: mujoco-saturation
seeds: 3
eval_episodes: 10
algos: [lsdpg_saturation]
variants:
  lsdpg_saturation:
    algo: lsdpg
    hyperparams: {saturation_coef: 0.001}
envs:
  Hopper-v5: 50000
  HalfCheetah-v5: 50000
  Walker2d-v5: 50000
