# The image task of issue 24: LSDPG ("CnnPolicy", zero random actions) against TD3 (1000 uniform random
# warm-up steps, then Gaussian noise 0.1) on PixelPoint-v0, which is seen only as a 36×36 grayscale frame.
# Settings: zoo/hyperparams/{td3,lsdpg}.yml. Budget: what fits this project's 2-core CPU machine.
#   lipsafe-zoo benchmark --suite pixel-point -o benchmarks/results/pixel_point
name: pixel-point
seeds: 3
eval_episodes: 20
eval_freq: 1000
algos: [td3, lsdpg]
envs:
  PixelPoint-v0: 8000
