# The image task of issue 24 on PixelPoint-v0, which is seen only as a 36×36 grayscale frame: TD3 (1000
# uniform random warm-up steps, then Gaussian noise 0.1) against LSDPG ("CnnPolicy", zero random
# actions) from its untrained actor and from the frame-reading safe controller (executed for 1000 steps,
# then fitted into the actor), and that controller itself. Settings: zoo/hyperparams/{td3,lsdpg}.yml.
# Budget: what fits this project's 2-core CPU machine.
#   lipsafe-zoo benchmark --suite pixel-point -o benchmarks/results/pixel_point
name: pixel-point
seeds: 3
eval_episodes: 20
eval_freq: 1000
algos: [controller, td3, lsdpg, lsdpg_init]
variants:
  lsdpg_init:
    algo: lsdpg
    hyperparams: {initial_policy: "lipsafe.envs:pixel_point_controller", learning_starts: 1000}
envs:
  PixelPoint-v0: 8000
