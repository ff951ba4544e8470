"""DPO on DoubleIntegrator from K = [0.2, 0.8]: return before/after, gain distance to LQR."""
import sys, json, time, torch as th, numpy as np, gymnasium as gym; th.set_num_threads(1)
import lipsafe
from lipsafe.dpo import DPO
from stable_baselines3.common.evaluation import evaluate_policy
kw = json.loads(sys.argv[1]); steps = int(sys.argv[2])
env = gym.make("DoubleIntegrator-v0"); lqr = -env.unwrapped.optimal_gain(0.99).reshape(-1)
if kw.pop("known_reward", False):
    kw["reward_function"] = env.unwrapped.reward
m = DPO("LinearPolicy", "DoubleIntegrator-v0", seed=0, policy_kwargs={"initial_gain": [[-0.2, -0.8]], "bias": False},
        clip_low=[-3, -3], clip_high=[3, 3], **kw)
e = gym.make("DoubleIntegrator-v0"); e.reset(seed=5)
before, _ = evaluate_policy(m, e, n_eval_episodes=30)
g0 = np.linalg.norm(m.policy.get_flat() - lqr)
t = time.time()
for chunk in range(4):
    m.learn(steps // 4, reset_num_timesteps=False)
    print("  ", m.num_timesteps, np.round(m.policy.get_flat(), 3), "gap", round(np.linalg.norm(m.policy.get_flat() - lqr), 3), flush=True)
e.reset(seed=5); after, _ = evaluate_policy(m, e, n_eval_episodes=30)
print(sys.argv[1], round(before,2), "->", round(after,2), "gap", round(g0,3), "->", round(np.linalg.norm(m.policy.get_flat() - lqr),3), "lqr", np.round(lqr,3), round(time.time()-t,1), "s")
