"""The hyperparameters ``-optimize`` searches for CQL (see :mod:`sb3_bcql.zoo.hyperparams_opt`)."""

from __future__ import annotations

from sb3_bcql.zoo.hyperparams_opt import COMMON_SPACE, SearchSpace

#: critic and actor learning rates, the conservative weight alpha, the batch size and the net size
SEARCH_SPACE: SearchSpace = {
    **COMMON_SPACE,
    "actor_learning_rate": (
        "actor_learning_rate",
        lambda t: t.suggest_float("actor_learning_rate", 1e-5, 3e-4, log=True),
    ),
    "cql_alpha": ("cql_alpha", lambda t: t.suggest_float("cql_alpha", 0.5, 20.0, log=True)),
}
