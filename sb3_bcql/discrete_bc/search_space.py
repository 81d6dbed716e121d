"""The hyperparameters ``-optimize`` searches for DiscreteBC (see :mod:`sb3_bcql.zoo.hyperparams_opt`)."""

from __future__ import annotations

from sb3_bcql.zoo.hyperparams_opt import COMMON_SPACE, SearchSpace

#: the learning rate, the logits' penalty, the batch size and the net size
SEARCH_SPACE: SearchSpace = {
    **COMMON_SPACE,
    "logit_penalty": ("logit_penalty", lambda t: t.suggest_float("logit_penalty", 1e-4, 1.0, log=True)),
}
