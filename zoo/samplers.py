"""Optuna search spaces, one function per algorithm family (``trial -> hyperparameters``).

The values returned override the algorithm's YAML entry for the environment; ``policy_kwargs`` are
merged into the entry's own.
"""

from __future__ import annotations

from typing import Any

NET_ARCHS = {"small": [64, 64], "medium": [256, 256], "big": [400, 300]}


def _common_off_policy(trial: Any) -> dict[str, Any]:
    return {
        "learning_rate": trial.suggest_float("learning_rate", 1e-4, 1e-2, log=True),
        "batch_size": trial.suggest_categorical("batch_size", [64, 128, 256]),
        "gamma": trial.suggest_categorical("gamma", [0.95, 0.98, 0.99]),
        "tau": trial.suggest_categorical("tau", [0.005, 0.01, 0.02]),
        "policy_kwargs": {"net_arch": NET_ARCHS[trial.suggest_categorical("net_arch", list(NET_ARCHS))]},
    }


def sample_td3(trial: Any) -> dict[str, Any]:
    """TD3 and DDPG. The action noise is searched only where the entry has some (never for td3_nonoise)."""
    params = _common_off_policy(trial)
    params["noise_std"] = trial.suggest_float("noise_std", 0.0, 0.5)
    return params


def sample_sac(trial: Any) -> dict[str, Any]:
    return _common_off_policy(trial)


def sample_lsdpg(trial: Any) -> dict[str, Any]:
    params = _common_off_policy(trial)
    params.update(
        neighbours={"k": trial.suggest_categorical("n_neighbours", [2, 4, 8])},
        virtual_weight=trial.suggest_float("virtual_weight", 0.1, 1.0),
        proximal_coef=trial.suggest_float("proximal_coef", 1e-3, 1.0, log=True),
    )
    params["policy_kwargs"]["lipschitz_actor"] = trial.suggest_categorical("lipschitz_actor", [5.0, 10.0, 20.0, 50.0])
    return params


def sample_reinforce(trial: Any) -> dict[str, Any]:
    return {
        "learning_rate": trial.suggest_float("learning_rate", 1e-3, 1e-1, log=True),
        "n_episodes": trial.suggest_categorical("n_episodes", [5, 10, 20]),
        "policy_kwargs": {"log_std_init": trial.suggest_float("log_std_init", -2.0, 0.0)},
    }


def sample_dpo(trial: Any) -> dict[str, Any]:
    return {
        "n_episodes": trial.suggest_categorical("n_episodes", [5, 10, 20]),
        "bins": trial.suggest_categorical("bins", [5, 10, 20]),
        "learning_rate": trial.suggest_float("learning_rate", 1e-3, 1e-1, log=True),
        "proximal_coef": trial.suggest_float("proximal_coef", 1e-5, 1e-1, log=True),
        "lipschitz_delta": trial.suggest_float("lipschitz_delta", 0.0, 1.0),
    }


def sample_pgpe(trial: Any) -> dict[str, Any]:
    return {
        "center_learning_rate": trial.suggest_float("center_learning_rate", 1e-3, 0.3, log=True),
        "stdev_init": trial.suggest_float("stdev_init", 0.01, 1.0, log=True),
        "pop_size": trial.suggest_categorical("pop_size", [4, 8, 16]),
    }
