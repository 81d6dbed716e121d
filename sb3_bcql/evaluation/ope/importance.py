"""Importance-sampling estimates of a policy's value: per-decision weighted importance sampling and doubly robust.

Both reweight what the dataset recorded by how much likelier the evaluated policy ``pi`` makes each recorded
action than the behaviour policy ``mu`` that took it: ``rho_t = pi(a_t|s_t) / mu(a_t|s_t)`` and, along an
episode, ``w_t = rho_0 ... rho_t``. Per-decision importance sampling (Precup et al. 2000) weights the reward of
step ``t`` by ``w_t``; its weighted form divides by the mean weight of step ``t`` over the episodes (biased, of
far lower variance). Doubly robust (Jiang and Li 2016; Thomas and Brunskill 2016) adds a fitted ``Q^pi`` as a
control variate: ``sum_t gamma^t [w_t (r_t - Q(s_t, a_t)) + w_{t-1} V(s_t)]``, unbiased where either the
weights or ``Q`` are right.

They need densities: ``pi`` must be a stochastic policy with one (SAC's and this package's squashed Gaussian
actors, PPO's and A2C's Gaussian), and what they estimate is the value of that stochastic policy, not of its
deterministic mean action. ``mu`` is the dataset's behaviour policy, fitted by maximum likelihood where it is not
given. Over long episodes the product of ratios degenerates (a few episodes carry all the weight): the
``effective_sample_size`` of the episodes' weights says how many episodes the estimate rests on.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.distributions import SquashedDiagGaussianDistribution
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy

from sb3_bcql.common.behaviour_cloning import train_bc
from sb3_bcql.common.buffers import scale_actions
from sb3_bcql.common.data import DatasetError, DatasetLike, load_transitions, refuse_mismatched_space, resolve_dataset
from sb3_bcql.common.policies import NormalizedObservationMixin
from sb3_bcql.common.rng import preserved_rng
from sb3_bcql.common.validation import check_integer, check_number
from sb3_bcql.evaluation.ope.fqe import ESTIMATE_BATCH_ROWS, FQE, evaluated_policy
from sb3_bcql.registry import algorithm

#: what :func:`importance_estimate` computes
METHODS = ("wis", "is", "dr")
#: actions at the bounds of ``[-1, 1]`` are moved this far inside, where the squashed Gaussian has a density
SQUASH_EPSILON = 1e-6


@dataclasses.dataclass
class ImportanceEstimate:
    """What :func:`importance_estimate` measured.

    :param initial_value: the estimated discounted value of the (stochastic) policy from the data's initial
        states, in the units of the (scaled) rewards
    :param method: ``"wis"`` (per-decision weighted importance sampling), ``"is"`` (its unweighted form) or
        ``"dr"`` (weighted doubly robust)
    :param effective_sample_size: ``(sum_i w_i)^2 / sum_i w_i^2`` of the episodes' final weights: how many
        episodes the estimate rests on (``n_episodes`` where ``pi`` is the behaviour policy; near 1 where one
        episode carries it all)
    :param n_episodes: the dataset's episodes
    :param clipped_fraction: the fraction of the steps whose weight reached ``max_weight`` and was clipped
    :param data_value: the mean discounted return of the dataset's episodes (the behaviour policy's value)
    :param gamma: the discount of both values
    """

    initial_value: float
    method: str
    effective_sample_size: float
    n_episodes: int
    clipped_fraction: float
    data_value: float
    gamma: float

    def __str__(self) -> str:
        names = {"wis": "weighted importance sampling", "is": "importance sampling", "dr": "doubly robust"}
        return (
            f"{names[self.method]} estimate (discounted, gamma {self.gamma:g}): initial value "
            f"{self.initial_value:.4g} (data's own {self.data_value:.4g}); effective sample size "
            f"{self.effective_sample_size:.1f} of {self.n_episodes} episodes, {self.clipped_fraction:.1%} of the "
            "weights clipped"
        )


# ---------------------------------------------------------------------- the estimators, on arrays
def episode_matrix(values: np.ndarray, episode_starts: np.ndarray) -> np.ndarray:
    """Per-step ``values`` as an ``(n_episodes, longest)`` array, each episode a row, zero after its end."""
    values = np.asarray(values, dtype=np.float64)
    ends = np.append(episode_starts[1:], len(values))
    lengths = ends - episode_starts
    matrix = np.zeros((len(episode_starts), int(lengths.max())))
    rows = np.repeat(np.arange(len(episode_starts)), lengths)
    columns = np.arange(len(values)) - np.repeat(episode_starts, lengths)
    matrix[rows, columns] = values
    return matrix


def _weights(log_ratios: np.ndarray, episode_starts: np.ndarray, max_weight: float | None) -> tuple[np.ndarray, float]:
    """The cumulative weights ``w_t = prod_{t' <= t} rho_t'`` of the steps' log-ratios, as an ``(n_episodes,
    longest)`` array (after an episode's end its weight stays), clipped at ``max_weight``, and the fraction of the
    recorded steps (not the padding after an end) whose weight was clipped."""
    log_weights = np.cumsum(episode_matrix(log_ratios, episode_starts), axis=1)
    limit = math.log(max_weight) if max_weight is not None else 700.0  # exp(700) is still finite
    lengths = np.append(episode_starts[1:], len(log_ratios)) - episode_starts
    recorded = np.arange(log_weights.shape[1]) < lengths[:, None]
    clipped = float(np.mean(log_weights[recorded] > limit))
    return np.exp(np.minimum(log_weights, limit)), clipped


def _normalised(weights: np.ndarray, weighted: bool) -> np.ndarray:
    """Each step's weights divided by their sum over the episodes (weighted) or by the episodes' number."""
    if not weighted:
        return weights / len(weights)
    return weights / weights.sum(axis=0, keepdims=True)


def _effective_sample_size(weights: np.ndarray) -> float:
    final = weights[:, -1]
    return float(final.sum() ** 2 / np.sum(final**2))


def per_decision_importance_sampling(
    rewards: np.ndarray,
    log_ratios: np.ndarray,
    episode_starts: np.ndarray,
    gamma: float,
    weighted: bool = True,
    max_weight: float | None = None,
) -> tuple[float, float, float]:
    """``sum_t gamma^t sum_i w_it r_it`` with ``w_it`` the cumulative ratios of episode ``i`` up to step ``t``,
    divided by ``n`` (``weighted=False``, unbiased) or by ``sum_i w_it`` (weighted).

    :param rewards: the steps' rewards, episodes one after another
    :param log_ratios: ``log pi(a_t|s_t) - log mu(a_t|s_t)`` of the same steps
    :param episode_starts: the first step of each episode
    :param max_weight: clip the cumulative weights at this (``None``: no clipping)
    :return: the estimate, the effective sample size of the episodes' weights, the fraction of clipped weights
    """
    weights, clipped = _weights(log_ratios, episode_starts, max_weight)
    reward_matrix = episode_matrix(rewards, episode_starts)
    discounts = gamma ** np.arange(reward_matrix.shape[1])
    value = float(np.sum(_normalised(weights, weighted) * reward_matrix * discounts))
    return value, _effective_sample_size(weights), clipped


def doubly_robust(
    rewards: np.ndarray,
    log_ratios: np.ndarray,
    episode_starts: np.ndarray,
    q_values: np.ndarray,
    state_values: np.ndarray,
    final_values: np.ndarray,
    gamma: float,
    weighted: bool = True,
    max_weight: float | None = None,
) -> tuple[float, float, float]:
    """``sum_t gamma^t sum_i [w_it (r_it - Q(s_it, a_it)) + w_i,t-1 V(s_it)]`` (``w_i,-1`` one), plus
    ``gamma^T_i w_iT V(s_i,T+1)`` for an episode cut by a time limit after step ``T_i``, with the weights
    normalised as in :func:`per_decision_importance_sampling`.

    With the weights all one (the evaluated policy is the behaviour policy) and an exact ``Q``, every term but
    ``V(s_0)`` cancels in expectation; with ``Q = 0`` it is weighted importance sampling.

    :param q_values: ``Q(s_t, a_t)`` of the recorded steps
    :param state_values: ``V(s_t) = E_{a ~ pi} Q(s_t, a)`` of the same steps
    :param final_values: per episode, ``V`` of the state after its last step (0 where that step ended it)
    :return: the estimate, the effective sample size of the episodes' weights, the fraction of clipped weights
    """
    weights, clipped = _weights(log_ratios, episode_starts, max_weight)
    normalised = _normalised(weights, weighted)
    previous = np.concatenate([np.full((len(weights), 1), 1.0 / len(weights)), normalised[:, :-1]], axis=1)
    rewards_m, q_m, v_m = (episode_matrix(x, episode_starts) for x in (rewards, q_values, state_values))
    discounts = gamma ** np.arange(rewards_m.shape[1])
    value = float(np.sum(discounts * (normalised * (rewards_m - q_m) + previous * v_m)))
    lengths = np.append(episode_starts[1:], len(rewards)) - episode_starts
    last = normalised[np.arange(len(weights)), lengths - 1]
    value += float(np.sum(gamma**lengths * last * np.asarray(final_values, dtype=np.float64)))
    return value, _effective_sample_size(weights), clipped


# ---------------------------------------------------------------------- densities
def action_log_prob(policy: BasePolicy, observations: th.Tensor, actions: np.ndarray, raw: np.ndarray) -> th.Tensor:
    """``log pi(a|s)`` of a stochastic SB3 policy: ``actions`` scaled to ``[-1, 1]`` for a squashed actor
    (SAC's, TD3's are deterministic), ``raw`` (the env's units) for an actor-critic policy (PPO, A2C).

    :raises TypeError: the policy has no density over actions (a deterministic actor)
    """
    actor = getattr(policy, "actor", None)
    distribution = getattr(actor, "action_dist", None)
    if actor is not None and isinstance(distribution, SquashedDiagGaussianDistribution):
        inside = th.as_tensor(actions, device=observations.device).clamp(-1 + SQUASH_EPSILON, 1 - SQUASH_EPSILON)
        mean, log_std, _ = actor.get_action_dist_params(observations)
        return distribution.proba_distribution(mean, log_std).log_prob(inside, th.atanh(inside))
    if isinstance(policy, ActorCriticPolicy):
        _, log_prob, _ = policy.evaluate_actions(observations, th.as_tensor(raw, device=observations.device))
        # the density of the same actions scaled to [-1, 1], as the squashed actors' (the Jacobian of the scaling)
        assert isinstance(policy.action_space, spaces.Box)
        half_widths = (policy.action_space.high - policy.action_space.low) / 2.0
        return log_prob + float(np.sum(np.log(half_widths)))
    raise TypeError(
        f"Importance sampling needs the density of the evaluated policy's actions; a {type(policy).__name__} "
        "acts deterministically and has none. Value it with FQE (method='fqe'), or give a stochastic policy "
        "(SAC, CQL, BCQL, PPO)."
    )


def check_density(policy: BasePolicy, dataset: Any) -> None:
    """Raise the ``TypeError`` of :func:`action_log_prob` where ``policy`` has no density over actions (tried
    on the first observation of ``dataset``'s space)."""
    observation = np.zeros((1, *dataset.observation_space.shape), dtype=np.float32)
    action = np.zeros((1, *dataset.action_space.shape), dtype=np.float32)
    _log_probs(policy, observation, action, action)


def fitted_behaviour(dataset: DatasetLike, n_steps: int, seed: int, download: bool = False) -> BasePolicy:
    """The dataset's behaviour policy as a tanh-squashed Gaussian, fitted by maximum likelihood to its actions
    for ``n_steps`` steps (:func:`~sb3_bcql.common.behaviour_cloning.train_bc`) on a CQL model's actor."""
    model = algorithm("CQL").load()("MlpPolicy", None, dataset=dataset, seed=seed, download=download)
    assert model.replay_buffer is not None
    return train_bc(model.policy, model.replay_buffer, n_steps, model.batch_size, seed, Logger(None, []))


def _log_probs(policy: BasePolicy, observations: np.ndarray, scaled: np.ndarray, raw: np.ndarray) -> np.ndarray:
    """``log pi(a|s)`` of the recorded steps, in batches of ``ESTIMATE_BATCH_ROWS``."""
    policy.set_training_mode(False)
    values = []
    with th.no_grad():
        for start in range(0, len(observations), ESTIMATE_BATCH_ROWS):
            rows = slice(start, start + ESTIMATE_BATCH_ROWS)
            obs = th.as_tensor(observations[rows], device=policy.device)
            if isinstance(policy, NormalizedObservationMixin):  # this package's policies normalise raw observations
                obs = policy.obs_normalizer(obs)
            values.append(action_log_prob(policy, obs, scaled[rows], raw[rows]).reshape(-1).cpu().numpy())
    return np.concatenate(values).astype(np.float64)


# ---------------------------------------------------------------------- the user's estimate
def importance_estimate(
    policy: Any,
    dataset: DatasetLike,
    method: str = "wis",
    *,
    behaviour: Any = None,
    fqe: FQE | None = None,
    gamma: float = 0.99,
    max_weight: float | None = 100.0,
    behaviour_steps: int = 5000,
    n_value_samples: int = 10,
    reward_scale: float = 1.0,
    reward_bias: float = 0.0,
    seed: int = 0,
    download: bool = False,
) -> ImportanceEstimate:
    """The value of a stochastic ``policy`` on ``dataset`` by importance sampling (see the module).

    :param policy: an SB3 model (SAC, CQL, BCQL, PPO, ...), its policy, or a saved model's path
    :param dataset: a Minari dataset id, a dataset folder or a ``MinariDataset``
    :param method: ``"wis"``: per-decision weighted importance sampling; ``"is"``: unweighted (unbiased, of
        high variance); ``"dr"``: weighted doubly robust, with ``fqe`` as its ``Q``
    :param behaviour: the policy that recorded the data (a stochastic model, policy or path); ``None``: fitted to
        the data by maximum likelihood (``behaviour_steps`` gradient steps)
    :param fqe: for ``"dr"``: a fitted :class:`~sb3_bcql.evaluation.ope.fqe.FQE` of ``policy`` with
        ``deterministic=False`` (it values the stochastic policy), on this dataset, with this ``gamma``
    :param gamma: the discount of the estimated value
    :param max_weight: clip the cumulative weights at this (``None``: no clipping; clipping trades a bias
        toward the data's value for a lower variance)
    :param behaviour_steps: gradient steps of the fitted behaviour policy
    :param n_value_samples: for ``"dr"``: actions of ``policy`` averaged for ``V(s) = E_{a ~ pi} Q(s, a)``
    :param reward_scale: the value is estimated for the rewards ``reward * reward_scale + reward_bias``
    :param reward_bias: see ``reward_scale``
    :param seed: the seed of the fitted behaviour policy and of the sampled actions
    :param download: fetch a dataset id that is not on disk from the Minari hub (needs a network)
    """
    if method not in METHODS:
        raise ValueError(f"`method` must be one of {', '.join(map(repr, METHODS))}, not {method!r}.")
    check_number("gamma", gamma, low=0.0, high=1.0, high_open=True)
    if max_weight is not None:
        check_number("max_weight", max_weight, low=1.0)
    check_integer("behaviour_steps", behaviour_steps)
    check_integer("n_value_samples", n_value_samples)
    check_number("reward_scale", reward_scale)
    check_number("reward_bias", reward_bias)
    if method == "dr":
        _check_fqe(fqe, gamma, reward_scale, reward_bias)
    resolved = resolve_dataset(dataset, download=download)
    if not isinstance(resolved.action_space, spaces.Box):
        raise DatasetError(
            f"Dataset '{resolved.id}' has the action space {resolved.action_space}; importance sampling here weighs "
            "Box actions by Gaussian densities. Value Discrete-action policies with FQE (method='fqe')."
        )
    evaluated = evaluated_policy(policy)
    given = None if behaviour is None else evaluated_policy(behaviour)
    for name, candidate in (("evaluated", evaluated), ("behaviour", given)):
        if candidate is not None:
            refuse_mismatched_space(
                resolved.observation_space,
                resolved.action_space,
                candidate,
                f"The {name} policy's {{space}} space is {{theirs}}, but dataset '{resolved.id}' has {{ours}}: "
                "importance sampling weighs the dataset's own actions. Give policies of its task.",
            )
    transitions = load_transitions(resolved)
    observations = transitions.observations[transitions.obs_index].astype(np.float32)
    raw = transitions.actions.astype(np.float32)
    scaled = scale_actions(raw.copy(), resolved.action_space)
    rewards = transitions.rewards.astype(np.float64) * reward_scale + reward_bias
    starts = transitions.episode_starts
    with preserved_rng():  # the sampled actions and the fitted behaviour leave the caller's streams untouched
        th.manual_seed(seed)
        log_pi = _log_probs(evaluated, observations, scaled, raw)  # refuses a deterministic policy before any fit
        mu = given if given is not None else fitted_behaviour(resolved, behaviour_steps, seed, download)
        log_ratios = log_pi - _log_probs(mu, observations, scaled, raw)
        if method == "dr":
            assert fqe is not None
            value, ess, clipped = _doubly_robust(fqe, transitions, observations, scaled, rewards, log_ratios,
                                                 gamma, max_weight, n_value_samples)  # fmt: skip
        else:
            value, ess, clipped = per_decision_importance_sampling(
                rewards, log_ratios, starts, gamma, weighted=method == "wis", max_weight=max_weight
            )
    reward_matrix = episode_matrix(rewards, starts)
    discounted = reward_matrix @ (gamma ** np.arange(reward_matrix.shape[1]))
    return ImportanceEstimate(value, method, ess, len(starts), clipped, float(discounted.mean()), float(gamma))


def _check_fqe(fqe: FQE | None, gamma: float, reward_scale: float, reward_bias: float) -> None:
    if not isinstance(fqe, FQE):
        raise ValueError(
            "method='dr' uses a fitted FQE of the policy as its Q: give `fqe=` (FQE(..., deterministic=False))."
        )
    if fqe.deterministic:
        raise ValueError(
            "The FQE of method='dr' values the deterministic policy, but importance sampling values the "
            "stochastic one: fit it with FQE(..., deterministic=False)."
        )
    if not math.isclose(fqe.gamma, gamma):
        raise ValueError(f"The FQE was fitted with gamma {fqe.gamma:g}, the estimate asks for {gamma:g}: use one.")
    if (fqe.reward_scale, fqe.reward_bias) != (reward_scale, reward_bias):
        raise ValueError(
            f"The FQE values the rewards scaled by {fqe.reward_scale:g} and shifted by {fqe.reward_bias:g}, the "
            f"estimate by {reward_scale:g} and {reward_bias:g}: give both the same `reward_scale` and `reward_bias`."
        )


def _doubly_robust(
    fqe: FQE,
    transitions: Any,
    observations: np.ndarray,
    scaled: np.ndarray,
    rewards: np.ndarray,
    log_ratios: np.ndarray,
    gamma: float,
    max_weight: float | None,
    n_value_samples: int,
) -> tuple[float, float, float]:
    starts = transitions.episode_starts
    q_data = fqe._q_values(observations, scaled)
    state_values = np.mean([fqe._q_values(observations, None) for _ in range(n_value_samples)], axis=0)
    lengths = np.append(starts[1:], transitions.n_steps) - starts
    last_steps = starts + lengths - 1
    after = transitions.observations[transitions.obs_index[last_steps] + 1].astype(np.float32)
    final = np.mean([fqe._q_values(after, None) for _ in range(n_value_samples)], axis=0)
    final = final * (1.0 - transitions.terminations[last_steps].astype(np.float64))
    return doubly_robust(rewards, log_ratios, starts, q_data, state_values, final, gamma, max_weight=max_weight)
