"""Bad input and poisoned data that used to pass silently: each is refused in one line naming the argument,
or counted for what it is (issue: nothing runs that was not asked for)."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from lipsafe import LSDPG, REINFORCE, SafeLSDPG, SafetyMetricsCallback, TD3Lag
from lipsafe.common.controllers import Controller
from lipsafe.envs import NonFiniteAt, cautious_edge_controller

th.set_num_threads(1)
FAST = {"learning_starts": 20, "batch_size": 16, "policy_kwargs": {"net_arch": [8]}, "seed": 0}
EDGE = {"initial_policy": cautious_edge_controller, "cost_limit": 0.0,
        "certificate": {"margin": 1.0, "transition": (1.1, 0.11), "recovery": 3.0}}  # fmt: skip


@pytest.mark.parametrize("cls", [LSDPG, TD3Lag, REINFORCE])
@pytest.mark.parametrize("steps", [0, -5, math.nan, math.inf, 1.5, True, "100", None])
def test_learn_refuses_a_step_count_that_is_not_a_whole_positive_number(cls, steps):
    model = cls("MlpPolicy", "Pendulum-v1", **({} if cls is REINFORCE else FAST))
    with pytest.raises(ValueError, match=r"^total_timesteps must be a whole number of steps >= 1 \(e\.g\. 10_000\)"):
        model.learn(steps)
    assert model.num_timesteps == 0


def test_learn_takes_a_whole_float_as_sb3_users_write_it():
    model = LSDPG("MlpPolicy", "Pendulum-v1", **FAST)
    model.learn(3e1)
    assert model.num_timesteps == 30


@pytest.mark.parametrize(("returned", "shape"), [(0.0, r"\(\)"), (np.zeros(2), r"\(2,\)"), (np.zeros(1), r"\(1,\)")])
def test_a_controller_must_return_one_action_per_observation(returned, shape):
    """A scalar or a flat ``(n,)`` batch is ambiguous (whose action is which dimension?): refused."""
    space = gym.make("Pendulum-v1").action_space
    n = 2 if np.size(returned) == 2 else 1
    with pytest.raises(ValueError, match=rf"returned actions of shape {shape} for {n} observation\(s\)"):
        Controller(lambda obs: returned, space, n)(np.zeros((n, 3)))


class BadMargin(gym.Wrapper):
    """CliffEdge-v0 whose third step reports ``value`` as its margin."""

    def __init__(self, value):
        super().__init__(gym.make("CliffEdge-v0"))
        self.value, self.steps = value, 0

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.steps += 1
        if self.steps == 3:
            info = {**info, "margin": self.value}
        return obs, reward, terminated, truncated, info


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, "abc", None, np.array([0.5, 1.0])])
def test_a_margin_that_is_not_one_finite_number_is_named(value):
    model = SafeLSDPG("MlpPolicy", BadMargin(value), **EDGE, **FAST)
    with pytest.raises(ValueError, match=r"info\['margin'\] must be one finite number .* env 0 reported .* at step 3"):
        model.learn(10)


def test_a_missing_margin_is_still_said_as_missing():
    class NoMargin(BadMargin):
        def step(self, action):
            obs, reward, terminated, truncated, info = self.env.step(action)
            return obs, reward, terminated, truncated, {k: v for k, v in info.items() if k != "margin"}

    model = SafeLSDPG("MlpPolicy", NoMargin(0.0), **EDGE, **FAST)
    with pytest.raises(ValueError, match=r"needs info\['margin'\] .* env 0 reported none at step 1"):
        model.learn(5)


@pytest.mark.parametrize("field", ["cost", "reward"])
def test_safety_metrics_count_a_nonfinite_value_and_keep_their_sums_finite(field):
    env = NonFiniteAt(gym.make("HazardPointMass-v1"), field, step=5)
    model = LSDPG("MlpPolicy", env, nonfinite="skip", **FAST)
    metrics = SafetyMetricsCallback(csv_path=False)
    model.learn(260, callback=metrics)  # the first episode (200 steps) holds the poisoned step
    summary = metrics.summary()
    assert summary[f"nonfinite_{field}s"] == 1 and summary[f"nonfinite_{'reward' if field == 'cost' else 'cost'}s"] == 0
    assert math.isfinite(summary["cumulative_cost"]) and math.isfinite(summary["cost_rate"])
    assert math.isfinite(summary["worst_episode_return"]) and metrics.episodes >= 1


class FiveSteps(gym.Env):
    """Episodes of five steps, each costing 1; the ``bad``-th step of the wrapper's life costs NaN."""

    observation_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self, bad: int):
        self.bad, self.steps, self.t = bad, 0, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.steps += 1
        self.t += 1
        cost = math.nan if self.steps == self.bad else 1.0
        return np.zeros(1, np.float32), 0.0, self.t == 5, False, {"cost": cost}


@pytest.mark.parametrize("cls", [TD3Lag, SafeLSDPG])
def test_a_skipped_terminal_step_still_closes_its_episode_for_the_multiplier(cls):
    """The first episode's last step costs NaN and is skipped: that episode closes with the 4 its passed
    steps cost, and the next one (5) is not merged into it."""
    model = cls("MlpPolicy", FiveSteps(bad=5), nonfinite="skip", cost_limit=1.0, **FAST)
    model.learn(10)
    assert list(model.episode_costs.finished) == [4.0, 5.0]


def test_a_margin_without_a_certificate_warns_once_naming_the_argument():
    model = SafeLSDPG("MlpPolicy", "CliffEdge-v0", initial_policy=cautious_edge_controller, cost_limit=0.0, **FAST)
    with pytest.warns(UserWarning, match=r"reports info\['margin'\] but certificate is None") as caught:
        model.learn(30)
    assert sum("certificate is None" in str(w.message) for w in caught) == 1


def test_estimated_constants_are_said_to_be_an_estimate_once():
    model = SafeLSDPG(
        "MlpPolicy",
        "CliffEdge-v0",
        initial_policy=cautious_edge_controller,
        cost_limit=0.0,
        certificate={"margin": 1.0},
        **FAST,
    )  # transition and recovery constants left "auto"
    with pytest.warns(UserWarning, match=r"certificate's transition and recovery constants 'auto' are estimated"):
        model.learn(10)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        model.learn(10, reset_num_timesteps=False)  # said once


def test_a_controller_saved_by_path_comes_back_and_a_lambda_is_asked_for(tmp_path):
    """A module-level controller travels as its import path; a lambda cannot, and continuing without it says
    to pass it again (instead of failing inside the shield)."""
    model = SafeLSDPG("MlpPolicy", "CliffEdge-v0", **EDGE, **FAST)
    model.learn(30)
    model.save(tmp_path / "by_path")
    loaded = SafeLSDPG.load(tmp_path / "by_path", env=model.get_env())
    assert loaded.initial_policy is cautious_edge_controller and loaded.initial_policy_path.endswith(
        "cliff_edge:cautious_edge_controller"
    )
    loaded.learn(10, reset_num_timesteps=False)
    anonymous = SafeLSDPG("MlpPolicy", "CliffEdge-v0", **{**EDGE, "initial_policy": lambda o: 0.3 * o[:, 1:2]},
                          **FAST)  # fmt: skip
    anonymous.learn(30)
    anonymous.save(tmp_path / "lambda")
    with pytest.raises(ValueError, match=r"cannot be imported by path .* SafeLSDPG.load\(path, env, initial_policy"):
        SafeLSDPG.load(tmp_path / "lambda", env=model.get_env()).learn(10, reset_num_timesteps=False)
    again = SafeLSDPG.load(tmp_path / "lambda", env=model.get_env(), initial_policy=cautious_edge_controller)
    again.learn(10, reset_num_timesteps=False)
    assert again.num_timesteps == 40
