"""The checks of CQL's own settings, run by its constructor before any work (the base class checks the rest)."""

from __future__ import annotations

import math
from typing import Any

from sb3_bcql.common.validation import check_flag, check_integer, check_number, check_rate


def check_entropy_coefficient(ent_coef: Any) -> None:
    """Refuse an ``ent_coef`` that is neither a finite number >= 0, ``"auto"`` nor ``"auto_<initial value > 0>"``."""
    if isinstance(ent_coef, str):
        name, _, initial = ent_coef.partition("_")
        if name != "auto":
            raise ValueError(f"`ent_coef` must be a number >= 0, 'auto' or 'auto_<initial value>', got {ent_coef!r}.")
        if initial:
            try:
                value = float(initial)
            except ValueError:
                value = math.nan
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"`ent_coef={ent_coef!r}`: the initial value after 'auto_' must be a number > 0.")
        return
    check_number("ent_coef", ent_coef, low=0.0)


def check_cql_settings(
    *,
    actor_learning_rate: Any,
    ent_coef: Any,
    ent_coef_learning_rate: Any,
    target_update_interval: Any,
    target_entropy: Any,
    cql_alpha: Any,
    cql_n_actions: Any,
    cql_temperature: Any,
    cql_lagrange: Any,
    cql_target_action_gap: Any,
    cql_clip_diff_min: Any,
    cql_clip_diff_max: Any,
    cql_max_target_backup: Any,
    cql_calibrated: Any,
    finetune_cql_alpha: Any,
    backup_entropy: Any,
) -> None:
    """Refuse, naming it, a CQL setting out of its range (see :class:`~sb3_bcql.cql.cql.CQL` for each)."""
    check_rate("actor_learning_rate", actor_learning_rate, allow_none=True)
    check_entropy_coefficient(ent_coef)
    check_rate("ent_coef_learning_rate", ent_coef_learning_rate, allow_none=True)
    check_integer("target_update_interval", target_update_interval)
    if target_entropy != "auto":
        check_number("target_entropy", target_entropy)
    check_number("cql_alpha", cql_alpha, low=0.0)
    check_integer("cql_n_actions", cql_n_actions)
    check_number("cql_temperature", cql_temperature, low=0.0, low_open=True)
    check_flag("cql_lagrange", cql_lagrange)
    check_number("cql_target_action_gap", cql_target_action_gap)
    check_number("cql_clip_diff_min", cql_clip_diff_min, allow_infinite=True)
    check_number("cql_clip_diff_max", cql_clip_diff_max, allow_infinite=True)
    if not cql_clip_diff_min < cql_clip_diff_max:
        raise ValueError(
            f"cql_clip_diff_min ({cql_clip_diff_min}) must be below cql_clip_diff_max ({cql_clip_diff_max}): "
            "the gap would be clipped to a constant and the conservative term would have no gradient."
        )
    check_flag("cql_max_target_backup", cql_max_target_backup)
    check_flag("cql_calibrated", cql_calibrated)
    if finetune_cql_alpha is not None:
        check_number("finetune_cql_alpha", finetune_cql_alpha, low=0.0)
    check_flag("backup_entropy", backup_entropy)
