"""The hyperparameters ``-optimize`` searches for DiscreteBCQ (see :mod:`sb3_bcql.zoo.hyperparams_opt`)."""

from __future__ import annotations

from sb3_bcql.zoo.hyperparams_opt import COMMON_SPACE, SearchSpace

#: the learning rate, the threshold (the paper's 0.3 and around it), the target's interval, the batch size and the
#: net size
SEARCH_SPACE: SearchSpace = {
    **COMMON_SPACE,
    "bcq_threshold": ("bcq_threshold", lambda t: t.suggest_float("bcq_threshold", 0.05, 0.9)),
    "target_update_interval": (
        "target_update_interval",
        lambda t: t.suggest_categorical("target_update_interval", [100, 1000, 8000]),
    ),
}
