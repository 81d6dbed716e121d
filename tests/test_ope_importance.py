"""Importance sampling and doubly robust: exact where the theory says so, on a one-step bandit with known
probabilities and on the linear-quadratic task, whose Q-function is known in closed form."""

from __future__ import annotations

import itertools

import gymnasium as gym
import linear_quadratic as lq
import numpy as np
import pytest
from stable_baselines3 import PPO
from test_ope import GAMMA, linear_policy

from sb3_bcql import CQL
from sb3_bcql.common.data import load_transitions
from sb3_bcql.datasets import record_dataset
from sb3_bcql.evaluation.ope import FQE, importance_estimate, select_policy
from sb3_bcql.evaluation.ope.importance import doubly_robust, per_decision_importance_sampling

#: a two-armed bandit: the behaviour's and the evaluated policy's probabilities of each arm, and its rewards
MU, PI, REWARDS = np.array([0.7, 0.3]), np.array([0.2, 0.8]), np.array([1.0, 3.0])
GAIN = -0.6


def bandit(arms: np.ndarray, **kwargs) -> tuple[float, float, float]:
    """The estimate of one-step episodes that pulled ``arms``."""
    log_ratios = np.log(PI[arms] / MU[arms])
    return per_decision_importance_sampling(REWARDS[arms], log_ratios, np.arange(len(arms)), GAMMA, **kwargs)


def test_importance_sampling_is_exact_in_expectation_on_a_one_step_bandit():
    truth = float(PI @ REWARDS)  # 2.6, against the behaviour's 1.6
    expected = {True: 0.0, False: 0.0}
    for arms in itertools.product([0, 1], repeat=4):  # every dataset of 4 episodes, with its probability
        arms = np.array(arms)
        for weighted in expected:
            expected[weighted] += np.prod(MU[arms]) * bandit(arms, weighted=weighted)[0]
    assert expected[False] == pytest.approx(truth, abs=1e-12)
    assert abs(expected[True] - truth) > 0.05  # the weighted form is biased on few episodes ...
    arms = np.random.default_rng(0).choice(2, size=100_000, p=MU)
    value, ess, clipped = bandit(arms)
    assert value == pytest.approx(truth, abs=0.02)  # ... and consistent (its std here is 0.005)
    second_moment = float(MU @ (PI / MU) ** 2)  # E_mu[w^2] = 2.19: the sample is worth n / 2.19 episodes
    assert ess / len(arms) == pytest.approx(1 / second_moment, rel=0.02) and clipped == 0.0
    _, _, clipped = bandit(arms, max_weight=2.0)  # the second arm's weight, 8/3, is clipped
    assert clipped == pytest.approx(float(np.mean(arms == 1)))


@pytest.fixture(scope="module")
def lq_on_policy(minari_root):
    """1000 steps of ``a = -0.6 s`` (deterministic) on the linear-quadratic task: 20 episodes of 50 steps."""
    lq.register()
    policy = linear_policy(GAIN)
    return record_dataset(policy, lq.ENV_ID, 1000, "test/lq/on-policy-v0", deterministic=True, seed=0, progress=False)


def exact_q(states: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """``Q(s, a) = r(s, a) + gamma V(s')`` of ``a = -0.6 s``, with ``V(s) = -P s^2``."""
    p = -3.0 * lq.initial_value(GAIN, GAMMA)
    return -(lq.Q * states**2 + lq.RHO * actions**2) - GAMMA * p * (lq.A * states + lq.B * actions) ** 2


def test_doubly_robust_is_the_direct_estimate_when_the_weights_are_all_one(lq_on_policy):
    data = load_transitions(lq_on_policy)
    states = data.observations[data.obs_index, 0].astype(np.float64)
    actions, rewards, starts = (
        data.actions[:, 0].astype(np.float64),
        data.rewards.astype(np.float64),
        data.episode_starts,
    )
    last = np.append(starts[1:], data.n_steps) - 1
    after = data.observations[data.obs_index[last] + 1, 0].astype(np.float64)
    q, v = exact_q(states, actions), exact_q(states, GAIN * states)
    final = exact_q(after, GAIN * after)
    direct = float(np.mean(v[starts]))  # the direct estimate: V at the data's initial states
    ones = np.zeros(data.n_steps)  # log-ratios of 0: every weight 1
    value, ess, clipped = doubly_robust(rewards, ones, starts, q, v, final, GAMMA)
    assert value == pytest.approx(direct, rel=1e-5)
    assert ess == pytest.approx(len(starts)) and clipped == 0.0
    # with the weights right, a wrong Q still gives the policy's value (the "doubly" of doubly robust) ...
    assert doubly_robust(rewards, ones, starts, 2 * q, 2 * v, 2 * final, GAMMA)[0] == pytest.approx(direct, rel=1e-4)
    # ... and Q = 0 is weighted importance sampling
    wis = per_decision_importance_sampling(rewards, ones, starts, GAMMA)[0]
    zeros = np.zeros(data.n_steps)
    assert doubly_robust(rewards, ones, starts, zeros, zeros, np.zeros(len(starts)), GAMMA)[0] == pytest.approx(wis)
    assert wis == pytest.approx(direct, rel=1e-4)  # on-policy, importance sampling is the Monte-Carlo return


def test_a_policy_valued_against_itself_gets_the_datas_value_from_every_episode(pendulum_random, lq_on_policy):
    squashed = CQL("MlpPolicy", None, dataset=pendulum_random, seed=0)  # SAC's squashed Gaussian actor
    gaussian = PPO("MlpPolicy", gym.make(lq.ENV_ID), seed=0)  # PPO's Gaussian, in the env's units
    for model, dataset in ((squashed, pendulum_random), (gaussian, lq_on_policy)):
        estimate = importance_estimate(model, dataset, behaviour=model, gamma=GAMMA)
        assert estimate.initial_value == pytest.approx(estimate.data_value, rel=1e-9)
        assert estimate.effective_sample_size == pytest.approx(estimate.n_episodes)
        assert "weighted importance sampling" in str(estimate)


def test_importance_methods_refuse_what_they_cannot_value_before_any_fit(lq_on_policy, pendulum_random):
    with pytest.raises(TypeError, match="acts deterministically and has none"):
        importance_estimate(linear_policy(GAIN), lq_on_policy)
    with pytest.raises(TypeError, match="Candidate 'linear'.*acts deterministically.*Nothing was fitted"):
        select_policy({"linear": linear_policy(GAIN)}, lq_on_policy, 10, method="wis")
    model = CQL("MlpPolicy", None, dataset=pendulum_random, seed=0)
    with pytest.raises(ValueError, match="give `fqe=`"):
        importance_estimate(model, pendulum_random, "dr")
    with pytest.raises(ValueError, match="values the deterministic policy"):
        importance_estimate(model, pendulum_random, "dr", fqe=FQE(model, pendulum_random))
    scaled = FQE(model, pendulum_random, deterministic=False, reward_scale=2.0)
    with pytest.raises(ValueError, match="the same `reward_scale` and `reward_bias`"):
        importance_estimate(model, pendulum_random, "dr", fqe=scaled)
    with pytest.raises(ValueError, match="`method` must be one of 'fqe', 'wis', 'dr'"):
        select_policy([model], pendulum_random, 10, method="magic")
    with pytest.raises(ValueError, match="the ensemble and its lower bound are FQE's"):
        select_policy([model], pendulum_random, 10, method="wis", ensemble_size=3)


def test_select_policy_ranks_by_importance_sampling_and_doubly_robust(pendulum_random):
    candidates = {
        name: CQL("MlpPolicy", None, dataset=pendulum_random, seed=seed) for name, seed in (("a", 0), ("b", 1))
    }
    for method in ("wis", "dr"):
        ranked = select_policy(candidates, pendulum_random, 200, method=method, behaviour_steps=200, gamma=GAMMA)
        assert sorted(ranked.names) == ["a", "b"]
        assert ranked[0].value >= ranked[1].value
        assert all(entry.importance.method == method for entry in ranked)
        assert (ranked[0].estimate is None) == (method == "wis")  # doubly robust keeps its FQE's estimate
        assert "effective sample size" in ranked.to_markdown()
