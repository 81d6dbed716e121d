"""Calibrated Q-Learning, Cal-QL (Nakamoto et al., 2023): CQL whose conservative term stops at the data's returns."""

from __future__ import annotations

from typing import Any, ClassVar

import torch as th
from stable_baselines3.common.type_aliases import GymEnv

from sb3_bcql.common.buffers import OfflineSamples
from sb3_bcql.common.data import DatasetLike
from sb3_bcql.common.settings import Flag, check_own_settings
from sb3_bcql.cql.cql import CQL
from sb3_bcql.cql.policies import CQLPolicy


class CalQL(CQL):
    """Cal-QL: CQL whose conservative term pushes the policy's values down no further than the behaviour's returns.

    Paper: Nakamoto et al., "Cal-QL: Calibrated Offline RL Pre-Training for Efficient Online Fine-Tuning",
    NeurIPS 2023, https://arxiv.org/abs/2303.05479. CQL underestimates the values of the policy's actions; fine-tuned
    online, the first updates then "unlearn" the policy before it improves. Cal-QL changes one step of CQL (see
    :class:`~sb3_bcql.cql.cql.CQL` for the rest, unchanged): inside the conservative term's logsumexp, before the
    density correction, the values of the policy's actions are bounded below by the discounted Monte-Carlo
    return-to-go of the state in its own episode,

    ``Q_i(s, a_pi) <- max(Q_i(s, a_pi), G(s))``,  ``G(s_t) = sum_k gamma^k r_{t+k}``

    to the end of the episode (a truncated one counts its recorded steps, as Cal-QL's code does), of the rewards
    trained on (``reward * reward_scale + reward_bias``). The uniform actions are not bounded. The dataset's
    returns-to-go are computed when its buffer is filled, the online episodes' when they close; fine-tuning
    (:meth:`finetune`) trains on an online row only once its episode has closed (``wait_for_episode_end=True``
    by default), as Cal-QL's reference code collects whole episodes before training on them.
    ``train/calql_bound_rate`` logs the fraction of the values the bound raised.

    Takes every parameter of :class:`~sb3_bcql.cql.cql.CQL`, plus:

    :param calql_bound_next_actions: bound the values of the ``pi(.|s')`` actions (evaluated at ``s``) too, as
        Cal-QL's reference code and CORL's port do; ``False`` bounds only those of ``pi(.|s)``, the actions of the
        paper's equation
    """

    _file_marker: ClassVar[str | tuple[str, ...] | None] = "calql_bound_next_actions"

    def __init__(
        self,
        policy: str | type[CQLPolicy],
        env: GymEnv | str | None,
        dataset: DatasetLike | None = None,
        *,
        calql_bound_next_actions: Flag = True,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ):
        check_own_settings(CalQL, locals())  # against the range its annotation declares
        self.calql_bound_next_actions = calql_bound_next_actions
        super().__init__(policy, env, dataset, _init_setup_model=_init_setup_model, **kwargs)

    def _returns_to_go_gamma(self) -> float | None:
        """The buffers keep each row's return-to-go at the model's discount: the bound."""
        return self.gamma

    def _policy_values(self, q_policy: th.Tensor, batch: OfflineSamples) -> tuple[th.Tensor, dict[str, th.Tensor]]:
        """Cal-QL's one change to CQL: ``Q_i(s, a_pi) <- max(Q_i(s, a_pi), G(s))`` (``-inf``, no bound, for an
        online row whose episode is still open), and the fraction of the values it raised."""
        assert batch.returns_to_go is not None, "the buffers keep the returns-to-go of a CalQL (_returns_to_go_gamma)"
        bound = batch.returns_to_go.reshape(1, 1, -1).to(q_policy.dtype)
        bounded = q_policy if self.calql_bound_next_actions else q_policy[:, : self.cql_n_actions]
        logged = {"train/calql_bound_rate": (bounded.detach() < bound).float().mean()}
        raised = th.maximum(bounded, bound)
        if self.calql_bound_next_actions:
            return raised, logged
        return th.cat([raised, q_policy[:, self.cql_n_actions :]], dim=1), logged
