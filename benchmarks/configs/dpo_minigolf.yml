# benchmarks/dpo_minigolf.py: DPO against REINFORCE on MiniGolf-v0, both with an RBF policy fitted to
# the short-putting start (the ball travels 0.3 x + 1).
rbf: {n_centres: 8}
dpo: {n_episodes: 20, bins: 10, lipschitz_delta: 0.3, learning_rate: 0.01}
reinforce: {n_episodes: 20, learning_rate: 0.01, log_std: -1.0}
