"""Keywords that became fields of a settings object, each named with what it became: a flat keyword of
before (Python or YAML) gets a one-line error that says how to write it now."""

from __future__ import annotations

# old keyword -> (the settings keyword, its field)
RENAMED: dict[str, tuple[str, str]] = {
    "lagrangian_multiplier_init": ("multiplier", "initial_value"),
    "lambda_lr": ("multiplier", "lr"),
    "lambda_optimizer": ("multiplier", "optimizer"),
    "lagrangian_upper_bound": ("multiplier", "upper_bound"),
    "lambda_update_freq": ("multiplier", "update_freq"),
    "cost_window": ("multiplier", "window"),
    "margin_lipschitz": ("certificate", "margin"),
    "transition_lipschitz": ("certificate", "transition"),
    "recovery_lipschitz": ("certificate", "recovery"),
    "recovery_slack": ("certificate", "recovery_slack"),
    "fallback_persistence": ("certificate", "persistence"),
    "replay_way_back": ("certificate", "replay"),
    "certificate_dims": ("certificate", "dims"),
    "certificate_neighbours": ("certificate", "neighbours"),
    "certificate_radius": ("certificate", "radius"),
    "estimate_every": ("certificate", "estimate_every"),
}
_CLASSES = {"multiplier": "lipsafe.MultiplierSettings", "certificate": "lipsafe.MarginCertificate"}


def renamed_keyword_error(owner: str, name: str) -> TypeError:
    """The one-line error for a keyword written flat: the setting it became."""
    group, field = RENAMED[name]
    return TypeError(
        f"{owner} takes no {name}: the {group}'s settings are one object now, "
        f"{group}={{'{field}': ...}} ({_CLASSES[group]}({field}=...))"
    )
