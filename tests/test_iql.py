"""IQL's losses against their closed forms, computed row by row with the networks as they were before the step."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch as th

from sb3_bcql import IQL
from sb3_bcql.iql.iql import expectile_loss

TINY = dict(policy_kwargs=dict(net_arch=[16, 16]), batch_size=8, seed=0)


def expectile(values: np.ndarray, tau: float) -> float:
    """The tau-expectile of ``values``: the m with tau E[(x - m)+] = (1 - tau) E[(m - x)+] (by bisection)."""
    low, high = float(values.min()), float(values.max())
    for _ in range(100):
        m = (low + high) / 2
        if tau * np.maximum(values - m, 0).mean() > (1 - tau) * np.maximum(m - values, 0).mean():
            low = m
        else:
            high = m
    return (low + high) / 2


@pytest.mark.parametrize("tau", [0.5, 0.7, 0.9])
def test_the_expectile_loss_is_minimised_at_the_expectile(tau):
    values = th.tensor([-2.0, -0.5, 0.0, 0.3, 1.0, 4.0])
    v = th.zeros((), requires_grad=True)
    optimizer = th.optim.SGD([v], lr=0.1)
    for _ in range(3000):
        optimizer.zero_grad()
        expectile_loss(values - v, tau).backward()
        optimizer.step()
    assert float(v.detach()) == pytest.approx(expectile(values.numpy(), tau), abs=1e-4)
    diff = th.tensor([-1.0, 2.0])  # the closed form: |tau - 1(u < 0)| u^2, averaged
    assert float(expectile_loss(diff, tau)) == pytest.approx(((1 - tau) * 1.0 + tau * 4.0) / 2)


def test_one_update_computes_the_papers_losses(pendulum_random):
    model = IQL("MlpPolicy", None, dataset=pendulum_random, expectile=0.8, beta=2.0, max_weight=5.0, **TINY)
    batch = model.replay_buffer.sample(8)
    before = copy.deepcopy(model.policy)
    model._n_updates = 0
    losses = model._update(batch)
    obs, actions = batch.observations, batch.actions
    expected_v, expected_q, expected_pi = [], [], []
    with th.no_grad():
        for k in range(len(obs)):
            s, a, s_next = obs[k : k + 1], actions[k : k + 1], batch.next_observations[k : k + 1]
            target_q = min(float(q(th.cat([s, a], 1))) for q in before.critic_target.q_networks)
            v = float(before.value(s))
            u = target_q - v
            expected_v.append((0.8 if u >= 0 else 0.2) * u * u)
            y = float(batch.rewards[k]) + 0.99 * (1 - float(batch.dones[k])) * float(before.value(s_next))
            expected_q.append(np.mean([(float(q(th.cat([s, a], 1))) - y) ** 2 for q in before.critic.q_networks]))
            mean, log_std, _ = before.actor.get_action_dist_params(s)
            log_p = th.distributions.Normal(mean, log_std.exp()).log_prob(a).sum()
            expected_pi.append(-min(np.exp(2.0 * u), 5.0) * float(log_p))
    assert float(losses["train/value_loss"]) == pytest.approx(np.mean(expected_v), rel=1e-4)
    assert float(losses["train/critic_loss"]) == pytest.approx(np.mean(expected_q), rel=1e-4)
    assert float(losses["train/actor_loss"]) == pytest.approx(np.mean(expected_pi), rel=1e-4)
    # every network but the targets moved; the targets moved by tau towards the critics
    for name in ("actor", "critic", "value"):
        moved = [not th.equal(p, q) for p, q in zip(getattr(model.policy, name).parameters(),
                                                     getattr(before, name).parameters())]  # fmt: skip
        assert all(moved), name
    for target, critic, old in zip(
        model.critic_target.parameters(), model.critic.parameters(), before.critic_target.parameters()
    ):
        th.testing.assert_close(target, 0.995 * old + 0.005 * critic)


def test_the_cosine_schedule_anneals_the_actor_only(pendulum_random):
    model = IQL("MlpPolicy", None, dataset=pendulum_random, learning_rate=1e-3, **TINY)
    assert model._actor_lr(1.0) == pytest.approx(1e-3) and model._actor_lr(0.5) == pytest.approx(5e-4)
    assert model._actor_lr(0.0) == pytest.approx(0.0)
    flat = IQL("MlpPolicy", None, dataset=pendulum_random, cosine_actor_schedule=False, **TINY)
    assert flat._actor_lr(0.0) == pytest.approx(3e-4)
    model.learn(10)
    assert model.critic.optimizer.param_groups[0]["lr"] == pytest.approx(1e-3)
    assert model.actor.optimizer.param_groups[0]["lr"] < 1e-4  # the last step's, near the end of the cosine
