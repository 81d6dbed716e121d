"""The hyperparameters ``-optimize`` searches for TD3+BC (see :mod:`sb3_bcql.zoo.hyperparams_opt`)."""

from __future__ import annotations

from sb3_bcql.zoo.hyperparams_opt import COMMON_SPACE, SearchSpace

#: the learning rate, alpha (the paper's ablation spans 1-4; wider here), the batch size and the net size
SEARCH_SPACE: SearchSpace = {
    **COMMON_SPACE,
    "alpha": ("alpha", lambda t: t.suggest_float("alpha", 0.5, 10.0, log=True)),
}
