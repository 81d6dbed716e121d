"""A model-based estimate of a policy's value: an ensemble of learned dynamics and reward models, rolled out from the
data's initial states.

The Deep OPE benchmark (Fu et al., ICLR 2021) found model-based estimates, beside FQE, the strongest family on
continuous control. :class:`DynamicsEnsemble` fits ``n_models`` networks, each from ``(s, a)`` to the change of
state, the reward and the chance that the episode ends there, on its own bootstrap resample of the transitions
(inputs and targets standardised by the data's statistics). :func:`model_based_estimate` rolls the evaluated
policy's deterministic actions through each member from every initial state of the data, for a horizon at which
``gamma^t`` falls under ``1e-3`` (the discounted value FQE estimates: time limits are not part of it), a rollout
ending where its member's terminal classifier gives an end more likely than not; next states and rewards are kept
within the data's range (a margin of 10 % of it beyond), so that a member far from the data cannot run away. The
estimate is the members' mean, their spread its uncertainty, and ``initial_value - z * spread`` its lower bound, as
for :class:`~sb3_bcql.evaluation.ope.ensemble.FQEEnsemble`.
"""

from __future__ import annotations

import dataclasses
import math
from statistics import NormalDist
from typing import Any

import numpy as np
import torch as th
import torch.nn.functional as F
from gymnasium import spaces
from stable_baselines3.common.utils import get_device
from torch import nn

from sb3_bcql.common.buffers import scale_actions
from sb3_bcql.common.data import DatasetLike, load_transitions, resolve_dataset
from sb3_bcql.common.validation import check_integer, check_number
from sb3_bcql.evaluation.ope.fqe import evaluated_policy

#: beyond the data's range of each state coordinate and of the rewards, the share of that range a rollout may reach
RANGE_MARGIN = 0.1
#: the rollouts' horizon makes ``gamma ** horizon`` fall under this
TAIL_WEIGHT = 1e-3


class EnsembleLinear(nn.Module):
    """``n`` independent linear layers applied at once: input ``(n, batch, in)``, output ``(n, batch, out)``."""

    def __init__(self, n: int, in_features: int, out_features: int, generator: th.Generator):
        super().__init__()
        bound = 1.0 / math.sqrt(in_features)  # nn.Linear's initialisation, drawn from the ensemble's generator
        self.weight = nn.Parameter((th.rand(n, in_features, out_features, generator=generator) * 2 - 1) * bound)
        self.bias = nn.Parameter((th.rand(n, 1, out_features, generator=generator) * 2 - 1) * bound)

    def forward(self, x: th.Tensor) -> th.Tensor:
        return th.baddbmm(self.bias, x, self.weight)


@dataclasses.dataclass
class ModelBasedEstimate:
    """What :func:`model_based_estimate` measured.

    :param initial_value: the members' mean estimate of the discounted value from the data's initial states
    :param initial_value_std: the members' spread (standard deviation) of it
    :param lower_bound: ``initial_value - z * initial_value_std``, ``z`` the standard normal quantile of
        ``confidence``
    :param confidence: the one-sided confidence of ``lower_bound``
    :param members: each member's own estimate
    :param horizon: steps of each rollout
    :param model_error: the ensemble's mean squared error on held-out episodes' transitions, in standardised units
        (state change and reward; about 1 is no better than predicting the mean)
    :param data_value: the mean discounted return of the dataset's episodes
    :param gamma: the discount
    """

    initial_value: float
    initial_value_std: float
    lower_bound: float
    confidence: float
    members: list[float]
    horizon: int
    model_error: float
    data_value: float
    gamma: float

    def __str__(self) -> str:
        return (
            f"model-based estimate (discounted, gamma {self.gamma:g}, {len(self.members)} models, {self.horizon} "
            f"steps): initial value {self.initial_value:.4g} ± {self.initial_value_std:.3g} (lower bound "
            f"{self.lower_bound:.4g} at {self.confidence:.0%}; data's own {self.data_value:.4g}); held-out model error "
            f"{self.model_error:.3g}"
        )


class DynamicsEnsemble:
    """``n_models`` learned models of a dataset's dynamics, rewards and terminations (see the module's docstring).

    :param dataset: a Minari id, a dataset's path or a ``MinariDataset`` (Box observations; Box or Discrete actions)
    :param n_models: members of the ensemble, each on its own bootstrap resample of the transitions
    :param net_arch: hidden layers of each member
    :param learning_rate: Adam's learning rate
    :param batch_size: transitions per member per gradient step
    :param holdout: the share of the episodes held out of every member's fit, to measure ``model_error``
    :param seed: seeds the initialisation, the resamples, the held-out episodes and the batches
    :param device: where the networks train
    """

    def __init__(
        self,
        dataset: DatasetLike,
        n_models: int = 5,
        net_arch: tuple[int, ...] = (200, 200, 200),
        learning_rate: float = 1e-3,
        batch_size: int = 256,
        holdout: float = 0.1,
        seed: int = 0,
        device: th.device | str = "cpu",
    ):
        check_integer("n_models", n_models)
        check_integer("batch_size", batch_size)
        check_number("learning_rate", learning_rate, low=0.0, low_open=True)
        check_number("holdout", holdout, low=0.0, high=0.5, high_open=True)
        self.dataset = resolve_dataset(dataset)
        if not isinstance(self.dataset.observation_space, spaces.Box):
            raise TypeError(
                f"A model-based estimate learns a Box observation space's dynamics; dataset '{self.dataset.id}' has "
                f"{self.dataset.observation_space}."
            )
        self.action_space = self.dataset.action_space
        self.n_models, self.batch_size, self.seed = n_models, batch_size, seed
        self.device = get_device(device)
        self.generator = th.Generator().manual_seed(seed)
        data = load_transitions(self.dataset)
        self.data = data
        obs = data.observations[data.obs_index].astype(np.float32)
        delta = data.observations[data.obs_index + 1].astype(np.float32) - obs
        self.obs_mean, self.obs_std = obs.mean(0), obs.std(0) + 1e-6
        self.delta_mean, self.delta_std = delta.mean(0), delta.std(0) + 1e-6
        rewards = data.rewards.astype(np.float32)
        self.reward_mean, self.reward_std = float(rewards.mean()), float(rewards.std()) + 1e-6
        every = data.observations.astype(np.float32)
        span = every.max(0) - every.min(0)
        self.obs_low, self.obs_high = every.min(0) - RANGE_MARGIN * span, every.max(0) + RANGE_MARGIN * span
        reward_span = float(rewards.max() - rewards.min())
        self.reward_low = float(rewards.min()) - RANGE_MARGIN * reward_span
        self.reward_high = float(rewards.max()) + RANGE_MARGIN * reward_span
        inputs = np.concatenate([(obs - self.obs_mean) / self.obs_std, self._action_features(data.actions)], axis=1)
        targets = np.concatenate(
            [(delta - self.delta_mean) / self.delta_std, ((rewards - self.reward_mean) / self.reward_std)[:, None]],
            axis=1,
        )
        episodes = len(data.episode_starts)
        order = th.randperm(episodes, generator=self.generator).numpy()
        held = set(order[: int(round(holdout * episodes))].tolist()) if episodes > 1 else set()
        episode_of = np.repeat(np.arange(episodes), data.episode_lengths)
        held_out = np.isin(episode_of, list(held))
        self._inputs = th.as_tensor(inputs, device=self.device)
        self._targets = th.as_tensor(targets, device=self.device)
        self._terminals = th.as_tensor(data.terminations, device=self.device)
        self._train = th.as_tensor(np.flatnonzero(~held_out), device=self.device)
        self._held = th.as_tensor(np.flatnonzero(held_out), device=self.device)
        # each member's bootstrap resample of the training transitions
        n_train = len(self._train)
        self._resamples = self._train[th.randint(n_train, (n_models, n_train), generator=self.generator)]
        width = [inputs.shape[1], *net_arch, targets.shape[1] + 1]  # the state change, the reward, a terminal logit
        layers: list[nn.Module] = []
        for i, (fan_in, fan_out) in enumerate(zip(width[:-1], width[1:])):
            layers.append(EnsembleLinear(n_models, fan_in, fan_out, self.generator))
            if i < len(width) - 2:
                layers.append(nn.SiLU())
        self.net = nn.Sequential(*layers).to(self.device)
        self.optimizer = th.optim.Adam(self.net.parameters(), lr=learning_rate)
        self.n_updates = 0
        self._error: tuple[int, float] | None = None  # (n_updates, model_error) of the last measurement

    def _action_features(self, actions: np.ndarray) -> np.ndarray:
        """Actions as the networks read them: a Box's scaled to ``[-1, 1]``, a Discrete's one-hot."""
        if isinstance(self.action_space, spaces.Discrete):
            return np.eye(int(self.action_space.n), dtype=np.float32)[np.asarray(actions).reshape(-1).astype(int)]
        flat = np.asarray(actions, dtype=np.float32).reshape(len(actions), -1).copy()
        return scale_actions(flat, self.action_space)

    def _loss(self, rows: th.Tensor) -> th.Tensor:
        """Mean squared error of the state change and reward, plus the terminal's cross-entropy, of each member
        on its own ``rows`` (``(n_models, batch)`` transition indices)."""
        out = self.net(self._inputs[rows])
        regression = F.mse_loss(out[..., :-1], self._targets[rows])
        terminal = F.binary_cross_entropy_with_logits(out[..., -1], self._terminals[rows])
        return regression + terminal

    def learn(self, n_steps: int) -> DynamicsEnsemble:
        """``n_steps`` gradient steps of every member, each on batches of its own resample."""
        check_integer("n_steps", n_steps)
        n_train = self._resamples.shape[1]
        members = th.arange(self.n_models, device=self.device)[:, None]
        for _ in range(n_steps):
            picks = th.randint(n_train, (self.n_models, self.batch_size), generator=self.generator).to(self.device)
            loss = self._loss(self._resamples[members, picks])
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            self.n_updates += 1
        return self

    def model_error(self) -> float:
        """The members' mean squared error of the standardised state change and reward on the held-out episodes
        (on the training transitions where none are held out); measured once per fit, however many policies ask."""
        if self._error is None or self._error[0] != self.n_updates:
            rows = self._held if len(self._held) else self._train
            with th.no_grad():
                out = self.net(self._inputs[rows].expand(self.n_models, -1, -1))
                error = float(F.mse_loss(out[..., :-1], self._targets[rows].expand(self.n_models, -1, -1)))
            self._error = (self.n_updates, error)
        return self._error[1]

    def step(self, observations: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Each member's prediction for its own batch: ``observations`` ``(n_models, batch, *obs_shape)`` and
        ``actions`` ``(n_models, batch, ...)`` in the env's units give the next observations, the rewards and the
        chances that the episode ends there, the states and rewards clipped to the data's range (see
        :data:`RANGE_MARGIN`)."""
        n, batch = observations.shape[:2]
        features = self._action_features(actions.reshape(n * batch, *actions.shape[2:])).reshape(n, batch, -1)
        inputs = np.concatenate([(observations - self.obs_mean) / self.obs_std, features], axis=2)
        with th.no_grad():
            out = self.net(th.as_tensor(inputs, dtype=th.float32, device=self.device)).cpu().numpy()
        delta = out[..., :-2] * self.delta_std + self.delta_mean
        next_obs = np.clip(observations + delta, self.obs_low, self.obs_high)
        rewards = np.clip(out[..., -2] * self.reward_std + self.reward_mean, self.reward_low, self.reward_high)
        return next_obs.astype(np.float32), rewards, 1.0 / (1.0 + np.exp(-out[..., -1]))


def model_based_estimate(
    policy: Any,
    dataset: DatasetLike | DynamicsEnsemble,
    gamma: float = 0.99,
    n_models: int = 5,
    n_steps: int = 5000,
    horizon: int | None = None,
    confidence: float = 0.9,
    seed: int = 0,
    **ensemble_kwargs: Any,
) -> ModelBasedEstimate:
    """The value of ``policy``'s deterministic actions, by rollouts through a :class:`DynamicsEnsemble` from the
    data's initial states (see the module's docstring).

    :param policy: a model, a policy or the path of a saved model
    :param dataset: the data (a :class:`DynamicsEnsemble` fitted on it is used as it is: fit once, value many)
    :param gamma: the discount
    :param n_models: members of the ensemble fitted here
    :param n_steps: gradient steps of the ensemble fitted here
    :param horizon: steps of each rollout (default: where ``gamma ** t`` falls under :data:`TAIL_WEIGHT`)
    :param confidence: the one-sided confidence of the lower bound
    :param seed: the ensemble's seed
    :param ensemble_kwargs: further settings of the :class:`DynamicsEnsemble`
    """
    check_number("gamma", gamma, low=0.0, high=1.0, high_open=True)
    check_number("confidence", confidence, low=0.5, high=1.0, low_open=True, high_open=True)
    if isinstance(dataset, DynamicsEnsemble):
        models = dataset
    else:
        models = DynamicsEnsemble(dataset, n_models=n_models, seed=seed, **ensemble_kwargs).learn(n_steps)
    evaluated = evaluated_policy(policy)
    if horizon is None:
        horizon = max(1, math.ceil(math.log(TAIL_WEIGHT) / math.log(gamma))) if gamma > 0 else 1
    check_integer("horizon", horizon)
    data = models.data
    starts = data.observations[data.obs_index[data.episode_starts]].astype(np.float32)
    obs = np.broadcast_to(starts, (models.n_models, *starts.shape)).copy()
    alive = np.ones(obs.shape[:2], dtype=bool)
    values = np.zeros(obs.shape[:2])
    for t in range(horizon):
        flat = obs.reshape(-1, *obs.shape[2:])
        actions, _ = evaluated.predict(flat, deterministic=True)
        actions = np.asarray(actions).reshape(*obs.shape[:2], *np.shape(actions)[1:])
        obs, rewards, ends = models.step(obs, actions)
        values += gamma**t * alive * rewards
        alive &= ends < 0.5  # a classifier's decision: small chances summed over a long horizon would end rollouts
        # of data with no terminal state at all
        if not alive.any():
            break
    members = values.mean(axis=1)
    mean, spread = float(members.mean()), float(members.std(ddof=1)) if len(members) > 1 else 0.0
    data_value = float(data.discounted_episode_returns(gamma).mean())
    z = NormalDist().inv_cdf(confidence)
    return ModelBasedEstimate(
        initial_value=mean,
        initial_value_std=spread,
        lower_bound=mean - z * spread,
        confidence=confidence,
        members=[float(v) for v in members],
        horizon=horizon,
        model_error=models.model_error(),
        data_value=data_value,
        gamma=gamma,
    )
