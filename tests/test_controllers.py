"""The controller's contract (``initial_policy``): what is accepted, what is refused, and when."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import TD3

from lipsafe import LSDPG
from lipsafe.common.controllers import Controller


def damping(obs):
    return -0.5 * obs[:, 2:3]


@pytest.fixture
def space():
    return gym.make("Pendulum-v1").action_space


def test_a_callable_returning_actions_is_checked_and_returned(space):
    obs = np.array([[1.0, 0.0, 2.0], [0.0, 1.0, -1.0]], dtype=np.float32)
    np.testing.assert_array_equal(Controller(damping, space, 2)(obs), [[-1.0], [0.5]])


def test_a_predict_style_tuple_and_an_sb3_model_are_accepted(space):
    obs = np.array([[1.0, 0.0, 2.0]], dtype=np.float32)
    as_predict = Controller(lambda o: (damping(o), None), space, 1)
    np.testing.assert_array_equal(as_predict(obs), [[-1.0]])
    model = TD3("MlpPolicy", "Pendulum-v1", seed=0)
    np.testing.assert_array_equal(Controller(model, space, 1)(obs), model.predict(obs, deterministic=True)[0])


def test_a_wrong_shape_is_refused_with_the_expected_one(space):
    with pytest.raises(
        ValueError, match=r"shape \(3,\) for 2 observation\(s\); return one action per observation, shape \(2, 1\)"
    ):
        Controller(lambda o: np.zeros(3), space, 2)(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="not an array of actions"):
        Controller(lambda o: [[0.0], [0.0, 1.0]], space, 2)(np.zeros((2, 3)))


def test_a_non_finite_action_is_refused_naming_the_action(space):
    with pytest.raises(ValueError, match=r"non-finite action \[\[nan\]\]: refused"):
        Controller(lambda o: np.full((1, 1), np.nan), space, 1)(np.zeros((1, 3)))


def test_out_of_bounds_is_clipped_with_one_warning_or_refused(space):
    controller = Controller(lambda o: np.full((1, 1), 10.0), space, 1)
    with pytest.warns(UserWarning, match=r"\|action\| up to 10 on a space from -2 to 2\): it is clipped"):
        assert controller(np.zeros((1, 3)))[0, 0] == 2.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert controller(np.zeros((1, 3)))[0, 0] == 2.0  # warned once only
    with pytest.raises(ValueError, match=r"outside the action space .* or pass initial_policy=\{.*'bounds': 'clip'\}"):
        Controller(lambda o: np.full((1, 1), 10.0), space, 1, bounds="raise")(np.zeros((1, 3)))
    with pytest.raises(ValueError, match="initial_policy.bounds must be 'clip' or 'raise', got 'wrap'"):
        Controller(damping, space, 1, bounds="wrap")


def test_lsdpg_checks_the_controller_before_executing_anything():
    """The contract is checked on the first observation at learn(): nothing is executed before it."""
    calls = []

    def bad(obs):
        calls.append(obs)
        return np.zeros((1, 2))  # two actions for a 1-D action space

    model = LSDPG("MlpPolicy", "Pendulum-v1", initial_policy=bad, learning_starts=10, seed=0)
    with pytest.raises(ValueError, match=r"shape \(1, 2\) for 1 observation\(s\)"):
        model.learn(5)
    assert model.num_timesteps == 0 and len(calls) == 1


def test_lsdpg_refuses_to_execute_a_non_finite_actor_action():
    model = LSDPG("MlpPolicy", "Pendulum-v1", learning_starts=0, seed=0)
    with th.no_grad():
        next(model.actor.mu.parameters()).fill_(float("nan"))
    with pytest.raises(ValueError, match="the actor returned a non-finite action at step 0: refused"):
        model.learn(3)


def test_lsdpg_accepts_an_sb3_model_as_its_controller(no_random_actions):
    teacher = TD3("MlpPolicy", "Pendulum-v1", seed=1)
    model = LSDPG(
        "MlpPolicy", "Pendulum-v1", initial_policy={"policy": teacher, "fit_steps": 2}, learning_starts=20, seed=0
    )
    model.learn(25)
    stored = model.replay_buffer.actions[:20, 0]
    expected = teacher.predict(model.replay_buffer.observations[:20, 0], deterministic=True)[0]
    np.testing.assert_allclose(model.policy.unscale_action(stored), expected, atol=1e-5)
