"""The hyperparameters ``-optimize`` searches for Cal-QL: CQL's (see :mod:`sb3_bcql.zoo.hyperparams_opt`)."""

from __future__ import annotations

from sb3_bcql.cql.search_space import SEARCH_SPACE as CQL_SPACE
from sb3_bcql.zoo.hyperparams_opt import SearchSpace

#: CQL's: the bound has no setting of its own to search
SEARCH_SPACE: SearchSpace = dict(CQL_SPACE)
