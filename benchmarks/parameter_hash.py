"""A fingerprint of LSDPG's arithmetic: SHA-1 of the actor's and critics' parameters after a short
seeded run. Two commits with the same fingerprint compute the same thing; run it with PYTHONPATH
pointing at a checkout of any commit.

    PYTHONPATH=<checkout> python benchmarks/parameter_hash.py 600                 # reward-only, HalfCheetah-v5
    PYTHONPATH=<checkout> python benchmarks/parameter_hash.py 1500 --cost-aware    # shield, multiplier, cost critics
    PYTHONPATH=<checkout> python benchmarks/parameter_hash.py 1500 --cost-aware \
        --lsdpg-kwargs '{"certificate": "env", "cost_limit": 0.0}'                   # the margin certificate
    PYTHONPATH=<checkout> python benchmarks/parameter_hash.py 1500 --cost-aware --ablation critic_threshold
        # benchmarks/ablations.py (before issue 48: --lsdpg-kwargs '{"shield": {"bound": "critic"}}';
        # no_shield: '{"shield": false}', no_multiplier: '{"lagrangian": false}')
    PYTHONPATH=<checkout> python benchmarks/parameter_hash.py 1500 --td3lag        # TD3-Lag
    PYTHONPATH=<checkout> python benchmarks/parameter_hash.py 600 --env Pendulum-v1 \
        --lsdpg-kwargs '{"exploration": "optimistic"}'                                # more LSDPG arguments

The reward-only run uses the settings of benchmarks/seed_by_commit.sh. The cost-aware run trains on
HazardPointMass-v1 from its safe controller with a budget of one unit of cost per episode (so that
the shield's allowance uses the episode's cost so far) and fingerprints the cost critics as well.
"""

from __future__ import annotations

import argparse
import hashlib
import json

import gymnasium as gym
import torch as th
from stable_baselines3.common.monitor import Monitor

import lipsafe
from lipsafe import LSDPG
from lipsafe.envs import cautious_detour_controller


def fingerprint(module: th.nn.Module) -> str:
    values = th.cat([p.detach().flatten() for p in module.parameters()]).numpy()
    return hashlib.sha1(values.tobytes()).hexdigest()[:10]


def cost_aware_model(ablation: str | None = None, **kwargs) -> LSDPG:
    # SafeLSDPG since the restructuring (issue 31); LSDPG(cost_limit=...) before it. Its settings objects since
    # issue 48 (before them, flat keywords, and the cost critics' virtual rows, removed, off: cost_virtual_weight 0).
    cls = getattr(lipsafe, "SafeLSDPG", LSDPG)
    if ablation is not None:  # benchmarks/ablations.py, beside this script
        from ablations import SafeLSDPGAblation

        cls, kwargs = SafeLSDPGAblation, {**kwargs, "ablation": ablation}
    settings = dict(
        learning_rate=1e-3, batch_size=64, gamma=0.98, seed=0, learning_starts=300, cost_limit=1.0,
        policy_kwargs={"net_arch": [64, 64]},
    )  # fmt: skip
    if hasattr(lipsafe, "ShieldSettings"):
        shield = kwargs.pop("shield", {})
        settings.update(initial_policy={"policy": cautious_detour_controller, "fit_steps": 200},
                        shield={"tolerance": 0.05, **shield} if isinstance(shield, dict) else shield)  # fmt: skip
    else:
        settings.update(initial_policy=cautious_detour_controller, initial_policy_fit_steps=200,
                        shield_tolerance=0.05, cost_virtual_weight=0.0)  # fmt: skip
    return cls("MlpPolicy", Monitor(gym.make("HazardPointMass-v1")), **{**settings, **kwargs})


def td3lag_model() -> th.nn.Module:
    from lipsafe import TD3Lag

    return TD3Lag("MlpPolicy", Monitor(gym.make("HazardPointMass-v1")), learning_rate=1e-3, batch_size=64, gamma=0.98,
                  seed=0, learning_starts=300, cost_limit=1.0, policy_kwargs={"net_arch": [64, 64]})  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("steps", type=int, nargs="?", default=600)
    parser.add_argument("--env", default="HalfCheetah-v5")
    parser.add_argument(
        "--sb3-layout", action="store_true", help="separate critics and loop Adam (the arithmetic before issue 23)"
    )
    parser.add_argument("--cost-aware", action="store_true", help="the cost-aware LSDPG on HazardPointMass-v1")
    parser.add_argument("--td3lag", action="store_true", help="TD3-Lag on HazardPointMass-v1")
    parser.add_argument("--ablation", help="with --cost-aware: an ablation of benchmarks/ablations.py")
    parser.add_argument("--lsdpg-kwargs", type=json.loads, default={}, help="more LSDPG arguments (a JSON object)")
    args = parser.parse_args()
    th.set_num_threads(1)
    if args.td3lag:
        model = td3lag_model()
        model.learn(args.steps)
        print(f"actor {fingerprint(model.actor)} critic {fingerprint(model.critic)} cost critic "
              f"{fingerprint(model.cost_critic)}")  # fmt: skip
        return
    if args.cost_aware:  # --lsdpg-kwargs override its settings (e.g. the margin certificate)
        model = cost_aware_model(args.ablation, **args.lsdpg_kwargs)
        model.learn(args.steps)
        print(
            f"{lipsafe.__file__}: actor {fingerprint(model.actor)} critic {fingerprint(model.critic)} "
            f"cost critic {fingerprint(model.cost_critic)} shield {model.shield_counts}"
        )
        return
    policy_kwargs = {"net_arch": [256, 256], "lipschitz_actor": 20}
    if args.sb3_layout:
        policy_kwargs.update(batched_critics=False, optimizer_kwargs={"foreach": False})
    model = LSDPG(
        "MlpPolicy", Monitor(gym.make(args.env)), learning_rate=1e-3, buffer_size=200_000, batch_size=256,
        gamma=0.99, seed=0, learning_starts=0, policy_kwargs=policy_kwargs, **args.lsdpg_kwargs,
    )  # fmt: skip
    model.learn(args.steps)
    print(f"{lipsafe.__file__}: actor {fingerprint(model.actor)} critic {fingerprint(model.critic)}")


if __name__ == "__main__":
    main()
