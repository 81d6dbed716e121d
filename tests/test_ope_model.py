"""The model-based estimate: learned dynamics rolled out from the data's starts give the closed-form value of the
linear-quadratic task, end rollouts where the data's episodes end (InvertedPendulum), and rank policies as their
returns do."""

from __future__ import annotations

import gymnasium as gym
import linear_quadratic as lq
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.policies import BasePolicy
from test_ope import GAMMA, linear_policy

from sb3_bcql.evaluation.ope import DynamicsEnsemble, model_based_estimate, select_policy

#: small members (a fit of 2000-3000 steps takes 1-2 s here)
MODEL = {"net_arch": (64, 64), "n_models": 4}


class ConstantPolicy(BasePolicy):
    """The same action at every state (InvertedPendulum's actions lie in ``[-3, 3]``)."""

    def __init__(self, observation_space, action_space, action: float = 0.0, **_):
        super().__init__(observation_space, action_space, squash_output=True)
        self.action = action

    def _get_constructor_parameters(self):
        return {**super()._get_constructor_parameters(), "action": self.action}

    def forward(self, obs, deterministic=True):
        return self._predict(obs, deterministic)

    def _predict(self, observation, deterministic=True):
        return th.full((observation.shape[0], 1), self.action / 3.0)  # scaled to [-1, 1]


def test_the_model_based_value_matches_the_closed_form_and_ranks_by_it(lq_random):
    starts = np.array([episode.observations[0, 0] for episode in lq_random.iterate_episodes()], dtype=np.float64)
    models = DynamicsEnsemble(lq_random, seed=0, **MODEL).learn(2000)
    assert models.model_error() < 1e-3  # linear dynamics: the members fit them (6e-5 measured)
    for gain in (-0.6, 0.0):
        truth = lq.initial_value(gain, GAMMA) * 3 * np.mean(starts**2)
        estimate = model_based_estimate(linear_policy(gain), models, gamma=GAMMA)
        # measured: 0.8 % and 0.7 % off (seed 1: 0.5 % and 1.4 %)
        assert estimate.initial_value == pytest.approx(truth, rel=0.05), estimate
        assert len(estimate.members) == 4 and estimate.lower_bound < estimate.initial_value
        assert estimate.horizon == 66  # 0.9 ** 66 < 1e-3 <= 0.9 ** 65
    ranking = select_policy({"gain 0": linear_policy(0.0), "gain -0.6": linear_policy(-0.6)}, lq_random, 2000,
                            method="model", gamma=GAMMA, model_kwargs=MODEL)  # fmt: skip
    assert ranking.names == ["gain -0.6", "gain 0"] and ranking[0].estimate is None
    assert ranking[0].value == ranking[0].model.initial_value and "held-out model error" in ranking.to_markdown()


def discounted_truth(policy, episodes: int = 20) -> float:
    env = gym.make("InvertedPendulum-v5", max_episode_steps=700)  # 0.99 ** 700 < 1e-3: the time limit lifted
    values = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=100 + episode)
        value = 0.0
        for t in range(700):
            action, _ = policy.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(action)
            value += 0.99**t * reward
            if terminated or truncated:
                break
        values.append(value)
    return float(np.mean(values))


def test_rollouts_end_where_the_data_s_episodes_end(inverted_pendulum_random):
    env = gym.make("InvertedPendulum-v5")
    policies = {action: ConstantPolicy(env.observation_space, env.action_space, action) for action in (0.0, -1.0, 3.0)}
    models = DynamicsEnsemble(inverted_pendulum_random, seed=0, **MODEL).learn(3000)
    values = {action: model_based_estimate(policy, models).initial_value for action, policy in policies.items()}
    truths = {action: discounted_truth(policy) for action, policy in policies.items()}
    # the pole falls in 24, 4 and 3 steps (values 20.9, 3.0, 2.0 of the 100 a pole kept up would earn);
    # measured: 21.5, 3.03, 1.79 (seed 1: 19.4, 3.00, 1.82)
    for action in policies:
        assert values[action] == pytest.approx(truths[action], rel=0.15), (values, truths)
    assert sorted(values, key=values.get) == sorted(truths, key=truths.get)


def test_the_model_based_settings_are_refused_before_any_fit(lq_random):
    policy = linear_policy(-0.6)
    with pytest.raises(ValueError, match="not ensemble_size"):
        select_policy([policy], lq_random, 10, method="model", ensemble_size=3)
    with pytest.raises(ValueError, match="need method='model'"):
        select_policy([policy], lq_random, 10, model_kwargs={"n_models": 2})
    with pytest.raises(ValueError, match="`n_models` must be"):
        DynamicsEnsemble(lq_random, n_models=0)
    with pytest.raises(ValueError, match="`gamma` must be"):
        model_based_estimate(policy, lq_random, gamma=1.0)
