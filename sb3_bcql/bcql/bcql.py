"""Boundary Conservative Q-Learning (Shen, Jiang, Tan, 2023): the boundary term on CQL."""

from __future__ import annotations

from typing import ClassVar, TypeVar

import torch as th
from stable_baselines3.common.policies import BasePolicy

from sb3_bcql.bcql.boundary import BoundaryTermMixin
from sb3_bcql.bcql.generators import policy_entropy, squashed_entropy
from sb3_bcql.common.offline import OfflineAlgorithm
from sb3_bcql.cql.cql import CQL
from sb3_bcql.cql.policies import CQLPolicy

SelfBCQL = TypeVar("SelfBCQL", bound="BCQL")


class BCQL(BoundaryTermMixin, CQL):
    """Boundary-CQL: CQL whose policy is trained to stay uncertain at generated boundary states.

    Paper: Shen, Jiang, Tan, "Boundary Data Augmentation for Offline Reinforcement Learning",
    ZTE Communications 21(3), 2023, Algorithm 1:

    1. obtain a reference policy ``pi_pre`` (``reference_policy``);
    2. train the boundary-state generator ``G`` for ``generator_steps`` steps with Eq. 4 (a conditional
       GAN whose generator also raises ``pi_pre``'s entropy, weighted by ``beta_G``); then freeze it;
    3. train CQL (the critic loss of Eq. 7 unchanged) with the actor loss of Eq. 6:
       ``L_pi = E_{s ~ D}[alpha_ent * log pi(a|s) - min_i Q_i(s, a)] - lambda * H[pi(.|s_hat)]``,
       ``s_hat = G(z, s)`` drawn afresh for each batch (the literal term, ``boundary_entropy_estimator="sampled"``),
       or ``+ lambda * E[relu(H_ref(s_hat) + margin - H_pi(s_hat))]`` (``"matched"``): the policy as uncertain as
       the reference at the boundary states, "uncertain as the reference policy does" (Sec. 4.3), and no more.

    Steps 1 and 2 run at the start of the first ``learn()`` and use their own RNG streams, so that
    ``boundary_weight=0`` reproduces CQL with the same seed exactly. Takes every parameter of
    :class:`~sb3_bcql.cql.cql.CQL` and every boundary setting of
    :class:`~sb3_bcql.bcql.boundary.BoundaryTermMixin` (where each is documented): ``reference_policy``
    (default ``"cql"``: a CQL trained first, the paper's choice; ``"bc"``; a CQL, CalQL, BCQL or SAC model or a
    path to one), ``reference_steps``, ``reference_learning_rate``, ``reference_kwargs``, ``boundary_weight``
    (``lambda``), ``finetune_boundary_weight``, ``boundary_entropy_estimator``, ``boundary_entropy_samples``,
    ``boundary_entropy_margin``, ``generator_class``, ``generator_kwargs`` (``entropy_weight`` = ``beta_G``),
    ``generator_steps`` (``K``) and ``generator_batch_size``. Its entropies are those of the tanh-squashed
    Gaussian the actor samples, by quadrature (:func:`~sb3_bcql.bcql.generators.squashed_entropy`).
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": CQLPolicy}
    _file_marker: ClassVar[str | tuple[str, ...] | None] = ("boundary_weight", "cql_alpha")
    _saved_state_dicts: ClassVar[tuple[str, ...]] = (*CQL._saved_state_dicts, "generator", "reference_network")
    _unsaved: ClassVar[tuple[str, ...]] = (*CQL._unsaved, "reference_policy_spec", "_fit_progress")
    _backbone: ClassVar[type[OfflineAlgorithm]] = CQL
    _actor_kind: ClassVar[str] = "squashed_gaussian"
    _bc_policy_class: ClassVar[type[BasePolicy]] = CQLPolicy

    # ------------------------------------------------------------------ the squashed actor's entropies
    def _boundary_actor_params(self, states: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        return self.forwards.actor_params(states)

    def _entropy(self, mean: th.Tensor, log_std: th.Tensor) -> th.Tensor:
        return squashed_entropy(mean, log_std)

    def _entropy_estimate(self, mean: th.Tensor, log_std: th.Tensor) -> th.Tensor:
        return policy_entropy(mean, log_std, self.boundary_entropy_samples, self.boundary_entropy_estimator)

    def _mean_action(self, mean: th.Tensor) -> th.Tensor:
        return th.tanh(mean)
