"""The hyperparameters ``-optimize`` searches for BIQL: IQL's and the boundary term's weight (see
:mod:`sb3_bcql.zoo.hyperparams_opt`)."""

from __future__ import annotations

from sb3_bcql.iql.search_space import SEARCH_SPACE as IQL_SPACE
from sb3_bcql.zoo.hyperparams_opt import SearchSpace

#: IQL's, plus lambda of Eq. 6 and beta_G of Eq. 4 over BCQL's ranges (set in ``generator_kwargs``)
SEARCH_SPACE: SearchSpace = {
    **IQL_SPACE,
    "boundary_weight": ("boundary_weight", lambda t: t.suggest_float("boundary_weight", 0.0, 2.0)),
    "entropy_weight": ("generator_kwargs", lambda t: t.suggest_float("entropy_weight", 0.1, 5.0, log=True)),
}
