"""The hyperparameters ``-optimize`` searches for BCQL (see :mod:`sb3_bcql.zoo.hyperparams_opt`)."""

from __future__ import annotations

from sb3_bcql.cql.search_space import SEARCH_SPACE as CQL_SPACE
from sb3_bcql.zoo.hyperparams_opt import SearchSpace

#: CQL's, plus lambda of Eq. 6 (the paper's Table 3 sweeps 0-1.5) and beta_G of Eq. 4 (its Table 2 sweeps 0.2-2,
#: set in ``generator_kwargs``)
SEARCH_SPACE: SearchSpace = {
    **CQL_SPACE,
    "boundary_weight": ("boundary_weight", lambda t: t.suggest_float("boundary_weight", 0.0, 2.0)),
    "entropy_weight": ("generator_kwargs", lambda t: t.suggest_float("entropy_weight", 0.1, 5.0, log=True)),
}
