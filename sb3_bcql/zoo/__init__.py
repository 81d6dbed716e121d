"""rl-zoo integration: the package's algorithms in ``rl_zoo3.ALGOS``, offline experiment manager, samplers, plots.

rl_zoo3 has no plugin hook; its documented way to run outside algorithms is to add them to
``rl_zoo3.ALGOS`` and call its ``train()`` (as the sbx guide does). :func:`register` does that, and
``python -m sb3_bcql.train`` / ``.enjoy`` call it before handing over to rl_zoo3.
"""

from __future__ import annotations

from sb3_bcql.registry import ALGORITHMS
from sb3_bcql.zoo.entries import ZooConfigError, entry_key, load_table, select_entry, split_key

__all__ = ["ZooConfigError", "entry_key", "load_table", "register", "select_entry", "split_key"]

#: the names the offline algorithms take in rl_zoo3 (``-a``)
ZOO_NAMES = tuple(entry.zoo_name for entry in ALGORITHMS)
#: what ``-optimize`` maximises: the normalised score of evaluation episodes, or FQE's estimate from the data
OBJECTIVES = ("score", "ope")


def register() -> None:
    """Add the registered algorithms (:data:`~sb3_bcql.registry.ALGORITHMS`) to rl_zoo3's algorithms, samplers
    and converters, by their zoo names (idempotent)."""
    import functools

    from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
    from rl_zoo3.utils import ALGOS

    from sb3_bcql.zoo.hyperparams_opt import convert_params, sample_params

    for entry in ALGORITHMS:
        space = entry.search_space()
        ALGOS[entry.zoo_name] = entry.load()
        HYPERPARAMS_SAMPLER[entry.zoo_name] = functools.partial(sample_params, space=space)
        # rl_zoo3 calls a converter with the trial's params; ours also take the entry to merge into
        HYPERPARAMS_CONVERTER[entry.zoo_name] = functools.partial(convert_params, space=space)
