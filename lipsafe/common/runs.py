"""Tensorboard runs named after the algorithm's class, as stable-baselines3 names its own."""

from __future__ import annotations

from typing import Any

from stable_baselines3.common.type_aliases import MaybeCallback


class ClassNamedRuns:
    """``learn`` with stable-baselines3's signature whose ``tb_log_name`` defaults to the class name
    (``LSDPG_1``, ``TD3Lag_1``) instead of the parent's (``TD3_1``). Mixed in before the SB3 class."""

    def learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> Any:
        return super().learn(  # type: ignore[misc]
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=type(self).__name__ if tb_log_name is None else tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )
