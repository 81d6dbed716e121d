"""Conservative Q-Learning for discrete actions (Kumar et al., 2020), on SB3's DQN and sb3-contrib's QR-DQN."""

from __future__ import annotations

from typing import Annotated, Any, ClassVar

import torch as th
from sb3_contrib.common.utils import quantile_huber_loss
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
from sb3_bcql.common.settings import Flag, NonNegative, Number, PositiveInt, check_own_settings
from sb3_bcql.discrete_cql.policies import DiscreteQPolicy, QuantileQPolicy


class DiscreteCQL(DiscreteOfflineAlgorithm):
    """Conservative Q-Learning for Discrete actions: SB3's DQN with the CQL(H) penalty in its loss.

    Paper: https://arxiv.org/abs/2006.04779 (Sec. 3.2, Eq. 4; the discrete form of Appendix F). Each gradient step on
    a batch of ``(s, a, r, s', done)``:

    - TD error (DQN): ``L_TD = E[huber(Q(s, a) - y)]``, ``y = r + gamma (1 - done) Q'(s', a*)``, with
      ``a* = argmax_a' Q(s', a')`` (double DQN, ``double_q=True``) or ``argmax_a' Q'(s', a')`` (DQN);
      with the QR-DQN policy (``"QRMlpPolicy"``) the quantile Huber loss of QR-DQN between the quantiles of
      ``Z(s, a)`` and ``r + gamma (1 - done) Z'(s', a*)``, ``a*`` greedy on the quantiles' mean;
    - conservative penalty (Eq. 4): ``L_CQL = alpha E[log sum_a exp Q(s, a) - Q(s, a_data)]``, with ``Q`` the mean of
      the quantiles for QR-DQN (the paper's Atari variant);
    - one Adam step of ``L_TD + L_CQL``, gradients clipped to ``max_grad_norm`` (DQN's);
    - every ``target_update_interval`` steps the target follows, ``Q' <- tau Q + (1 - tau) Q'`` (``tau=1``: a copy).

    ``done`` is the termination flag only. The defaults are d3rlpy's DiscreteCQL (its Atari settings: lr 6.25e-5,
    batch 32, a target copied every 8000 steps, ``alpha`` 1); classic-control tasks want a larger learning rate and
    a shorter interval (``zoo_hyperparams/discretecql.yml``).

    :param policy: the policy model to use: ``"MlpPolicy"`` (SB3's DQN Q-network,
        :class:`~sb3_bcql.discrete_cql.policies.DiscreteQPolicy`), ``"QRMlpPolicy"`` (QR-DQN's quantile network,
        :class:`~sb3_bcql.discrete_cql.policies.QuantileQPolicy`), or a subclass of either
    :param env: the env to evaluate on / check the dataset against (Gym env, id, VecEnv), or ``None`` to take the
        spaces from the dataset
    :param dataset: the offline dataset (Discrete actions): a Minari id, a dataset folder or a ``MinariDataset``
    :param download: fetch a dataset id that is not on disk from the Minari hub (needs a network)
    :param learning_rate: learning rate of the Q-network (a constant or a schedule of the remaining progress)
    :param batch_size: minibatch size of each gradient step
    :param tau: the target's update coefficient at each of its updates (1: a copy)
    :param gamma: discount factor
    :param alpha: weight of the conservative penalty (CQL's alpha; 0: double DQN, or QR-DQN, on the data)
    :param target_update_interval: update the target network every this many gradient steps
    :param double_q: pick the next action with the online network and value it with the target (double DQN);
        ``False``: both with the target (DQN)
    :param max_grad_norm: the gradients are clipped to this norm before each step (SB3's DQN: 10)
    :param normalize_observations: normalise observations with the dataset's mean and std; saved with the policy
        and applied in ``predict()``
    :param reward_scale: rewards are trained on as ``reward * reward_scale + reward_bias``
    :param reward_bias: see ``reward_scale``
    :param finite_check_freq: check every ``finite_check_freq`` steps that the losses are finite (see
        :class:`~sb3_bcql.common.offline.OfflineAlgorithm`)
    :param policy_kwargs: arguments of the policy (``net_arch``, ``n_quantiles`` for QR-DQN, ...)
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param verbose: 0 no output, 1 info messages, 2 debug messages
    :param seed: seed of the pseudo random generators
    :param device: device (cpu, cuda, ...) on which the code should be run
    :param _init_setup_model: whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": DiscreteQPolicy,
        "QRMlpPolicy": QuantileQPolicy,
    }
    _file_marker: ClassVar[str | tuple[str, ...] | None] = ("alpha", "double_q")
    _saved_state_dicts: ClassVar[tuple[str, ...]] = ("policy", "policy.optimizer")
    _unsaved: ClassVar[tuple[str, ...]] = (
        *DiscreteOfflineAlgorithm._unsaved,
        "online_net",
        "target_net",
        "batch_norm_stats",
    )
    policy: DiscreteQPolicy | QuantileQPolicy

    def __init__(
        self,
        policy: str | type[DiscreteQPolicy] | type[QuantileQPolicy],
        env: GymEnv | str | None,
        dataset: DatasetLike | None = None,
        *,
        download: bool = False,
        learning_rate: float | Schedule = 6.25e-5,
        batch_size: int = 32,
        tau: float = 1.0,
        gamma: float = 0.99,
        alpha: NonNegative = 1.0,
        target_update_interval: PositiveInt = 8000,
        double_q: Flag = True,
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
        check_own_settings(DiscreteCQL, locals())  # each against the range its annotation declares
        super().__init__(policy, env, dataset, **self.base_arguments(locals()))
        self.alpha = alpha
        self.target_update_interval = target_update_interval
        self.double_q = double_q
        self.max_grad_norm = max_grad_norm
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        super()._setup_model()
        online = self.policy.quantile_net if isinstance(self.policy, QuantileQPolicy) else self.policy.q_net
        target = (
            self.policy.quantile_net_target if isinstance(self.policy, QuantileQPolicy) else self.policy.q_net_target
        )
        self.online_net, self.target_net = online, target
        self.batch_norm_stats = batch_norm_pairs(online, target)

    @th.no_grad()
    def _next_action(self, next_obs: th.Tensor) -> th.Tensor:
        """``a*``, ``(B, 1)``: greedy on the online network (double DQN) or on the target."""
        if self.double_q:
            return greedy_next_action(self.policy.q_values(next_obs))
        if isinstance(self.policy, QuantileQPolicy):
            return greedy_next_action(self.policy.target_quantiles(next_obs).mean(dim=1))
        return greedy_next_action(self.policy.target_q_values(next_obs))

    def _td_loss(self, batch: OfflineSamples) -> tuple[th.Tensor, th.Tensor]:
        """DQN's Huber TD error, or QR-DQN's quantile Huber loss, and ``Q(s, .)`` (``(B, n_actions)``, for the
        penalty)."""
        obs, actions = batch.observations, batch.actions.long()
        next_action = self._next_action(batch.next_observations)
        if isinstance(self.policy, QuantileQPolicy):
            n_quantiles = self.policy.n_quantiles
            with th.no_grad():
                next_z = self.policy.target_quantiles(batch.next_observations)  # (B, N, A)
                next_z = next_z.gather(2, next_action[:, None, :].expand(-1, n_quantiles, 1)).squeeze(2)
                target = bellman_target(batch.rewards, batch.dones, next_z, self.gamma)  # (B, N)
            z = self.policy.quantiles(obs)  # (B, N, A)
            z_data = z.gather(2, actions[:, None, :].expand(-1, n_quantiles, 1)).squeeze(2)
            return quantile_huber_loss(z_data, target, sum_over_quantiles=True), z.mean(dim=1)
        with th.no_grad():
            next_q = self.policy.target_q_values(batch.next_observations).gather(1, next_action)
            target = bellman_target(batch.rewards, batch.dones, next_q, self.gamma)  # (B, 1)
        q = self.policy.q_values(obs)
        return F.smooth_l1_loss(q.gather(1, actions), target), q

    def conservative_penalty(self, q_values: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """Eq. 4's ``E[log sum_a exp Q(s, a) - Q(s, a_data)]`` of ``q_values`` ``(B, n_actions)`` and the data's
        ``actions`` ``(B, 1)`` (not yet weighted by ``alpha``)."""
        return (th.logsumexp(q_values, dim=1) - q_values.gather(1, actions.long()).squeeze(1)).mean()

    def _update(self, batch: OfflineSamples) -> dict[str, th.Tensor]:
        """One gradient step of DiscreteCQL on ``batch``; the target every ``target_update_interval`` steps. Returns
        the step's losses and statistics (on the device: the base logs their means)."""
        # TD error: E[huber(Q(s, a) - y)], y = r + gamma (1 - done) Q'(s', a*)  (QR-DQN: the quantile Huber loss)
        td_loss, q_values = self._td_loss(batch)
        # conservative penalty (Eq. 4): alpha E[log sum_a exp Q(s, a) - Q(s, a_data)]
        penalty = self.conservative_penalty(q_values, batch.actions)
        loss = td_loss + self.alpha * penalty
        self._check_finite(loss=loss)
        grad_norm = clip_and_step(self.policy.optimizer, loss, self.online_net.parameters(), self.max_grad_norm)
        self._n_updates += 1
        update_target(
            self.online_net, self.target_net, self.tau, self._n_updates, self.target_update_interval,
            self.batch_norm_stats,
        )  # fmt: skip
        q_data = q_values.detach().gather(1, batch.actions.long())
        return {
            "train/loss": loss.detach(),
            "train/td_loss": td_loss.detach(),
            "train/cql_loss": penalty.detach(),
            "train/q_data": q_data.mean(),
            "train/q_max": q_values.detach().max(dim=1).values.mean(),
            "train/grad_norm": grad_norm.detach(),
        }
