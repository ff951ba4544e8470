"""What LSDPG's Lipschitz actor looks like at initialisation and while it trains.

``init`` builds actors for several ``lipschitz_actor`` values (``none``: stable-baselines3's unconstrained
MLP) and reports, over uniformly drawn Pendulum states, each layer's spectral norm, the fraction of
hidden ReLU units that are off for every state ("dead"), and how much of the pre-tanh output is beyond
±2 (saturated). ``train`` trains LSDPG on ``--env`` (default Pendulum-v1) with the zoo's configuration
(``zoo/hyperparams/lsdpg.yml``, ``--hyperparams`` overriding its keys) and prints, every ``--every`` steps,
the same statistics on the latest stored states plus the actor's certified and empirical Lipschitz
constants, the norm of the actor loss's gradient on a 256-row batch, and a 3-episode deterministic return.

    python benchmarks/actor_diagnostics.py init --lipschitz 5 20 none --seeds 5
    python benchmarks/actor_diagnostics.py train --seed 0 --hyperparams '{"policy_kwargs": {"lipschitz_actor": null}}'
    python benchmarks/actor_diagnostics.py train --env HalfCheetah-v5 --steps 30000 --every 5000
"""

from __future__ import annotations

import argparse
import json

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.evaluation import evaluate_policy
from torch import nn

from lipsafe import LSDPG
from lipsafe.nn import LipschitzMLP, certified_lipschitz
from zoo.experiment import build_model, load_checked_config, make_env
from zoo.registry import get_algo


def zoo_lsdpg(seed: int, hyperparams: dict | None = None, env_id: str = "Pendulum-v1") -> LSDPG:
    """LSDPG on ``env_id`` as the zoo configures it (``hyperparams`` override the entry's keys)."""
    spec = get_algo("lsdpg")
    config = load_checked_config(spec, env_id, overrides=hyperparams)
    return build_model(spec, config, make_env(config, config.n_envs, seed), seed, tensorboard_log=None, verbose=0)


def pendulum_states(n: int, seed: int = 0) -> th.Tensor:
    """``n`` observations ``(cos θ, sin θ, θ̇)`` with θ uniform on the circle and θ̇ uniform on [−8, 8]."""
    rng = np.random.default_rng(seed)
    angle = rng.uniform(-np.pi, np.pi, n)
    return th.tensor(np.stack([np.cos(angle), np.sin(angle), rng.uniform(-8, 8, n)], 1), dtype=th.float32)


@th.no_grad()
def actor_statistics(mu: nn.Sequential, obs: th.Tensor) -> dict:
    """Layer norms, dead hidden units per layer, pre-tanh saturation and the empirical constant on ``obs``."""
    was_training = mu.training
    mu.eval()
    layers = list(mu)
    linear = [i for i, layer in enumerate(layers) if hasattr(layer, "weight")]
    if isinstance(mu, LipschitzMLP):  # exact spectral norm of the weight applied (the product budget's factor in)
        norms = [float(th.linalg.matrix_norm(w.double(), ord=2)) for w in mu.applied_weights()]
    else:
        norms = [certified_lipschitz(layers[i]) for i in linear]
    outputs = []  # every layer's output, in one pass
    h = obs
    product = isinstance(mu, LipschitzMLP) and mu.budget == "product"
    factor = mu.product_factor() if product else None
    for layer in layers:
        h = layer.scaled_forward(h, factor) if product and hasattr(layer, "scaled_forward") else layer(h)
        outputs.append(h)
    dead = [float((outputs[i + 1] <= 0).all(0).float().mean()) for i in linear[:-1]]  # after each activation
    pre_tanh = outputs[-2]
    step = th.randn_like(obs)
    step = 0.01 * step / step.norm(dim=1, keepdim=True)
    empirical = float(((mu(obs + step) - outputs[-1]).norm(dim=1) / 0.01).max())
    mu.train(was_training)
    return {
        "layer_norms": [round(x, 2) for x in norms],
        "dead_units": [round(x, 3) for x in dead],
        "saturated": round(float((pre_tanh.abs() > 2).float().mean()), 3),
        "certified": round(certified_lipschitz(mu), 2),
        "empirical": round(empirical, 2),
    }


def init(lipschitz: list[float | None], seeds: int) -> None:
    obs = pendulum_states(2000)
    net_arch = load_checked_config(get_algo("lsdpg"), "Pendulum-v1").model_kwargs["policy_kwargs"]["net_arch"]
    for value in lipschitz:
        rows = []
        for seed in range(seeds):
            policy_kwargs = {"net_arch": net_arch, "lipschitz_actor": value}
            model = zoo_lsdpg(seed, {"policy_kwargs": policy_kwargs})
            rows.append(actor_statistics(model.actor.mu, obs))
        print(
            json.dumps(
                {
                    "lipschitz_actor": value,
                    "seeds": seeds,
                    "layer_norms": np.round(np.mean([r["layer_norms"] for r in rows], 0), 2).tolist(),
                    "dead_units": np.round(np.mean([r["dead_units"] for r in rows], 0), 3).tolist(),
                    "saturated": round(float(np.mean([r["saturated"] for r in rows])), 3),
                    "saturated_per_seed": [r["saturated"] for r in rows],
                }
            )
        )


def actor_gradient_norm(model: LSDPG, batch_size: int = 256) -> float:
    """‖∇_θ (−Q₁(s, μ_θ(s)))‖ on a batch of stored states: TD3's actor loss, without a step."""
    data = model.replay_buffer.sample(batch_size, env=model._vec_normalize_env)
    actor = model.actor
    actor.zero_grad()
    loss = -model.critic.q1_forward(data.observations, actor(data.observations)).mean()
    loss.backward()
    norm = float(th.linalg.vector_norm(th.stack([p.grad.norm() for p in actor.parameters() if p.grad is not None])))
    actor.zero_grad()
    model.critic.zero_grad()
    return norm


class _Trace(BaseCallback):
    def __init__(self, every: int, env_id: str):
        super().__init__()
        self.every = every
        self.env_id = env_id

    def _on_step(self) -> bool:
        if self.num_timesteps % self.every:
            return True
        buffer = self.model.replay_buffer
        n = buffer.size()
        obs = th.as_tensor(buffer.observations[max(0, n - 2000) : n].reshape(-1, buffer.obs_shape[0]), dtype=th.float32)
        eval_env = gym.make(self.env_id)
        eval_env.reset(seed=999)
        ret, _ = evaluate_policy(self.model, eval_env, n_eval_episodes=3, warn=False)
        statistics = actor_statistics(self.model.actor.mu, obs)
        gradient = round(actor_gradient_norm(self.model), 4)
        print(json.dumps({"steps": self.num_timesteps, "return": round(ret, 1), **statistics, "actor_grad": gradient}))
        return True


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    one = sub.add_parser("init", help="statistics of freshly built actors")
    one.add_argument("--lipschitz", nargs="+", default=["5", "none"], help="lipschitz_actor values; none: SB3's MLP")
    one.add_argument("--seeds", type=int, default=5)
    two = sub.add_parser("train", help="statistics while LSDPG trains")
    two.add_argument("--env", default="Pendulum-v1")
    two.add_argument("--seed", type=int, default=0)
    two.add_argument("--steps", type=int, default=20_000)
    two.add_argument("--every", type=int, default=2_000)
    two.add_argument("--hyperparams", type=json.loads, default=None, help="JSON overrides of the zoo entry's keys")
    args = parser.parse_args()
    th.set_num_threads(1)
    if args.command == "init":
        init([None if v.lower() == "none" else float(v) for v in args.lipschitz], args.seeds)
    else:
        model = zoo_lsdpg(args.seed, args.hyperparams, args.env)
        model.learn(args.steps, callback=_Trace(args.every, args.env))


if __name__ == "__main__":
    main()
