"""Batch-Constrained deep Q-learning for discrete actions (Fujimoto, Conti, Ghavamzadeh and Pineau, 2019)."""

from __future__ import annotations

from typing import Annotated, Any, ClassVar

import torch as th
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule
from torch.nn import functional as F

from sb3_bcql.common.buffers import OfflineSamples
from sb3_bcql.common.data import DatasetLike
from sb3_bcql.common.discrete import (
    DiscreteOfflineAlgorithm,
    batch_norm_pairs,
    bellman_target,
    clip_and_step,
    greedy_next_action,
    update_target,
)
from sb3_bcql.common.settings import NonNegative, Number, PositiveInt, check_own_settings
from sb3_bcql.discrete_bcq.policies import DiscreteBCQPolicy


class DiscreteBCQ(DiscreteOfflineAlgorithm):
    """Discrete BCQ: DQN whose actions, in its target and when it acts, are restricted to those the data makes
    likely enough.

    Paper: https://arxiv.org/abs/1910.01708 (Sec. 4). Each gradient step on a batch of ``(s, a, r, s', done)``:

    - imitation: ``L_G = E[-log G(a|s)] + w E[l(s)^2]``, ``G = softmax(l)`` a classifier of the data's actions,
      ``w = imitation_logit_penalty`` (the authors' code: 0.01);
    - restricted target: ``y = r + gamma (1 - done) Q'(s', a*)``, ``a* = argmax_{a': G(a'|s') / max_b G(b|s') >
      bcq_threshold} Q(s', a')``;
    - TD error: ``L_Q = E[huber(Q(s, a) - y)]``;
    - one Adam step of ``L_Q + L_G`` (both networks), gradients clipped to ``max_grad_norm``; every
      ``target_update_interval`` steps ``Q' <- tau Q + (1 - tau) Q'``.

    ``predict()`` acts with the same restriction. ``bcq_threshold=0`` is double DQN on the data, ``1`` imitation
    of the most likely action. The defaults are d3rlpy's DiscreteBCQ (its Atari settings: lr 6.25e-5, batch 32, a
    target copied every 8000 steps, threshold 0.3); the authors' settings for other tasks (lr 3e-4, batch 64, a
    target that follows at ``tau=0.005`` every step) are one line of ``zoo_hyperparams/discretebcq.yml`` away.

    :param policy: the policy model to use (``"MlpPolicy"`` or a
        :class:`~sb3_bcql.discrete_bcq.policies.DiscreteBCQPolicy` subclass)
    :param env: the env to evaluate on / check the dataset against (Gym env, id, VecEnv), or ``None`` to take the
        spaces from the dataset
    :param dataset: the offline dataset (Discrete actions): a Minari id, a dataset folder or a ``MinariDataset``
    :param download: fetch a dataset id that is not on disk from the Minari hub (needs a network)
    :param learning_rate: learning rate of both networks (a constant or a schedule of the remaining progress)
    :param batch_size: minibatch size of each gradient step
    :param tau: the target's update coefficient at each of its updates (1: a copy)
    :param gamma: discount factor
    :param bcq_threshold: BCQ's tau: an action is taken only where ``G(a|s) / max_b G(b|s)`` exceeds it
    :param imitation_logit_penalty: weight of the squared logits in the imitation loss
    :param target_update_interval: update the target network every this many gradient steps
    :param max_grad_norm: the gradients are clipped to this norm before each step (SB3's DQN: 10)
    :param normalize_observations: normalise observations with the dataset's mean and std; saved with the policy
        and applied in ``predict()``
    :param reward_scale: rewards are trained on as ``reward * reward_scale + reward_bias``
    :param reward_bias: see ``reward_scale``
    :param finite_check_freq: check every ``finite_check_freq`` steps that the losses are finite (see
        :class:`~sb3_bcql.common.offline.OfflineAlgorithm`)
    :param policy_kwargs: arguments of the policy (``net_arch``, ...: both networks have it)
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param verbose: 0 no output, 1 info messages, 2 debug messages
    :param seed: seed of the pseudo random generators
    :param device: device (cpu, cuda, ...) on which the code should be run
    :param _init_setup_model: whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": DiscreteBCQPolicy}
    _file_marker: ClassVar[str | tuple[str, ...] | None] = "bcq_threshold"
    _saved_state_dicts: ClassVar[tuple[str, ...]] = ("policy", "policy.optimizer")
    _unsaved: ClassVar[tuple[str, ...]] = (*DiscreteOfflineAlgorithm._unsaved, "batch_norm_stats")
    policy: DiscreteBCQPolicy

    def __init__(
        self,
        policy: str | type[DiscreteBCQPolicy],
        env: GymEnv | str | None,
        dataset: DatasetLike | None = None,
        *,
        download: bool = False,
        learning_rate: float | Schedule = 6.25e-5,
        batch_size: int = 32,
        tau: float = 1.0,
        gamma: float = 0.99,
        bcq_threshold: Annotated[float, Number(low=0.0, high=1.0)] = 0.3,
        imitation_logit_penalty: NonNegative = 0.01,
        target_update_interval: PositiveInt = 8000,
        max_grad_norm: Annotated[float, Number(low=0.0, low_open=True, allow_infinite=True)] = 10.0,
        normalize_observations: bool = False,
        reward_scale: float = 1.0,
        reward_bias: float = 0.0,
        finite_check_freq: int | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        check_own_settings(DiscreteBCQ, locals())  # each against the range its annotation declares
        super().__init__(policy, env, dataset, **self.base_arguments(locals()))
        self.bcq_threshold = bcq_threshold
        self.imitation_logit_penalty = imitation_logit_penalty
        self.target_update_interval = target_update_interval
        self.max_grad_norm = max_grad_norm
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        super()._setup_model()
        self.policy.threshold = self.bcq_threshold  # how the policy acts, saved with the model as this setting
        self.batch_norm_stats = batch_norm_pairs(self.policy.q_net, self.policy.q_net_target)

    def _update(self, batch: OfflineSamples) -> dict[str, th.Tensor]:
        """One gradient step of discrete BCQ on ``batch``; the target every ``target_update_interval`` steps.
        Returns the step's losses and statistics (on the device: the base logs their means)."""
        obs, actions, next_obs = batch.observations, batch.actions.long(), batch.next_observations

        # restricted target: y = r + gamma (1 - done) Q'(s', a*), a* the greedy action among the allowed ones
        with th.no_grad():
            allowed = self.policy.allowed_actions(next_obs)
            next_action = greedy_next_action(self.policy.q_values(next_obs), allowed)
            next_q = self.policy.target_q_values(next_obs).gather(1, next_action)
            target = bellman_target(batch.rewards, batch.dones, next_q, self.gamma)

        # TD error: E[huber(Q(s, a) - y)]
        q_values = self.policy.q_values(obs)
        q_loss = F.smooth_l1_loss(q_values.gather(1, actions), target)
        # imitation: E[-log G(a|s)] + w E[l(s)^2]
        logits = self.policy.imitation_logits(obs)
        imitation_loss = (
            F.cross_entropy(logits, actions.squeeze(1)) + self.imitation_logit_penalty * logits.pow(2).mean()
        )
        loss = q_loss + imitation_loss
        self._check_finite(loss=loss)
        grad_norm = clip_and_step(self.policy.optimizer, loss, self.policy.parameters(), self.max_grad_norm)
        self._n_updates += 1
        update_target(
            self.policy.q_net, self.policy.q_net_target, self.tau, self._n_updates, self.target_update_interval,
            self.batch_norm_stats,
        )  # fmt: skip
        return {
            "train/loss": loss.detach(),
            "train/q_loss": q_loss.detach(),
            "train/imitation_loss": imitation_loss.detach(),
            "train/allowed_actions": allowed.float().sum(dim=1).mean(),
            "train/q_data": q_values.detach().gather(1, actions).mean(),
            "train/grad_norm": grad_norm.detach(),
        }
