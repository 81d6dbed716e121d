"""Fitted Q evaluation (FQE): the value of a policy estimated from a dataset alone, no simulator asked.

Le, Voloshin and Yue (ICML 2019) fit ``Q^pi`` by fitted Q iteration: regress ``Q(s, a)`` on the Bellman target
of the evaluated policy, ``r + gamma (1 - d) Q'(s', pi(s'))``, with a target network ``Q'``. The policy's value
is then ``Q^pi(s_0, pi(s_0))`` at the data's initial states. Paine et al. (2020) use it to choose among offline
policies and their hyperparameters; Fu et al. (ICLR 2021) found it the estimator that holds up best.
"""

from __future__ import annotations

import dataclasses
import math
import os
import pathlib
from typing import Annotated, Any, ClassVar, TypeVar

import numpy as np
import torch as th
import torch.nn.functional as F
from gymnasium import spaces
from sb3_contrib import QRDQN
from stable_baselines3 import A2C, DDPG, DQN, PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule
from stable_baselines3.common.utils import ConstantSchedule, polyak_update, update_learning_rate

from sb3_bcql.common.buffers import OfflineSamples, scale_actions
from sb3_bcql.common.data import (
    DatasetError,
    DatasetLike,
    TransitionArrays,
    refuse_mismatched_space,
    select_episodes,
)
from sb3_bcql.common.loading import load_model
from sb3_bcql.common.offline import OfflineAlgorithm
from sb3_bcql.common.policies import constructor_arguments
from sb3_bcql.common.settings import Flag, Number, PositiveInt, check_own_settings
from sb3_bcql.common.validation import check_integer, check_number
from sb3_bcql.evaluation.ope.policies import FQEPolicy

SelfFQE = TypeVar("SelfFQE", bound="FQE")

#: SB3's algorithms whose saved models FQE (and ``select_policy``) load from a path, beside this package's
SB3_ALGORITHMS: tuple[type[BaseAlgorithm], ...] = (SAC, TD3, DDPG, PPO, A2C, DQN, QRDQN)
#: rows per forward pass when the estimate runs the networks over the whole dataset
ESTIMATE_BATCH_ROWS = 65536


@dataclasses.dataclass
class FQEEstimate:
    """What :meth:`FQE.estimate` measured; ``print()`` gives it readably.

    :param initial_value: ``mean_i Q^pi(s_0^i, pi(s_0^i))`` over the dataset's episode starts: the policy's
        expected discounted return from the data's initial states, in the units of the (scaled) rewards
    :param initial_value_std: the standard deviation of that mean over bootstrap resamples of the episodes (the
        spread that the choice of start states gives; the fit itself is not repeated)
    :param bellman_error: the mean squared TD error ``(Q(s, a) - r - gamma (1 - d) Q(s', pi(s')))^2`` on the
        held-out episodes (``None`` when none are held out)
    :param soft_opc: d3rlpy's SoftOPC: the mean ``Q^pi(s, a)`` over the steps of the episodes whose return
        reaches ``return_threshold``, minus its mean over all steps (higher: ``Q^pi`` ranks the good data higher)
    :param return_threshold: the episode return that counts as a success for ``soft_opc``
    :param data_value: the mean discounted return of the dataset's episodes from their first step (the
        behaviour policy's value as the data shows it; a truncated episode counts only its recorded steps)
    :param n_episodes: episodes whose starts were averaged
    :param n_held_out: episodes held out of the fit, on which ``bellman_error`` is measured
    :param gamma: the discount of every value above
    :param value_range: the values a policy can have given the data's rewards, ``[min(0, r_min), max(0, r_max)] /
        (1 - gamma)``: an estimate outside it is the fit diverging (the policy acts where the data never went)
    """

    initial_value: float
    initial_value_std: float
    bellman_error: float | None
    soft_opc: float | None
    return_threshold: float | None
    data_value: float
    n_episodes: int
    n_held_out: int
    gamma: float
    value_range: tuple[float, float] = (-math.inf, math.inf)

    @property
    def in_range(self) -> bool:
        """Whether ``initial_value`` is one a policy can have on this data (see ``value_range``)."""
        low, high = self.value_range
        return bool(low <= self.initial_value <= high)

    def __str__(self) -> str:
        bellman = "n/a (no held-out episodes)" if self.bellman_error is None else f"{self.bellman_error:.4g}"
        soft_opc = "n/a" if self.soft_opc is None else f"{self.soft_opc:.4g} (success: return >= "
        if self.soft_opc is not None:
            soft_opc += f"{self.return_threshold:.4g})"
        return "\n".join(
            [
                f"FQE estimate (discounted, gamma {self.gamma:g}):",
                f"  initial value   {self.initial_value:.4g} +/- {self.initial_value_std:.2g} "
                f"(bootstrap std over {self.n_episodes} episode starts)",
                f"  data's value    {self.data_value:.4g} (the dataset's own discounted return from its starts)",
                f"  Bellman error   {bellman} on {self.n_held_out} held-out episodes",
                f"  SoftOPC         {soft_opc}",
                *(
                    []
                    if self.in_range
                    else [f"  out of range: every value a policy can have on this data is in {self.value_range}"]
                ),
            ]
        )


@dataclasses.dataclass
class _EstimationData:
    """What :meth:`FQE.estimate` reads of the dataset (raw observations; actions scaled to ``[-1, 1]``)."""

    initial_observations: np.ndarray
    observations: np.ndarray
    actions: np.ndarray
    step_episode_returns: np.ndarray
    episode_returns: np.ndarray
    discounted_returns: np.ndarray
    held_out: TransitionArrays | None
    held_out_actions: np.ndarray | None


class FQE(OfflineAlgorithm):
    """Fitted Q evaluation of a fixed policy on a Minari dataset, as an SB3 algorithm.

    ``learn(n)`` runs ``n`` gradient steps of fitted Q iteration; :meth:`estimate` gives the policy's value at
    the data's initial states with its spread, the Bellman error on held-out episodes and SoftOPC. The buffer,
    the observation normalisation, callbacks, logger, progress bar and ``save()`` / ``load()`` are the offline
    algorithms'. A saved FQE holds the evaluated policy's weights, so ``load()`` gives back the same estimator.

    What it estimates is the discounted value of the policy (``gamma``), in the units of the dataset's rewards,
    not its normalised episode return. It is reliable where the policy's actions stay within the data's
    support; a policy that acts far from the data is valued by extrapolation.

    :param policy: the evaluated policy: an SB3 model (CQL, BCQL, SAC, TD3, ...), its ``policy``, or the path of
        a saved model of SB3 or of this package. Its spaces must be the dataset's
    :param dataset: a Minari dataset id, a dataset folder or a ``MinariDataset`` (``None`` only when loading)
    :param env: an env with the dataset's spaces (never stepped; ``None``: the dataset's spaces)
    :param deterministic: evaluate the policy's deterministic action (its mean); ``False``: its sampled action
    :param held_out_fraction: the fraction of the dataset's episodes (chosen with ``seed``) held out of the fit,
        on which the Bellman error is measured; ``0``: fit on every episode
    :param bootstrap: fit on a bootstrap resample of the fitted episodes (as many, drawn with replacement with
        ``seed``) instead of on each once, and average the value over a resample of the episode starts: one
        draw of the estimator's sampling distribution, as the members of an ensemble (:class:`~sb3_bcql.
        evaluation.ope.ensemble.FQEEnsemble`) are, whose spread is the estimate's uncertainty
    :param clip_target: clip the Bellman target to the values a policy can have given the data's rewards
        (``value_range`` of :class:`FQEEstimate`): extrapolation at actions the data never took cannot diverge
    :param target_update_interval: update the target Q-network every this many gradient steps. Each update is
        one more backup of the reward: ``n`` steps back it up ``n / target_update_interval`` times, and a value of
        horizon ``1 / (1 - gamma)`` needs several horizons of backups (too few leave it under-estimated)
    :param tau: the target update's coefficient (``1``: a copy, as fitted Q iteration; below: Polyak averaging)
    :param learning_rate: learning rate of the Q-network (a constant or a schedule of the remaining progress). A
        fit that has not converged leaves the values of the states and actions the data covers least near the
        network's initial 0, which, where every reward is negative, is the best value there is (see the OPE guide)
    :param batch_size: minibatch size of each gradient step
    :param gamma: discount factor of the estimated value
    :param normalize_observations: normalise the Q-network's inputs with the dataset's mean and std (the
        evaluated policy still sees raw observations, through its own normaliser where it has one)
    :param reward_scale: the value is estimated for the rewards ``reward * reward_scale + reward_bias``
    :param reward_bias: see ``reward_scale``
    :param clip_actions: see :class:`~sb3_bcql.common.offline.OfflineAlgorithm`
    :param download: fetch a dataset id that is not on disk from the Minari hub (needs a network)
    :param finite_check_freq: see :class:`~sb3_bcql.common.offline.OfflineAlgorithm`
    :param policy_kwargs: arguments of :class:`~sb3_bcql.evaluation.ope.policies.FQEPolicy` (``net_arch``,
        ``n_critics``, ``activation_fn``, ``optimizer_class``, ``optimizer_kwargs``)
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param verbose: 0 no output, 1 info messages, 2 debug messages
    :param seed: seed of the Q-network's initialisation, the batches, the held-out split and sampled actions
    :param device: device on which the code should run (``"auto"``: CUDA if available)
    :param _init_setup_model: whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"FQEPolicy": FQEPolicy}
    action_space_kinds: ClassVar[tuple[type[spaces.Space], ...]] = (spaces.Box, spaces.Discrete)
    _file_marker: ClassVar[str | tuple[str, ...] | None] = "held_out_fraction"
    _saved_state_dicts: ClassVar[tuple[str, ...]] = ("policy", "policy.q_net.optimizer")
    _unsaved: ClassVar[tuple[str, ...]] = (*OfflineAlgorithm._unsaved, "_estimation_data", "_evaluated_source")
    policy: FQEPolicy

    def __init__(
        self,
        policy: BaseAlgorithm | BasePolicy | str | os.PathLike | type[FQEPolicy],
        dataset: DatasetLike | None = None,
        *,
        env: GymEnv | str | None = None,
        deterministic: Flag = True,
        held_out_fraction: Annotated[float, Number(low=0.0, high=1.0, high_open=True)] = 0.1,
        bootstrap: Flag = False,
        clip_target: Flag = True,
        target_update_interval: PositiveInt = 10,
        tau: float = 1.0,
        learning_rate: float | Schedule = 1e-3,
        batch_size: int = 256,
        gamma: float = 0.99,
        normalize_observations: bool = True,
        reward_scale: float = 1.0,
        reward_bias: float = 0.0,
        clip_actions: bool = False,
        download: bool = False,
        finite_check_freq: int | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        check_own_settings(FQE, locals())  # each against the range its annotation declares
        evaluated = None if isinstance(policy, type) and issubclass(policy, FQEPolicy) else evaluated_policy(policy)
        super().__init__(FQEPolicy, env, dataset, **{**self.base_arguments(locals()), "_init_setup_model": False})
        self.deterministic = deterministic
        self.held_out_fraction = held_out_fraction
        self.bootstrap = bootstrap
        self.clip_target = clip_target
        self.value_range: tuple[float, float] = (-math.inf, math.inf)
        self.target_update_interval = target_update_interval
        self._evaluated_source = evaluated
        self._estimation_data: _EstimationData | None = None
        if evaluated is not None:
            refuse_mismatched_space(
                self.observation_space,
                self.action_space,
                evaluated,
                "The evaluated policy's {space} space is {theirs}, but the dataset's is {ours}: FQE values a "
                "policy on the data of its own task. Give a policy trained on this dataset's env.",
            )
            self.policy_kwargs.update(evaluated_class=type(evaluated), evaluated_kwargs=_rebuild_arguments(evaluated))
        if _init_setup_model:
            self._setup_model()

    @classmethod
    def check_settings(cls, policy: Any = FQEPolicy, **settings: Any) -> None:
        """Run the constructor's checks of ``settings`` without building anything (see
        :meth:`OfflineAlgorithm.check_settings <sb3_bcql.common.offline.OfflineAlgorithm.check_settings>`)."""
        cls(FQEPolicy, None, _init_setup_model=False, **settings)

    def _setup_model(self) -> None:
        super()._setup_model()
        if self._evaluated_source is not None:
            self.policy.evaluated.load_state_dict(self._evaluated_source.state_dict())
            self._evaluated_source = None  # copied: the FQE does not follow later changes of the model
        self._setup_finite_check([self.policy.q_net.optimizer])

    def set_evaluated_policy(self, policy: BaseAlgorithm | BasePolicy) -> None:
        """Evaluate the current weights of ``policy`` (of the same class and architecture as the evaluated one)
        from here on, keeping the Q-network fitted so far as the starting point (a warm start)."""
        source = evaluated_policy(policy)
        shapes = {name: value.shape for name, value in source.state_dict().items()}
        ours = {name: value.shape for name, value in self.policy.evaluated.state_dict().items()}
        if type(source) is not type(self.policy.evaluated) or shapes != ours:
            raise ValueError(
                f"This FQE evaluates a {type(self.policy.evaluated).__name__} of one architecture; a "
                f"{type(source).__name__} of another cannot take its place. Build a new FQE for it."
            )
        self.policy.evaluated.load_state_dict(source.state_dict())

    # ------------------------------------------------------------------ the dataset
    def _read_transitions(self, dataset: Any) -> TransitionArrays:
        """The transitions to fit on (all but the held-out episodes); what ``estimate()`` needs is kept aside."""
        transitions = super()._read_transitions(dataset)
        n_episodes = len(transitions.episode_starts)
        n_held_out = max(1, round(self.held_out_fraction * n_episodes)) if self.held_out_fraction > 0 else 0
        if self.held_out_fraction > 0 and n_held_out >= n_episodes:
            raise DatasetError(
                f"held_out_fraction={self.held_out_fraction} of {n_episodes} episodes holds out {n_held_out}: FQE "
                "needs at least one episode to fit on and one to hold out. Use a larger dataset, another "
                "fraction, or held_out_fraction=0."
            )
        rng = np.random.default_rng(self.seed)
        order = rng.permutation(n_episodes)
        fitted, held_out = np.sort(order[n_held_out:]), np.sort(order[:n_held_out])
        starts = np.arange(n_episodes)  # the episodes whose first state the value is averaged over
        if self.bootstrap:  # as many episodes, drawn with replacement, for the fit and for the starts
            fitted = np.sort(rng.choice(fitted, size=len(fitted), replace=True))
            starts = np.sort(rng.integers(0, n_episodes, size=n_episodes))
        held = select_episodes(transitions, held_out) if n_held_out else None
        rewards = transitions.rewards.astype(np.float64) * self.reward_scale + self.reward_bias
        self._estimation_data = self._estimation_arrays(transitions, rewards, held, starts)
        if self.gamma < 1:  # every value is a discounted sum of the data's rewards, 0 after a terminal state
            horizon = 1.0 / (1.0 - self.gamma)
            self.value_range = (float(min(0.0, rewards.min()) * horizon), float(max(0.0, rewards.max()) * horizon))
        return transitions if held is None and not self.bootstrap else select_episodes(transitions, fitted)

    def _estimation_arrays(
        self, transitions: TransitionArrays, rewards: np.ndarray, held: TransitionArrays | None, starts: np.ndarray
    ) -> _EstimationData:
        """``rewards``: the transitions' rewards as trained on (scaled and shifted); ``starts``: the episodes
        whose first states the value is averaged over."""
        ends = np.append(transitions.episode_starts[1:], transitions.n_steps)
        returns = np.add.reduceat(rewards, transitions.episode_starts)
        discounted = np.array(
            [np.sum(rewards[s:e] * self.gamma ** np.arange(e - s)) for s, e in zip(transitions.episode_starts, ends)]
        )
        lengths = ends - transitions.episode_starts
        return _EstimationData(
            initial_observations=transitions.observations[transitions.obs_index[transitions.episode_starts[starts]]],
            observations=transitions.observations[transitions.obs_index],
            actions=self._stored_actions(transitions.actions),
            step_episode_returns=np.repeat(returns, lengths),
            episode_returns=returns,
            discounted_returns=discounted,
            held_out=held,
            held_out_actions=None if held is None else self._stored_actions(held.actions),
        )

    def _stored_actions(self, actions: np.ndarray, rows: int | None = None) -> np.ndarray:
        """``rows`` actions (default: ``len(actions)``) in the env's units as the Q-networks take them: scaled to
        ``[-1, 1]`` (Box), indices ``(rows, 1)`` (Discrete)."""
        rows = len(actions) if rows is None else rows
        if isinstance(self.action_space, spaces.Discrete):
            return np.asarray(actions).astype(np.int64).reshape(rows, 1)
        return scale_actions(np.asarray(actions, dtype=np.float32).reshape(rows, -1).copy(), self.action_space)

    # ------------------------------------------------------------------ the fit
    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        self.policy.set_training_mode(True)
        learning_rate = self.lr_schedule(self._current_progress_remaining)
        update_learning_rate(self.policy.q_net.optimizer, learning_rate)
        self.logger.record("train/learning_rate", learning_rate)
        for _ in range(gradient_steps):
            self._update(self._sample_batch(batch_size))

    def _update(self, batch: OfflineSamples) -> None:
        """One step of fitted Q iteration on ``batch``."""
        with th.no_grad():
            next_actions = self.policy.evaluated_actions(batch.next_observations, self.deterministic)
            next_q = self.policy.q_value(batch.next_observations, next_actions, target=True)
            # the evaluated policy's Bellman target: y = r + gamma * (1 - d) * Q'(s', pi(s'))
            target = batch.rewards + (1 - batch.dones) * self.gamma * next_q
            if self.clip_target:  # within the values a policy can have on this data
                target = target.clamp(*self.value_range)
        # L_Q = 1/2 sum_i E[(Q_i(s, a) - y)^2], each Q-network regressed on the same target
        q_values = self.policy.q_estimates(batch.observations, batch.actions)
        q_loss = 0.5 * sum(F.mse_loss(q, target) for q in q_values)
        assert isinstance(q_loss, th.Tensor)
        self._check_finite(q_loss=q_loss)
        self._optimize(self.policy.q_net.optimizer, q_loss)
        self._n_updates += 1
        if self._n_updates % self.target_update_interval == 0:
            polyak_update(self.policy.q_net.parameters(), self.policy.q_net_target.parameters(), self.tau)
        self._accumulate({"train/q_loss": q_loss, "train/q_value": q_values[0], "train/q_target": target})

    # ------------------------------------------------------------------ the estimate
    def q_values(self, observations: np.ndarray, actions: np.ndarray | None = None) -> np.ndarray:
        """``Q^pi(s, a)`` for raw observations and actions in the env's units (``None``: the evaluated
        policy's actions, so ``Q^pi(s, pi(s))``: the state values), ``(n,)``."""
        obs = np.asarray(observations, dtype=np.float32).reshape(-1, *self.observation_space.shape)
        return self._q_values(obs, None if actions is None else self._stored_actions(actions, len(obs)))

    def _q_values(self, observations: np.ndarray, scaled_actions: np.ndarray | None) -> np.ndarray:
        """``Q^pi`` of raw observations and scaled actions (``None``: the policy's), in batches."""
        self.policy.set_training_mode(False)
        values = []
        with th.no_grad():
            for start in range(0, len(observations), ESTIMATE_BATCH_ROWS):
                raw = th.as_tensor(observations[start : start + ESTIMATE_BATCH_ROWS], device=self.device)
                obs = self.obs_normalizer(raw)
                if scaled_actions is None:
                    act = self.policy.evaluated_actions(obs, self.deterministic)
                else:
                    act = th.as_tensor(scaled_actions[start : start + ESTIMATE_BATCH_ROWS], device=self.device)
                values.append(self.policy.q_value(obs, act).squeeze(1).cpu().numpy())
        return np.concatenate(values).astype(np.float64) if values else np.zeros(0)

    def estimate(self, return_threshold: float | None = None, n_bootstrap: int = 1000) -> FQEEstimate:
        """The policy's estimated value and the measures of how far to trust it (see :class:`FQEEstimate`).

        :param return_threshold: the episode return that counts as a success for SoftOPC (default: the median
            return of the dataset's episodes)
        :param n_bootstrap: bootstrap resamples of the episodes for ``initial_value_std``
        """
        check_integer("n_bootstrap", n_bootstrap)
        if return_threshold is not None:
            check_number("return_threshold", return_threshold)
        data = self._estimation_data
        if data is None:
            raise DatasetError(
                f"This FQE has no dataset to estimate on (a loaded one keeps only the id, {self.dataset_id!r}). "
                "Attach it with `fqe.set_dataset(...)` or `FQE.load(path, dataset=...)`."
            )
        initial = self._q_values(data.initial_observations, None)
        rng = np.random.default_rng(self.seed)
        resampled = initial[rng.integers(0, len(initial), size=(n_bootstrap, len(initial)))].mean(axis=1)
        threshold = float(np.median(data.episode_returns)) if return_threshold is None else float(return_threshold)
        success = data.step_episode_returns >= threshold
        soft_opc = None
        if success.any():
            q_data = self._q_values(data.observations, data.actions)
            soft_opc = float(q_data[success].mean() - q_data.mean())
        return FQEEstimate(
            initial_value=float(initial.mean()),
            initial_value_std=float(resampled.std()),
            bellman_error=None if data.held_out is None else self._bellman_error(data),
            soft_opc=soft_opc,
            return_threshold=threshold if soft_opc is not None else None,
            data_value=float(data.discounted_returns.mean()),
            n_episodes=len(initial),
            n_held_out=0 if data.held_out is None else len(data.held_out.episode_starts),
            gamma=float(self.gamma),
            value_range=self.value_range,
        )

    def _bellman_error(self, data: _EstimationData) -> float:
        held = data.held_out
        assert held is not None and data.held_out_actions is not None
        q = self._q_values(held.observations[held.obs_index], data.held_out_actions)
        next_v = self._q_values(held.observations[held.obs_index + 1], None)
        rewards = held.rewards.astype(np.float64) * self.reward_scale + self.reward_bias
        target = rewards + (1.0 - held.terminations) * self.gamma * next_v
        return float(np.mean((q - target) ** 2))


def evaluated_policy(policy: Any) -> BasePolicy:
    """The SB3 policy of a model, a policy, or a saved model's path."""
    if isinstance(policy, (str, os.PathLike)):
        from sb3_bcql.registry import algorithm_classes

        # this package's algorithms, then SB3's
        policy = load_model(pathlib.Path(policy), [*algorithm_classes(), *SB3_ALGORITHMS])
    if isinstance(policy, BaseAlgorithm):
        policy = policy.policy
    if not isinstance(policy, BasePolicy):
        raise TypeError(
            f"FQE evaluates an SB3 model, its policy or the path of a saved model, not {type(policy).__name__}."
        )
    return policy


def _rebuild_arguments(policy: BasePolicy) -> dict[str, Any]:
    """What rebuilds ``policy`` after its spaces: its constructor's arguments, a constant learning-rate schedule
    where it takes one (SB3's policies do; it only sets up their optimisers)."""
    kwargs = constructor_arguments(policy)
    if "lr_schedule" in policy._get_constructor_parameters():
        kwargs["lr_schedule"] = ConstantSchedule(0.0)
    return kwargs
