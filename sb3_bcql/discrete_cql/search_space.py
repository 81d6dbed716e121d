"""The hyperparameters ``-optimize`` searches for DiscreteCQL (see :mod:`sb3_bcql.zoo.hyperparams_opt`)."""

from __future__ import annotations

from sb3_bcql.zoo.hyperparams_opt import COMMON_SPACE, SearchSpace

#: the learning rate, alpha (CQL's discrete experiments use 0.5-4), the target's interval, the batch size and the
#: net size
SEARCH_SPACE: SearchSpace = {
    **COMMON_SPACE,
    "alpha": ("alpha", lambda t: t.suggest_float("alpha", 0.1, 10.0, log=True)),
    "target_update_interval": (
        "target_update_interval",
        lambda t: t.suggest_categorical("target_update_interval", [100, 1000, 8000]),
    ),
}
