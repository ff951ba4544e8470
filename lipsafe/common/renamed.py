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
    "n_neighbours": ("neighbours", "k"),
    "virtual_batch_size": ("neighbours", "virtual_batch_size"),
    "neighbour_update_freq": ("neighbours", "update_freq"),
    "neighbour_radius": ("neighbours", "radius"),
    "virtual_loss": ("neighbours", "virtual_loss"),
    "interval_mode": ("neighbours", "interval_mode"),
    "lipschitz_reward": ("lipschitz", "reward"),
    "lipschitz_delta": ("lipschitz", "delta"),
    "lipschitz_q": ("lipschitz", "q"),
    "lipschitz_quantile": ("lipschitz", "quantile"),
    "lipschitz_ema": ("lipschitz", "ema"),
    "lipschitz_cost_q": ("lipschitz", "cost_q"),
    "optimism": ("exploration", "optimism"),
    "optimism_decay": ("exploration", "decay"),
    "optimism_step": ("exploration", "step"),
    "initial_policy_fit_steps": ("initial_policy", "fit_steps"),
    "initial_policy_bounds": ("initial_policy", "bounds"),
    "shield_radius": ("shield", "radius"),
    "shield_tolerance": ("shield", "tolerance"),
    "shield_coef": ("shield", "coef"),
    "shield_pull": ("shield", "pull"),
}
_CLASSES = {
    "multiplier": "lipsafe.MultiplierSettings",
    "certificate": "lipsafe.MarginCertificate",
    "neighbours": "lipsafe.NeighbourSettings",
    "lipschitz": "lipsafe.LipschitzSettings",
    "exploration": "lipsafe.OptimisticExploration",
    "initial_policy": "lipsafe.InitialPolicy",
    "shield": "lipsafe.ShieldSettings",
}
SETTINGS_GROUPS = frozenset(_CLASSES)
# The groups (and fields of LSDPG's groups) that only a learner with a cost budget takes: LSDPG names SafeLSDPG.
COST_AWARE_GROUPS = frozenset({"multiplier", "certificate", "shield"})
COST_AWARE_FIELDS = frozenset({"lipschitz_cost_q"})
# Options removed after measuring no better than without them (docs/design.md, "Removed options"): the
# one-line error says so.
REMOVED: dict[str, str] = {
    "anchor_coef": "a pull toward the fitted controller: -7.17 and -10.05 against -7.66 without it on the hazard",
    "novelty_refresh": "revised novelty: 0 and 2 of 5 seeds up the hill against 1 of 5 without it",
    "optimistic_critic": "optimism in the executed action only: its deployed actors crossed the hazard or stalled",
    "cost_virtual_weight": "the cost critics' interval rows: inert on the safe-improvement ablation",
    "lipschitz_cost": "L_C served only the cost critics' interval rows, inert on the safe-improvement ablation",
    # Ablation switches, out of the product's constructor: benchmarks/ablations.py runs them.
    "lagrangian": "λ = 0 paid 540 training cost against 172 on ConstrainedPendulum-v1; the ablation is "
    "SafeLSDPGAblation(ablation='no_multiplier') in benchmarks/ablations.py",
    "shield_bound": "a plain cost-critic threshold paid 50-580 training cost where the Lipschitz bound paid 0-172; "
    "the ablation is SafeLSDPGAblation(ablation='critic_threshold') in benchmarks/ablations.py",
}


def removed_keyword_error(owner: str, name: str) -> TypeError:
    """The one-line error for an option that was removed: why, measured."""
    return TypeError(f"{owner} takes no {name}: removed, measured no better ({REMOVED[name]}; docs/design.md)")


def renamed_keyword_error(owner: str, name: str) -> TypeError:
    """The one-line error for a keyword written flat: the setting it became."""
    group, field = RENAMED[name]
    return TypeError(
        f"{owner} takes no {name}: the {group} settings are one object now, "
        f"{group}={{'{field}': ...}} ({_CLASSES[group]}({field}=...))"
    )
