"""TD3+BC's losses against their closed forms, and ReBRAC's options (the data's next actions, LayerNorm critics)."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch as th
from torch import nn

from sb3_bcql import TD3BC

TINY = dict(policy_kwargs=dict(net_arch=[16, 16]), batch_size=8, seed=0)


def test_the_actor_and_critic_losses_are_the_papers(pendulum_random):
    model = TD3BC("MlpPolicy", None, dataset=pendulum_random, alpha=2.0, actor_bc_weight=0.5, **TINY)
    batch = model.replay_buffer.sample(8)
    before = copy.deepcopy(model.policy)
    model._n_updates = 1  # the next update is an actor step (policy delay 2)
    th.manual_seed(3)
    losses = model._update(batch)
    obs, actions = batch.observations, batch.actions
    with th.no_grad():
        th.manual_seed(3)  # the same target noise
        noise = (th.randn_like(actions) * 0.2).clamp(-0.5, 0.5)
        next_actions = (before.actor_target(batch.next_observations) + noise).clamp(-1, 1)
        next_q = th.min(*before.critic_target(batch.next_observations, next_actions)).squeeze(-1)
        y = batch.rewards.squeeze(-1) + 0.99 * (1 - batch.dones.squeeze(-1)) * next_q
        critic_loss = sum(((q.squeeze(-1) - y) ** 2).mean() for q in before.critic(obs, actions))
        # the actor's step follows the critics': their first critic after its update, the actor before its own
        pi = before.actor(obs)
        q_pi = model.critic.q1_forward(obs, pi).squeeze(-1)
        bc = ((pi - actions) ** 2).mean()
        actor_loss = -2.0 * q_pi.mean() / q_pi.abs().mean() + 0.5 * bc
    assert float(losses["train/critic_loss"].detach()) == pytest.approx(float(critic_loss), rel=1e-5)
    assert float(losses["train/bc_loss"]) == pytest.approx(float(bc), rel=1e-5)
    assert float(losses["train/actor_loss"].detach()) == pytest.approx(float(actor_loss), rel=1e-5)
    # the targets follow only on actor steps
    model._n_updates = 1
    targets = [p.clone() for p in model.actor_target.parameters()]
    model._update(batch)  # update 2: an actor step
    assert not all(th.equal(a, b) for a, b in zip(targets, model.actor_target.parameters()))
    targets = [p.clone() for p in model.actor_target.parameters()]
    losses = model._update(batch)  # update 3: critics only
    assert "train/actor_loss" not in losses
    assert all(th.equal(a, b) for a, b in zip(targets, model.actor_target.parameters()))


def test_the_critic_penalty_uses_the_datas_next_action_within_episodes(handmade):
    model = TD3BC("MlpPolicy", None, dataset=handmade, critic_bc_weight=0.3, normalize_observations=False, **TINY)
    buffer = model.replay_buffer
    batch = buffer._get_samples(th.arange(buffer.buffer_size))
    # episodes of 4, 3 and 5 steps: the next action is the next row's, none at an episode's last step
    ends = {3, 6, 11}
    for row in range(12):
        has_next = row not in ends
        assert float(batch.has_next_action[row]) == float(has_next)
        if has_next:
            th.testing.assert_close(batch.next_actions[row], batch.actions[row + 1])
    plain = TD3BC("MlpPolicy", None, dataset=handmade, normalize_observations=False, **TINY)  # the same networks
    th.manual_seed(0)
    target, penalty = model._bellman_target(batch)
    th.manual_seed(0)
    plain_target, none = plain._bellman_target(batch)
    assert none is None and penalty is not None
    th.manual_seed(0)
    noise = (th.randn_like(batch.actions) * 0.2).clamp(-0.5, 0.5)
    next_actions = (model.actor_target(batch.next_observations) + noise).clamp(-1, 1)
    distance = ((next_actions - batch.next_actions) ** 2).sum(-1) * batch.has_next_action.squeeze(-1)
    expected = plain_target - 0.99 * (1 - batch.dones.squeeze(-1)) * 0.3 * distance
    th.testing.assert_close(target, expected.detach(), rtol=1e-5, atol=1e-5)
    # without the penalty the buffer keeps no next actions: it stores only what the algorithm reads
    assert plain.replay_buffer.next_step is None and plain.replay_buffer.sample(4).next_actions is None


def test_layer_norm_critics_and_the_min_critic(pendulum_random):
    model = TD3BC(
        "MlpPolicy", None, dataset=pendulum_random, actor_q="min",
        **{**TINY, "policy_kwargs": dict(net_arch=[16, 16], critic_layer_norm=True)},
    )  # fmt: skip
    for critic in (model.critic, model.critic_target):
        norms = [m for q in critic.q_networks for m in q if isinstance(m, nn.LayerNorm)]
        assert len(norms) == 4  # two hidden layers of each of two critics
    model.learn(10)
    with pytest.raises(ValueError, match="actor_q"):
        TD3BC("MlpPolicy", None, dataset=pendulum_random, actor_q="mean")
    assert np.isfinite(model.predict(np.zeros(3, np.float32), deterministic=True)[0]).all()
