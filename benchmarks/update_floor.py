"""How much of stable-baselines3's TD3 update is arithmetic, and how much is everything around it? (issue 38)

Issue 38 asks for an LSDPG step 1.2× cheaper than SB3's TD3 step, on the premise that most of SB3's step is
Python and autograd overhead. This script measures that premise on one pre-filled buffer, in one process,
interleaved round by round (ms per gradient step, one torch thread):

- ``sb3``: ``TD3.train(1, 256)`` as stable-baselines3 runs it;
- ``lean``: the same update written as a plain loop on the same networks and optimizers (the buffer's
  arrays indexed directly, no logger, no wrappers); it draws the same rows and noise and is checked to
  reach bit-identical parameters (printed);
- ``lean_fused``: ``lean`` with fused Adam and one ``foreach`` lerp for the targets (LSDPG's choices);
- ``lean_compiled``: ``lean_fused`` with the critic and actor losses under ``torch.compile`` (their
  backward compiled too; compile time printed);
- ``lsdpg``: ``LSDPG.train(1, 256)`` at its defaults on the same transitions (``--lsdpg-kwargs``: more
  LSDPG rows, with terms switched off, to price each);
- with ``--lsdpg-compile``: ``lsdpg_compiled_losses`` (``critic_loss`` and ``actor_loss`` under
  ``torch.compile`` as they are, graph breaks and all) and ``lsdpg_compiled_critic`` (the critic's forward
  passes only) — what compiling LSDPG's update without rewriting it gives.

    OMP_NUM_THREADS=1 python benchmarks/update_floor.py --env Pendulum-v1 --rounds 6 --updates 200
"""

from __future__ import annotations

import argparse
import copy
import json
import time
from collections.abc import Callable

import numpy as np
import torch as th
import torch.nn.functional as F
from provenance import git_commit
from stable_baselines3.common.utils import polyak_update
from throughput import make, prefill, rollout


class LeanTD3:
    """SB3's TD3 update (``TD3.train``, one gradient step) on ``model``'s own networks, without SB3's wrappers."""

    def __init__(self, model, fused: bool = False, compiled: bool = False) -> None:
        self.m = model
        buffer = model.replay_buffer
        self.n = buffer.pos
        self.arrays = [buffer.observations[:, 0], buffer.actions[:, 0], buffer.next_observations[:, 0],
                       buffer.rewards[:, 0], buffer.dones[:, 0]]  # fmt: skip
        self.updates = 0
        if fused:  # fresh optimizers of the same settings, one fused kernel each
            model.critic.optimizer = th.optim.Adam(model.critic.parameters(), lr=model.learning_rate, fused=True)
            model.actor.optimizer = th.optim.Adam(model.actor.parameters(), lr=model.learning_rate, fused=True)
        self.fused = fused
        self.pairs = [(list(model.critic.parameters()), list(model.critic_target.parameters())),
                      (list(model.actor.parameters()), list(model.actor_target.parameters()))]  # fmt: skip
        self.critic_loss: Callable = th.compile(self._critic_loss) if compiled else self._critic_loss
        self.actor_loss: Callable = th.compile(self._actor_loss) if compiled else self._actor_loss

    def _critic_loss(self, obs, actions, next_obs, rewards, dones, noise):
        m = self.m
        with th.no_grad():
            next_actions = (m.actor_target(next_obs) + noise).clamp(-1, 1)
            next_q = th.min(th.cat(m.critic_target(next_obs, next_actions), dim=1), dim=1, keepdim=True).values
            target = rewards + (1 - dones) * m.gamma * next_q
        return sum(F.mse_loss(q, target) for q in m.critic(obs, actions))

    def _actor_loss(self, obs):
        return -self.m.critic.q1_forward(obs, self.m.actor(obs)).mean()

    def step(self) -> None:
        m = self.m
        self.updates += 1
        rows = np.random.randint(0, self.n, size=m.batch_size)  # noqa: NPY002 - SB3's draw, from its generator
        obs, actions, next_obs, rewards, dones = (th.as_tensor(a[rows]) for a in self.arrays)
        rewards, dones = rewards.reshape(-1, 1), dones.reshape(-1, 1)
        noise = actions.clone().normal_(0, m.target_policy_noise).clamp(-m.target_noise_clip, m.target_noise_clip)
        loss = self.critic_loss(obs, actions, next_obs, rewards, dones, noise)
        m.critic.optimizer.zero_grad()
        loss.backward()
        m.critic.optimizer.step()
        if self.updates % m.policy_delay == 0:
            loss = self.actor_loss(obs)
            m.actor.optimizer.zero_grad()
            loss.backward()
            m.actor.optimizer.step()
            with th.no_grad():
                for params, targets in self.pairs:
                    if self.fused:
                        th._foreach_lerp_(targets, params, m.tau)
                    else:
                        polyak_update(params, targets, m.tau)


def compile_lsdpg(model, name: str) -> None:
    """The two ways of compiling LSDPG's update without rewriting it (``--lsdpg-compile``); others untouched."""
    if name == "lsdpg_compiled_losses":
        model.critic_loss, model.actor_loss = th.compile(model.critic_loss), th.compile(model.actor_loss)
    elif name == "lsdpg_compiled_critic":
        model.critic.forward = th.compile(model.critic.forward)
        model.critic.q1_forward = th.compile(model.critic.q1_forward)
    else:
        return
    start = time.perf_counter()
    for _ in range(30):  # compiles every graph the update reaches (the neighbour updates come every 4th)
        model.train(1, model.batch_size)
    print(f"{name}: compiled in {time.perf_counter() - start:.1f} s")


def identical_arithmetic(env_id: str, data: dict, updates: int = 20) -> float:
    """Largest parameter difference between SB3's ``train`` and :class:`LeanTD3` from one state, same seeds."""
    sb3 = make("td3", env_id, len(data["rewards"]))
    prefill(sb3, data)
    sb3.learn(1)
    sb3._logger.record = lambda *a, **k: None  # train() logs; the comparison does not need it
    lean_model = copy.deepcopy(sb3)
    lean = LeanTD3(lean_model)
    lean.updates = sb3._n_updates
    np.random.seed(1), th.manual_seed(1)  # noqa: NPY002 - the generator SB3's sample draws from
    for _ in range(updates):
        sb3.train(1, sb3.batch_size)
    np.random.seed(1), th.manual_seed(1)  # noqa: NPY002 - the generator SB3's sample draws from
    for _ in range(updates):
        lean.step()
    a = th.cat([p.detach().flatten() for p in sb3.policy.parameters()])
    b = th.cat([p.detach().flatten() for p in lean_model.policy.parameters()])
    return float((a - b).abs().max())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="Pendulum-v1")
    parser.add_argument("--fill", type=int, default=10_000)
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--updates", type=int, default=200)
    parser.add_argument("--no-compile", action="store_true")
    parser.add_argument("--lsdpg-compile", action="store_true", help="add the two compiled-LSDPG rows")
    parser.add_argument("--lsdpg-kwargs", nargs="*", default=[], help="more LSDPG rows, one JSON dict each")
    parser.add_argument("--out", default=None, help="append the result as one JSON line here")
    args = parser.parse_args()
    th.set_num_threads(1)
    data = rollout(args.env, args.fill)
    print(f"same arithmetic (SB3 train vs lean, 20 updates): max |Δθ| = {identical_arithmetic(args.env, data)}")

    models = {name: make("lsdpg" if name == "lsdpg" else "td3", args.env, args.fill)
              for name in ("sb3", "lean", "lean_fused", "lean_compiled", "lsdpg")}  # fmt: skip
    if args.no_compile:
        del models["lean_compiled"]
    for text in args.lsdpg_kwargs:
        models[f"lsdpg {text}"] = make("lsdpg", args.env, args.fill, lsdpg_kwargs=json.loads(text))
    if args.lsdpg_compile:
        models["lsdpg_compiled_losses"] = make("lsdpg", args.env, args.fill)
        models["lsdpg_compiled_critic"] = make("lsdpg", args.env, args.fill)
    steps: dict[str, Callable[[], None]] = {}
    compile_s = None
    for name, model in models.items():
        prefill(model, data)
        model.learn(1)
        if name == "sb3" or name.startswith("lsdpg"):
            compile_lsdpg(model, name)
            steps[name] = lambda model=model: model.train(1, model.batch_size)
            continue
        lean = LeanTD3(model, fused=name != "lean", compiled=name == "lean_compiled")
        start = time.perf_counter()
        for _ in range(4):
            lean.step()
        if name == "lean_compiled":
            compile_s = time.perf_counter() - start
        steps[name] = lean.step
    for step in steps.values():  # warm-up
        for _ in range(20):
            step()
    times: dict[str, list[float]] = {name: [] for name in steps}
    for _ in range(args.rounds):
        for name, step in steps.items():
            start = time.perf_counter()
            for _ in range(args.updates):
                step()
            times[name].append((time.perf_counter() - start) / args.updates * 1e3)
    commit = git_commit()
    print(f"{args.env}, {args.fill} transitions, commit {commit}, compile {compile_s and round(compile_s, 1)} s; "
          f"ms per gradient step, median of {args.rounds} rounds of {args.updates}")  # fmt: skip
    sb3 = np.array(times["sb3"])
    for name, values in times.items():
        ratio = float(np.median(sb3 / np.array(values)))
        print(f"{name:40s} {np.median(values):8.3f} ms   SB3 / this (median of round ratios) {ratio:6.3f}")
    if args.out:
        with open(args.out, "a") as fh:
            fh.write(json.dumps({"env": args.env, "fill": args.fill, "commit": commit, "compile_s": compile_s,
                                 "ms_per_update": times}) + "\n")  # fmt: skip


if __name__ == "__main__":
    main()
