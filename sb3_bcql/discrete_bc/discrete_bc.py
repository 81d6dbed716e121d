"""Behaviour cloning for discrete actions: a classifier of the data's actions, the baseline offline RL must beat."""

from __future__ import annotations

from typing import Any, ClassVar

import torch as th
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule
from torch.nn import functional as F

from sb3_bcql.common.buffers import OfflineSamples
from sb3_bcql.common.data import DatasetLike
from sb3_bcql.common.discrete import DiscreteOfflineAlgorithm
from sb3_bcql.common.settings import NonNegative, check_own_settings
from sb3_bcql.discrete_bc.policies import CategoricalPolicy


class DiscreteBC(DiscreteOfflineAlgorithm):
    """Behaviour cloning for Discrete actions: maximum likelihood of the data's actions under a categorical policy.

    Each gradient step on a batch of ``(s, a)``: ``L = E[-log pi(a|s)] + w E[l(s)^2]``, ``pi = softmax(l)``,
    ``w = logit_penalty`` (d3rlpy's DiscreteBC has the same term, its ``beta``, 0.5 by default; 0 here keeps the
    plain likelihood). Rewards are not used: it imitates the data, good and bad alike, which is what the offline
    algorithms are measured against. ``predict(deterministic=True)`` is the most likely action.

    :param policy: the policy model to use (``"MlpPolicy"`` or a
        :class:`~sb3_bcql.discrete_bc.policies.CategoricalPolicy` subclass)
    :param env: the env to evaluate on / check the dataset against (Gym env, id, VecEnv), or ``None`` to take the
        spaces from the dataset
    :param dataset: the offline dataset (Discrete actions): a Minari id, a dataset folder or a ``MinariDataset``
    :param download: fetch a dataset id that is not on disk from the Minari hub (needs a network)
    :param learning_rate: learning rate (a constant or a schedule of the remaining progress)
    :param batch_size: minibatch size of each gradient step
    :param logit_penalty: weight of the squared logits in the loss
    :param normalize_observations: normalise observations with the dataset's mean and std; saved with the policy
        and applied in ``predict()``
    :param finite_check_freq: check every ``finite_check_freq`` steps that the loss is finite (see
        :class:`~sb3_bcql.common.offline.OfflineAlgorithm`)
    :param policy_kwargs: arguments of the policy (``net_arch``, ...)
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param verbose: 0 no output, 1 info messages, 2 debug messages
    :param seed: seed of the pseudo random generators
    :param device: device (cpu, cuda, ...) on which the code should be run
    :param _init_setup_model: whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": CategoricalPolicy}
    _file_marker: ClassVar[str | tuple[str, ...] | None] = "logit_penalty"
    _saved_state_dicts: ClassVar[tuple[str, ...]] = ("policy", "policy.optimizer")
    policy: CategoricalPolicy

    def __init__(
        self,
        policy: str | type[CategoricalPolicy],
        env: GymEnv | str | None,
        dataset: DatasetLike | None = None,
        *,
        download: bool = False,
        learning_rate: float | Schedule = 1e-3,
        batch_size: int = 256,
        logit_penalty: NonNegative = 0.0,
        normalize_observations: bool = True,
        finite_check_freq: int | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        check_own_settings(DiscreteBC, locals())  # each against the range its annotation declares
        super().__init__(policy, env, dataset, **self.base_arguments(locals()))
        self.logit_penalty = logit_penalty
        if _init_setup_model:
            self._setup_model()

    def _update(self, batch: OfflineSamples) -> dict[str, th.Tensor]:
        """One gradient step of behaviour cloning on ``batch``; returns the loss and the accuracy on the batch."""
        actions = batch.actions.long().squeeze(1)
        # maximum likelihood: E[-log pi(a|s)] + w E[l(s)^2]
        logits = self.policy.logits(batch.observations)
        nll = F.cross_entropy(logits, actions)
        loss = nll + self.logit_penalty * logits.pow(2).mean()
        self._check_finite(bc_loss=loss)
        self._optimize(self.policy.optimizer, loss)
        self._n_updates += 1
        accuracy = (logits.detach().argmax(dim=1) == actions).float().mean()
        return {"train/bc_loss": loss.detach(), "train/nll": nll.detach(), "train/accuracy": accuracy}
