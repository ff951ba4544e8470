"""The registered algorithms' names, without importing them: what ``--help`` lists, in 0.2 s instead of the
4 s that importing torch and stable-baselines3 takes (a test keeps it equal to :data:`zoo.registry.ALGOS`)."""

ALGO_NAMES = ("lsdpg", "safe_lsdpg", "reinforce", "dpo", "pgpe", "ddpg", "td3", "td3_nonoise", "td3lag", "sac")
