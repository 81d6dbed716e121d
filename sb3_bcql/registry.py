"""The package's algorithms, in one list that everything else reads.

Loading a saved model by path, the dataset builder's behaviour policy, BCQL's reference policy, FQE's evaluated
policy, the rl-zoo registration and its search spaces, ``plot``'s default algorithms and the attacks all take the
algorithms from :data:`ALGORITHMS`. A new algorithm is its folder (``<name>/``: the algorithm, its policies, its
``search_space.py``), one entry here, its ``zoo_hyperparams/<name>.yml`` and its docs page
(``docs/algorithms/<name>.rst``); ``tests/test_registry.py`` checks that the four agree. Its own settings are declared
with their ranges in its constructor's signature (:mod:`sb3_bcql.common.settings`), its update returns what it
logs, and the contract test (``tests/test_algorithms.py``) runs it as soon as it is registered.

Entries name their module rather than import it, so that reading the list imports no algorithm.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sb3_bcql.common.offline import OfflineAlgorithm

#: the kinds of actor: for Box actions a tanh-squashed Gaussian of state-dependent spread (SAC's), a Gaussian of tanh
#: mean (IQL's), a deterministic tanh actor (TD3's); for Discrete actions the greedy action of a Q-network (DQN's,
#: possibly restricted to some actions) or a categorical distribution (a classifier's)
ACTOR_KINDS = ("squashed_gaussian", "gaussian", "deterministic", "greedy", "categorical")
#: the kinds of actor of the algorithms that take Discrete actions
DISCRETE_ACTORS = ("greedy", "categorical")


@dataclass(frozen=True)
class RegisteredAlgorithm:
    """One algorithm of the package.

    :param name: its class's name, exported by ``module``
    :param module: the package of its folder
    :param actor: the kind of its actor (one of :data:`ACTOR_KINDS`): what the uses of an actor can ask of it
        (BCQL's reference needs a squashed Gaussian's entropy; the attacks need a critic and a deterministic action)
    :param finetunes: whether it has ``finetune()`` (its paper fine-tunes online)
    :param title: a line that names it and its paper, for listings and docs
    """

    name: str
    module: str
    actor: str
    finetunes: bool
    title: str

    @property
    def discrete(self) -> bool:
        """Whether it takes Discrete actions (its actor is of :data:`DISCRETE_ACTORS`); else Box actions."""
        return self.actor in DISCRETE_ACTORS

    @property
    def zoo_name(self) -> str:
        """Its name in rl_zoo3 (``-a``), its hyperparameter file's (``zoo_hyperparams/<zoo_name>.yml``) and its
        docs page's."""
        return self.name.lower()

    def load(self) -> type[OfflineAlgorithm]:
        """Its class (importing its module)."""
        return getattr(importlib.import_module(self.module), self.name)

    def search_space(self) -> dict[str, Any]:
        """Its ``-optimize`` search space (``<module>.search_space.SEARCH_SPACE``; imports optuna's users only)."""
        return importlib.import_module(f"{self.module}.search_space").SEARCH_SPACE


ALGORITHMS: tuple[RegisteredAlgorithm, ...] = (
    RegisteredAlgorithm(
        "CQL", "sb3_bcql.cql", "squashed_gaussian", True, "Conservative Q-Learning (Kumar et al., 2020)"
    ),
    RegisteredAlgorithm(
        "CalQL", "sb3_bcql.calql", "squashed_gaussian", True, "Cal-QL, calibrated CQL (Nakamoto et al., 2023)"
    ),
    RegisteredAlgorithm(
        "BCQL", "sb3_bcql.bcql", "squashed_gaussian", True, "Boundary data augmentation on CQL (the seed paper)"
    ),
    RegisteredAlgorithm("IQL", "sb3_bcql.iql", "gaussian", True, "Implicit Q-Learning (Kostrikov et al., 2021)"),
    RegisteredAlgorithm("BIQL", "sb3_bcql.biql", "gaussian", True, "Boundary data augmentation on IQL"),
    RegisteredAlgorithm("TD3BC", "sb3_bcql.td3bc", "deterministic", False, "TD3+BC (Fujimoto and Gu, 2021)"),
    RegisteredAlgorithm(
        "DiscreteCQL", "sb3_bcql.discrete_cql", "greedy", False, "CQL for discrete actions, on DQN or QR-DQN"
    ),
    RegisteredAlgorithm(
        "DiscreteBCQ", "sb3_bcql.discrete_bcq", "greedy", False, "Discrete BCQ (Fujimoto et al., 2019)"
    ),
    RegisteredAlgorithm("DiscreteBC", "sb3_bcql.discrete_bc", "categorical", False, "Behaviour cloning, discrete"),
)


def algorithm(name: str) -> RegisteredAlgorithm:
    """The entry of ``name`` (its class name or zoo name, any case)."""
    for entry in ALGORITHMS:
        if name.lower() in (entry.name.lower(), entry.zoo_name):
            return entry
    names = ", ".join(entry.name for entry in ALGORITHMS)
    raise ValueError(f"No algorithm named {name!r} in sb3_bcql; its algorithms are {names}.")


def algorithm_classes(*, actors: tuple[str, ...] = ACTOR_KINDS) -> list[type[OfflineAlgorithm]]:
    """The classes of the registered algorithms whose actor is of one of ``actors``, in registry order."""
    return [entry.load() for entry in ALGORITHMS if entry.actor in actors]
