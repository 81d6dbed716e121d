"""The hyperparameters ``-optimize`` searches for IQL (see :mod:`sb3_bcql.zoo.hyperparams_opt`)."""

from __future__ import annotations

from sb3_bcql.zoo.hyperparams_opt import COMMON_SPACE, SearchSpace

#: the learning rate, the expectile and beta (between CORL's locomotion 0.7 / 3 and AntMaze 0.9 / 10 and
#: around them), the batch size and the net size
SEARCH_SPACE: SearchSpace = {
    **COMMON_SPACE,
    "expectile": ("expectile", lambda t: t.suggest_float("expectile", 0.5, 0.95)),
    "beta": ("beta", lambda t: t.suggest_float("beta", 0.5, 15.0, log=True)),
}
