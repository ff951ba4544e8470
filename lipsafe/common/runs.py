"""Tensorboard runs named after the algorithm's class, as stable-baselines3 names its own, and no log
folder where the user asked for none.

stable-baselines3 configures, for a model without ``tensorboard_log``, a logger whose folder is a new
``SB3-<date>`` directory in the system's temporary directory (created on every ``learn``, even silent),
which nothing reads. lipsafe's learners log to the console only in that case (:func:`folderless_logger`),
and :class:`~lipsafe.SafetyMetricsCallback` writes ``safety.csv`` only where a run's logs go.
"""

from __future__ import annotations

import sys
from typing import Any

from stable_baselines3.common.logger import HumanOutputFormat, Logger
from stable_baselines3.common.type_aliases import MaybeCallback

from lipsafe.common.validation import check_total_timesteps


def folderless_logger(verbose: int) -> Logger:
    """stable-baselines3's logger of a run without ``tensorboard_log``, without its temporary folder:
    the console at ``verbose >= 1``, nothing otherwise (``logger.get_dir()`` is ``None``)."""
    return Logger(folder=None, output_formats=[HumanOutputFormat(sys.stdout)] if verbose >= 1 else [])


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
        total_timesteps = check_total_timesteps(total_timesteps)
        folderless = self.tensorboard_log is None and not self._custom_logger  # type: ignore[attr-defined]
        if folderless:
            self.set_logger(folderless_logger(self.verbose))  # type: ignore[attr-defined]
        try:
            return super().learn(  # type: ignore[misc]
                total_timesteps=total_timesteps,
                callback=callback,
                log_interval=log_interval,
                tb_log_name=type(self).__name__ if tb_log_name is None else tb_log_name,
                reset_num_timesteps=reset_num_timesteps,
                progress_bar=progress_bar,
            )
        finally:
            if folderless:  # not the user's logger: a later learn with tensorboard_log configures SB3's own
                self._custom_logger = False
