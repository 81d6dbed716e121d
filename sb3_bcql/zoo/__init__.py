"""rl-zoo integration: CQL and BCQL in ``rl_zoo3.ALGOS``, offline experiment manager, samplers, plots.

rl_zoo3 has no plugin hook; its documented way to run outside algorithms is to add them to
``rl_zoo3.ALGOS`` and call its ``train()`` (as the sbx guide does). :func:`register` does that, and
``python -m sb3_bcql.train`` / ``.enjoy`` call it before handing over to rl_zoo3.
"""

from __future__ import annotations

from sb3_bcql.zoo.entries import ZooConfigError, entry_key, load_table, select_entry, split_key

__all__ = ["ZooConfigError", "entry_key", "load_table", "register", "select_entry", "split_key"]

#: the names the offline algorithms take in rl_zoo3
ZOO_NAMES = ("cql", "bcql")
#: what ``-optimize`` maximises: the normalised score of evaluation episodes, or FQE's estimate from the data
OBJECTIVES = ("score", "ope")


def register() -> None:
    """Add ``cql`` and ``bcql`` to rl_zoo3's algorithms, samplers and converters (idempotent)."""
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
    from rl_zoo3.utils import ALGOS

    from sb3_bcql.bcql import BCQL
    from sb3_bcql.cql import CQL
    from sb3_bcql.zoo.hyperparams_opt import (
        convert_bcql_params,
        convert_cql_params,
        sample_bcql_params,
        sample_cql_params,
    )

    ALGOS.update(cql=CQL, bcql=BCQL)
    HYPERPARAMS_SAMPLER.update(cql=sample_cql_params, bcql=sample_bcql_params)
    # rl_zoo3 types its converters as one-argument functions; ours also take the entry to merge into
    HYPERPARAMS_CONVERTER.update(cql=convert_cql_params, bcql=convert_bcql_params)  # type: ignore[arg-type]
